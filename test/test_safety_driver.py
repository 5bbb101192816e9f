"""The simulator's safety driver (sim/safety_driver.py) and collect's drives with it (issue 25)."""
import math
import types

import numpy as np
import pytest

from monet_ros.bags import messages as m
from monet_ros.bags.reader import open_bag
from monet_ros.sim import collect as col
from monet_ros.sim.expert import expert_factory, ExpertConfig
from monet_ros.sim.safety_driver import (path_error, SafetyDriver, SafetyDriverConfig,
                                         would_collide)
from monet_ros.sim.vehicle import VehicleConfig
from monet_ros.sim.world import load_world
from monet_ros.training.build_dataset import sample_uniformly

QUIET_EXPERT = {'perturb_rate_hz': 0.0, 'steering_noise_std': 0.0, 'throttle_noise_std': 0.0}


def _cfg(seconds, **over):
    return col.load_collect_config(overrides={'minutes': seconds / 60.0, 'fsync': False,
                                              **over})


class _Veering:
    """A driver that always steers half left: off the path within a second or two."""

    def act(self, obs):
        return 0.5, 0.35


class _StraightGeometry:
    """The expert's geometry of a straight route along +x from the origin, no avoidance."""

    def frame(self, s):
        s = np.asarray(s, dtype=float)
        base = np.stack([s, np.zeros_like(s)], axis=1)
        return base, np.tile([1.0, 0.0], (s.size, 1)), np.tile([0.0, 1.0], (s.size, 1))

    def avoidance_offset(self, s):
        return np.zeros_like(np.asarray(s, dtype=float))


def test_path_error_and_the_arc_ahead():
    """The distance and heading error against the path point 1 m ahead; the collision check
    follows the steering arc, so a car turning away from a wall is not in danger."""
    geo = _StraightGeometry()
    d, h = path_error(geo, 2.0, (2.0, 0.3, 0.0))
    assert d == pytest.approx(0.3) and math.degrees(h) == pytest.approx(16.7, abs=0.1)
    d, h = path_error(geo, 2.0, (2.0, 0.0, math.pi / 2))
    assert d == pytest.approx(0.0) and math.degrees(h) == pytest.approx(90.0)
    world = load_world('env1', 0)
    footprint = VehicleConfig().footprint
    corridor = world.description.corridors[0]
    (x0, y0), (x1, y1) = corridor.start, corridor.end
    yaw = math.atan2(y1 - y0, x1 - x0)
    # 1 m before the corridor's end wall, facing it at 1 m/s: a wall within 2 s straight on.
    length = math.hypot(x1 - x0, y1 - y0)
    far = (x0 + (length - 1.0) * math.cos(yaw), y0 + (length - 1.0) * math.sin(yaw), yaw)
    mid = (x0 + 0.5 * length * math.cos(yaw), y0 + 0.5 * length * math.sin(yaw), yaw)
    if not world.collides(np.array(far), footprint):
        assert would_collide(world, far, 1.0, 0.0, 2.0, 8, footprint)
    assert not would_collide(world, mid, 0.2, 0.0, 2.0, 8, footprint)


def test_takeover_rules_hold_and_hand_back():
    """Off the path: taken (after the grace distance); given back only after hold_s, back on
    the path; the reasons are counted."""
    cfg = SafetyDriverConfig(enabled=True, hold_s=1.0, grace_m=1.0)
    world = types.SimpleNamespace(collides=lambda pose, footprint: False)
    sd = SafetyDriver(cfg, world, VehicleConfig())
    geo = _StraightGeometry()
    # Within the grace distance a car off the path is left alone.
    assert not sd.update(0.0, (0.5, 0.8, 0.0), 0.5, 0.0, 0.5, geo, 0.5, 0.0)
    assert sd.update(0.1, (1.5, 0.8, 0.0), 0.5, 0.0, 1.5, geo, 1.5, 0.0)
    assert sd.reasons['off_path'] == 1 and sd.takeovers == 1
    assert sd.update(0.5, (2.0, 0.0, 0.0), 0.5, 0.0, 2.0, geo, 2.0, 0.0)   # held: 0.4 s
    assert not sd.update(1.2, (2.5, 0.0, 0.0), 0.5, 0.0, 2.5, geo, 2.5, 0.0)
    assert sd.update(1.3, (3.0, 0.0, 1.2), 0.5, 0.0, 3.0, geo, 3.0, 0.0)    # heading
    assert sd.reasons['heading'] == 1 and sd.takeovers == 2
    sd.reset()
    assert not sd.driving
    with pytest.raises(ValueError, match='handback_offset_m'):
        SafetyDriverConfig(takeover_offset_m=0.2, handback_offset_m=0.3)
    with pytest.raises(ValueError, match='takeover_steering_gap'):
        SafetyDriverConfig(takeover_steering_gap=0.0)


def test_danger_alone_is_no_takeover_when_the_driver_steers_as_the_expert():
    """A wall ahead while the driver steers as the expert does (a turn): no takeover."""
    cfg = SafetyDriverConfig(enabled=True)
    world = types.SimpleNamespace(collides=lambda pose, footprint: True)
    sd = SafetyDriver(cfg, world, VehicleConfig())
    geo = _StraightGeometry()
    assert not sd.update(0.0, (2.0, 0.0, 0.0), 1.0, 0.0, 5.0, geo, 2.0, 0.1)
    assert sd.update(0.1, (2.1, 0.0, 0.0), 1.0, 0.0, 5.1, geo, 2.1, 0.6)
    assert sd.reasons['ttc'] == 1


@pytest.mark.slow
def test_a_veering_driver_is_taken_over_and_the_recording_says_so(tmp_path, monkeypatch):
    """The safety driver takes the veering car: while it drives the car executes the expert's
    command and /vehicle/mode says rc_override; MoNet's command is on /monet/command every
    frame; the driver never hits anything."""
    monkeypatch.setattr(col, '_driver_factory', lambda cfg: lambda car, seed: _Veering())
    over = {'seed': 3, 'driver': 'controller', 'expert': QUIET_EXPERT,
            'safety': {'enabled': True}}
    summary = col.collect(_cfg(12.0, **over), tmp_path / 'bag')
    assert summary.takeovers >= 1 and summary.takeover_frames > 0
    assert summary.driver_frames + summary.takeover_frames == summary.frames == 144
    assert summary.driver_collisions == 0
    with open_bag(tmp_path / 'bag') as bag:
        modes = [m.deserialize(msg.data, m.STRING).data
                 for msg in bag.messages(['/vehicle/mode'])]
        commands = {name: np.array([m.msg_to_command(m.deserialize(msg.data,
                                                                   m.TWIST_STAMPED))[:2]
                                    for msg in bag.messages([name])])
                    for name in ('/monet/command', '/rc/command', '/sim/driven_command')}
    assert len(modes) == 144 and set(modes) == {'armed', 'rc_override'}
    taken = np.array([mode == 'rc_override' for mode in modes])
    assert taken.sum() == summary.takeover_frames and not taken[0]
    np.testing.assert_allclose(commands['/monet/command'], [[0.5, 0.35]] * 144, atol=1e-6)
    driven, expert = commands['/sim/driven_command'], commands['/rc/command']
    np.testing.assert_allclose(driven[taken], expert[taken], atol=1e-6)
    np.testing.assert_allclose(driven[~taken], [[0.5, 0.35]] * int((~taken).sum()), atol=1e-6)


@pytest.mark.slow
def test_the_expert_itself_is_never_taken_over(tmp_path, monkeypatch):
    """Watched as a driver, the expert (box spawns included) gives the safety driver no cause."""
    monkeypatch.setattr(col, '_driver_factory',
                        lambda cfg: expert_factory(ExpertConfig(**QUIET_EXPERT)))
    over = {'seed': 53, 'world': 'tools/reference_worlds/env1_boxes.yaml',
            'driver': 'controller', 'expert': QUIET_EXPERT, 'safety': {'enabled': True},
            'box_spawn_share': 1.0, 'respawn_every_s': 8.0}
    summary = col.collect(_cfg(24.0, **over), tmp_path / 'bag')
    assert summary.box_spawns >= 2
    assert summary.takeovers == 0 and summary.collisions == 0, summary


def test_safety_needs_a_driver():
    with pytest.raises(ValueError, match='safety.enabled needs a driver'):
        col.load_collect_config(overrides={'safety': {'enabled': True}})


def test_uniform_sample_keeps_n_of_the_passing_frames():
    """sample_frames: N of the frames that passed, drawn with the seed; the rest sampled_out."""
    plans = [types.SimpleNamespace(reasons=['', 'no_map', '', '', '']),
             types.SimpleNamespace(reasons=['', '', 'stale_command', ''])]
    sample_uniformly(plans, 4, seed=0)
    reasons = [r for p in plans for r in p.reasons]
    assert reasons.count('') == 4 and reasons.count('sampled_out') == 3
    assert reasons.count('no_map') == 1 and reasons.count('stale_command') == 1
    again = [types.SimpleNamespace(reasons=['', 'no_map', '', '', '']),
             types.SimpleNamespace(reasons=['', '', 'stale_command', ''])]
    sample_uniformly(again, 4, seed=0)
    assert [p.reasons for p in again] == [p.reasons for p in plans]
    few = [types.SimpleNamespace(reasons=['', 'no_map'])]
    sample_uniformly(few, 4, seed=0)
    assert few[0].reasons == ['', 'no_map']

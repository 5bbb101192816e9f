"""Real-time core of the sim node: sensor ticks, exact stamps, command hold, step clock."""
import math

import numpy as np
import pytest

from monet_ros.navigation.road_graph import Route
from monet_ros.sim.episode import EpisodeConfig, SimCar
from monet_ros.sim.realtime import CommandHold, NEUTRAL, RealtimeCar, StepClock
from monet_ros.sim.world import load_world


@pytest.fixture(scope='module')
def world():
    return load_world('env1', seed=0, overrides={'obstacles': {'total': 0}})


def test_ticks_and_stamps(world):
    """At 120/40/15 Hz a scan is due every 3 steps, a frame every 8; stamps are exact."""
    car = RealtimeCar(world, start_pose=world.spawn_pose('start'))
    ticks = [car.step(0.0, 0.0) for _ in range(48)]
    assert [k + 1 for k, t in enumerate(ticks) if t.scan_due] == list(range(3, 49, 3))
    assert [k + 1 for k, t in enumerate(ticks) if t.frame_due] == [8, 16, 24, 32, 40, 48]
    assert ticks[-1].sim_ns == 400_000_000 and ticks[0].sim_ns == 8_333_333
    assert not any(t.collided for t in ticks)


def test_sensor_noise_seeded_as_simcar(world):
    """The same seed gives the same LiDAR noise as episode.SimCar (one seeding rule)."""
    pose = world.spawn_pose('start')
    car = RealtimeCar(world, start_pose=pose, seed=7)
    sim_car = SimCar(world, Route([pose[:2]]), start_pose=pose, seed=7)
    np.testing.assert_array_equal(car.scan(pose).ranges, sim_car.lidar.scan(pose).ranges)
    other = RealtimeCar(world, start_pose=pose, seed=8)
    assert not np.array_equal(car.scan(pose).ranges, other.scan(pose).ranges)


def test_driving_and_collision(world):
    """Throttle moves the car forward; a wall ends in one collided tick, then it stays put."""
    car = RealtimeCar(world, start_pose=world.spawn_pose('west'), cfg=EpisodeConfig())
    hits = []
    for _ in range(120 * 20):
        hits.append(car.step(1.0, 1.0).collided)
        if car.collided:
            break
    assert sum(hits) == 1 and car.collided
    pose = car.pose
    car.step(0.0, 1.0)
    np.testing.assert_array_equal(car.pose, pose)
    with pytest.raises(ValueError, match='collides'):
        RealtimeCar(world, start_pose=(-5.0, -5.0, 0.0))


def test_command_hold():
    """Fresh within the timeout, then neutral; invalid commands end the old one at once."""
    hold = CommandHold(0.25)
    assert hold.current(0.0) == (NEUTRAL, 'none')
    assert hold.update(0.2, 0.5, 10.0)
    assert hold.current(10.2) == ((0.2, 0.5), 'fresh')
    assert hold.current(10.3) == (NEUTRAL, 'stale')
    hold.update(0.1, 0.1, 11.0)
    assert not hold.update(math.nan, 0.0, 11.1)
    assert hold.current(11.1) == (NEUTRAL, 'none')
    assert not hold.update(0.0, 1.01, 11.2) and not hold.update(-math.inf, 0.0, 11.2)
    with pytest.raises(ValueError):
        CommandHold(0.0)


def test_step_clock_due_and_overrun():
    """Steps due follow wall time; far behind, the backlog is cut and counted."""
    clock = StepClock(100.0, 0.0, max_lag_s=0.1)
    assert clock.due(0, 0.005) == 0
    assert clock.due(0, 0.0301) == 3
    assert clock.next_time(3) == pytest.approx(0.04)
    assert clock.due(3, 1.0) == 10            # 97 behind, only 0.1 s = 10 steps run
    assert clock.overruns == 1 and clock.skipped_steps == 87
    assert clock.skipped_ns == 870_000_000
    assert clock.due(13, 1.0) == 0

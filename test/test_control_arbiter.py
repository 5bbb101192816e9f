"""The hybrid arbiter's rules (monet_ros/control/arbiter.py): hand-over, hysteresis, staleness."""
import math

import numpy as np
import pytest

from monet_ros.control.arbiter import (Arbiter, ArbiterConfig, Command, command_curvature,
                                       command_is_valid, command_ttc, NEUTRAL, REASONS, Timed,
                                       TtcConfig)

DT = 1.0 / 15.0     # the monet node's decision period in the simulator
STRAIGHT = {'ST': 0.85, 'LT': 0.05, 'RT': 0.05, 'CA': 0.05}
BOX = {'ST': 0.2, 'LT': 0.05, 'RT': 0.05, 'CA': 0.7}


class Drive:
    """Feeds an Arbiter as the node does: each decision with its command, the scan, the clock."""

    def __init__(self, config=None, *, controller=True, ttc=math.inf):
        self.arbiter = Arbiter(config)
        self.t = 100.0
        self.monet = self.probabilities = self.entropy = None
        self.controller = None
        self.with_controller = controller
        self.ttc_value = ttc
        self.ttc = None
        self.k = 0

    def step(self, entropy=0.3, probabilities=STRAIGHT, *, monet=True, decision=True,
             scan=True, steering=0.1):
        """One decision period: MoNet's command and decision, a controller command, a scan."""
        self.t += DT
        self.k += 1
        if monet:
            self.monet = Timed(Command(steering, 0.5, self.k), self.t)
        if decision:
            self.probabilities = Timed(dict(probabilities), self.t)
            self.entropy = Timed(entropy, self.t)
        if self.with_controller:
            self.controller = Timed(Command(-0.2, 0.3, 10_000 + self.k), self.t)
        if scan:
            self.ttc = Timed(self.ttc_value, self.t)
        return self.update()

    def update(self):
        return self.arbiter.update(self.t, monet=self.monet, probabilities=self.probabilities,
                                   entropy=self.entropy, controller=self.controller,
                                   ttc=self.ttc)

    def run(self, n, **kwargs):
        return [self.step(**kwargs) for _ in range(n)]

    def on_monet(self):
        """Bring the arbiter to MoNet with confident decisions (no controller: no hold)."""
        saved, self.with_controller = self.with_controller, False
        results = self.run(self.arbiter.config.entropy_low_frames)
        self.with_controller = saved
        assert results[-1].source == 'monet' and results[-1].reason == 'monet_ready'
        return results[-1]


def test_the_defaults_are_consistent_and_bad_settings_are_refused():
    cfg = ArbiterConfig()
    assert cfg.entropy_low < cfg.entropy_high < math.log(4)
    assert cfg.ttc_clear_s >= cfg.collision_ttc_s
    for bad, match in (({'entropy_low': 1.2, 'entropy_high': 1.0}, 'entropy_low'),
                       ({'entropy_high_frames': 0}, 'frames'),
                       ({'collision_class': ''}, 'collision_class'),
                       ({'ttc_clear_s': 1.0, 'collision_ttc_s': 1.5}, 'ttc_clear_s'),
                       ({'ttc_handover_s': 4.0}, 'ttc_clear_s'),
                       ({'collision_probability': 1.5}, 'collision_probability'),
                       ({'min_hold_s': math.nan}, 'min_hold_s')):
        with pytest.raises(ValueError, match=match):
            ArbiterConfig(**bad)


def test_nothing_drives_until_a_source_is_usable():
    drive = Drive(controller=False)
    result = drive.update()
    assert (result.source, result.command, result.switched) == ('none', NEUTRAL, False)
    # MoNet alone must show entropy_low_frames confident decisions first.
    for result in drive.run(ArbiterConfig().entropy_low_frames - 1):
        assert result.source == 'none' and not result.switched
    result = drive.step()
    assert result.switched and result.source == 'monet' and result.reason == 'monet_ready'
    assert result.command == drive.monet.value
    assert result.text.startswith('monet: entropy below 0.8 for 10 decisions')


def test_the_controller_drives_first_and_hands_back_after_the_hold_time():
    drive = Drive()
    first = drive.step(monet=False, decision=False)
    assert first.switched and first.source == 'controller' and first.reason == 'monet_stale'
    assert first.text == 'controller: MoNet command missing'
    assert first.command == drive.controller.value
    results = drive.run(40)
    back = [r for r in results if r.switched]
    assert len(back) == 1 and back[0].source == 'monet' and back[0].reason == 'handback'
    # Hand-back after both the confident streak (10 decisions) and the hold (1 s = 15 periods).
    k = results.index(back[0])
    hold = ArbiterConfig().min_hold_s
    assert hold <= (k + 1) * DT + 1e-6 and (k + 1) * DT <= hold + DT + 1e-6  # float sums
    assert 'controller held 1.' in back[0].text
    assert all(r.source == 'monet' for r in results[k:])


def test_entropy_above_the_threshold_for_n_decisions_hands_over():
    drive = Drive()
    drive.on_monet()
    cfg = drive.arbiter.config
    for result in drive.run(cfg.entropy_high_frames - 1, entropy=1.21):
        assert result.source == 'monet' and not result.switched
    # One confident decision in between starts the count again.
    drive.step(entropy=0.5)
    for result in drive.run(cfg.entropy_high_frames - 1, entropy=1.21):
        assert result.source == 'monet'
    # The same decision seen by many updates (scans, timer) counts once.
    for _ in range(5):
        drive.t += 0.01
        assert drive.update().source == 'monet'
    result = drive.step(entropy=1.21)
    assert result.switched and result.source == 'controller' and result.reason == 'entropy'
    assert result.text == 'controller: entropy 1.21 above 1.1 for 10 decisions'
    assert result.command == drive.controller.value


def test_hand_back_needs_low_entropy_a_clear_path_and_the_hold_time():
    cfg = ArbiterConfig(min_hold_s=2.0)
    drive = Drive(cfg)
    drive.on_monet()
    drive.run(cfg.entropy_high_frames, entropy=1.3)
    assert drive.arbiter.source == 'controller'
    # Between the thresholds: no hand-back however long.
    assert all(r.source == 'controller' for r in drive.run(60, entropy=0.95))
    # Confident, but the time to collision is below ttc_clear_s: still the controller.
    drive.ttc_value = 2.5
    assert all(r.source == 'controller' for r in drive.run(20))
    # No fresh scan: the time to collision is unknown, which clears nothing.
    drive.ttc_value = math.inf
    assert all(r.source == 'controller' for r in drive.run(20, scan=False))
    result = drive.step()
    assert result.switched and result.source == 'monet' and result.reason == 'handback'
    # The hold time counts from the hand-over: right after one there is no hand-back.
    drive.run(cfg.entropy_high_frames, entropy=1.3)
    held = drive.run(math.ceil(cfg.min_hold_s / DT) - 2)
    assert all(r.source == 'controller' for r in held)
    assert drive.arbiter.low_streak >= cfg.entropy_low_frames
    assert any(r.source == 'monet' for r in drive.run(5))


def test_a_collision_decision_with_a_short_time_to_collision_hands_over():
    # The CA rule alone, at 1.5 s (the TTC-alone rule, on by default, is tested on its own).
    rules = ArbiterConfig(collision_ttc_s=1.5, ttc_handover_s=0.0)
    drive = Drive(rules)
    drive.on_monet()
    # CA but the box is far: MoNet keeps driving.
    drive.ttc_value = 2.0
    assert all(r.source == 'monet' for r in drive.run(5, probabilities=BOX))
    # Short time to collision without a CA decision: MoNet keeps driving (ttc_handover_s off).
    drive.ttc_value = 1.0
    assert all(r.source == 'monet' for r in drive.run(5))
    result = drive.step(probabilities=BOX)
    assert result.switched and result.reason == 'collision'
    assert result.text == ('controller: CA decision (P 0.70) and time to collision 1.00 s '
                           'below 1.5 s')
    # CA need not be the most probable class: P(CA) >= collision_probability is enough.
    drive = Drive(rules)
    drive.on_monet()
    drive.ttc_value = 1.0
    near = {'ST': 0.5, 'LT': 0.05, 'RT': 0.03, 'CA': 0.42}
    assert drive.step(probabilities=near).reason == 'collision'
    drive = Drive(rules)
    drive.on_monet()
    drive.ttc_value = 1.0
    assert drive.step(probabilities={'ST': 0.6, 'LT': 0.05, 'RT': 0.05, 'CA': 0.3}).source \
        == 'monet'
    # A decoder without the collision class: the rule cannot fire, nothing breaks.
    drive = Drive(ArbiterConfig(collision_class='AV', ttc_handover_s=0.0))
    drive.on_monet()
    drive.ttc_value = 0.2
    assert drive.step(probabilities=BOX).source == 'monet'


def test_the_time_to_collision_rule_is_off_by_default_and_hands_over_when_set():
    drive = Drive(ArbiterConfig(ttc_handover_s=0.6))
    drive.on_monet()
    drive.ttc_value = 0.8
    assert drive.step().source == 'monet'
    drive.ttc_value = 0.5
    result = drive.step()
    assert result.reason == 'ttc' and result.text == ('controller: time to collision 0.50 s '
                                                      'below 0.6 s')


def test_stale_or_invalid_monet_outputs_hand_over():
    cfg = ArbiterConfig()
    drive = Drive(cfg)
    drive.on_monet()
    # No new MoNet command for longer than monet_timeout_s: the controller drives.
    results = drive.run(6, monet=False)
    switch = next(r for r in results if r.switched)
    assert switch.reason == 'monet_stale' and switch.source == 'controller'
    assert 'MoNet command stale (' in switch.text and 'limit 0.25 s' in switch.text
    assert results.index(switch) + 1 >= cfg.monet_timeout_s / DT
    drive = Drive(cfg)
    drive.on_monet()
    results = drive.run(10, decision=False)
    switch = next(r for r in results if r.switched)
    assert switch.reason == 'decision_stale'
    assert 'MoNet decision (probabilities) stale' in switch.text
    drive = Drive(cfg)
    drive.on_monet()
    drive.t += DT
    drive.monet = Timed(Command(math.nan, 0.5, 1), drive.t)
    drive.controller = Timed(Command(0.0, 0.2, 2), drive.t)
    result = drive.update()
    assert result.reason == 'monet_stale' and result.text == 'controller: MoNet command invalid'
    # The one rule (vehicle/command.py), on a Command's values.
    assert not command_is_valid(*Command(0.0, 1.5)[:2])
    assert not command_is_valid(*Command(None, 0.0)[:2])
    assert command_is_valid(*Command(-1.0, 1.0)[:2])


def test_a_decision_gap_restarts_the_streaks():
    drive = Drive()
    drive.on_monet()
    drive.run(9, entropy=1.3)
    assert drive.arbiter.high_streak == 9
    drive.t += 1.0    # everything stops for a second: nothing can drive
    assert drive.update().source == 'none'
    drive.step(entropy=1.3)
    assert drive.arbiter.high_streak == 1 and drive.arbiter.low_streak == 0


def test_with_the_controller_stale_too_the_arbiter_drives_neutral():
    drive = Drive(controller=False)
    drive.on_monet()
    results = drive.run(10, entropy=1.3)
    stop = results[-1]
    assert stop.switched and stop.source == 'none' and stop.command == NEUTRAL
    assert stop.reason == 'entropy'
    assert stop.text == ('none: entropy 1.30 above 1.1 for 10 decisions, and controller '
                         'command missing: neutral')
    # A controller that stops publishing while it drives: MoNet if confident, else neutral.
    drive = Drive()
    drive.on_monet()
    drive.run(10, entropy=1.3)
    assert drive.arbiter.source == 'controller'
    drive.with_controller = False
    results = drive.run(10, entropy=1.0)
    stop = next(r for r in results if r.switched)
    assert stop.source == 'none' and stop.reason == 'controller_stale'
    assert 'controller command stale' in stop.text and stop.text.endswith(': neutral')
    assert stop.command == NEUTRAL
    result = drive.run(10)[-1]
    assert result.source == 'monet' and result.reason == 'monet_ready'
    # Handed over for a box, then the controller stops before the hold time is over: MoNet,
    # confident and with a clear path again, drives at once.
    drive.with_controller = True
    drive.ttc_value = 1.0
    assert drive.step(probabilities=BOX).reason == 'collision'
    drive.ttc_value = math.inf
    drive.with_controller = False
    results = drive.run(6)
    switch = next(r for r in results if r.switched)
    assert switch.source == 'monet' and switch.reason == 'controller_stale'
    assert switch.text.startswith('monet: controller command stale')


def test_every_switch_is_counted_by_reason_and_time_on_each_source_adds_up():
    drive = Drive()
    start = drive.t + DT
    drive.step(monet=False, decision=False)          # controller: monet_stale
    drive.run(30)                                    # monet: handback
    drive.run(10, entropy=1.3)                       # controller: entropy
    drive.run(30)                                    # monet: handback
    drive.ttc_value = 1.0
    drive.step(probabilities=BOX)                    # controller: collision
    a = drive.arbiter
    assert a.switch_counts == {**{r: 0 for r in REASONS}, 'monet_stale': 1, 'handback': 2,
                               'entropy': 1, 'collision': 1}
    assert a.switches == 5 == sum(a.switch_counts.values())
    assert sum(a.time_on.values()) == pytest.approx(drive.t - start)
    assert a.time_on['monet'] > 0 and a.time_on['controller'] > 0


ANGLES = np.deg2rad(np.linspace(-135.0, 135.0, 1081))


def test_the_time_to_collision_of_a_command():
    cfg = TtcConfig()
    assert command_curvature(1.0, cfg) == pytest.approx(math.tan(math.radians(20.0)) / 0.255)
    assert command_curvature(-0.5, cfg) == pytest.approx(-command_curvature(0.5, cfg))
    wall = np.where(np.cos(ANGLES) > 0, 2.0 / np.cos(ANGLES), np.inf)
    free = 2.0 - cfg.front_m
    # Stopped in front of the wall, commanding half throttle: the command's speed counts.
    assert command_ttc(wall, ANGLES, steering=0.0, throttle=0.5, config=cfg,
                       measured_speed_mps=0.0) == pytest.approx(free / 0.75, rel=1e-6)
    # Faster than commanded (coasting): the measured speed counts.
    assert command_ttc(wall, ANGLES, steering=0.0, throttle=0.5, config=cfg,
                       measured_speed_mps=1.2) == pytest.approx(free / 1.2, rel=1e-6)
    assert command_ttc(wall, ANGLES, steering=0.0, throttle=0.0, config=cfg) == math.inf
    assert command_ttc(wall, ANGLES, steering=0.0, throttle=-0.5, config=cfg) == math.inf
    # A box to the left front is hit on a left arc, missed straight and on a right arc.
    box = np.full(ANGLES.shape, np.inf)
    box[np.argmin(np.abs(ANGLES - math.atan2(0.5, 1.5)))] = math.hypot(1.5, 0.5)
    assert command_ttc(box, ANGLES, steering=0.0, throttle=0.5, config=cfg) == math.inf
    assert math.isfinite(command_ttc(box, ANGLES, steering=0.3, throttle=0.5, config=cfg))
    assert command_ttc(box, ANGLES, steering=-0.3, throttle=0.5, config=cfg) == math.inf

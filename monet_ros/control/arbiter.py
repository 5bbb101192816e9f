"""The hybrid arbiter: drive MoNet's command or the controller's, from MoNet's decoded decision.

ROS-free (docs/hybrid.md). ``Arbiter.update`` takes the latest of each input with the steady
time it arrived and returns the command to drive, the active source ('monet', 'controller' or
'none') and why. MoNet is handed over to the controller when its command or decision is stale,
when it decodes CA (collision avoidance) and the time to collision is short, when the time to
collision alone is short (``ttc_handover_s``, off by default), or when the decision entropy
stays above ``entropy_high`` for ``entropy_high_frames`` decisions. It is handed back with
hysteresis: ``entropy_low_frames`` decisions below ``entropy_low``, the time to collision
clear, MoNet fresh, and ``min_hold_s`` on the controller. With no usable source the arbiter
drives neutral. Every switch is counted by its reason.
"""
from dataclasses import dataclass, field
import math
from typing import NamedTuple, Optional

from monet_ros.configio import field_param as _param
from monet_ros.control.obstacles import time_to_collision
from monet_ros.vehicle.command import command_is_valid

MONET, CONTROLLER, NONE = 'monet', 'controller', 'none'
SOURCES = (MONET, CONTROLLER, NONE)
# Why the arbiter switched; each is counted (Arbiter.switch_counts).
HANDOVER_REASONS = ('monet_stale', 'decision_stale', 'collision', 'ttc', 'entropy')
REASONS = HANDOVER_REASONS + ('handback', 'controller_stale', 'monet_ready', 'unconfirmed')


@dataclass
class ArbiterConfig:
    """The hand-over and hand-back rules (docs/hybrid.md explains each default)."""

    entropy_high: float = field(default=1.1, metadata=_param(
        'Decision entropy (nats; ln 4 = 1.386 is uniform over 4 classes) above which a '
        'decision counts as uncertain', (0.0, 10.0)))
    entropy_high_frames: int = field(default=10, metadata=_param(
        'Hand over to the controller after this many consecutive uncertain decisions',
        (1, 10000)))
    entropy_low: float = field(default=0.8, metadata=_param(
        'Decision entropy (nats) below which a decision counts as confident (<= entropy_high)',
        (0.0, 10.0)))
    entropy_low_frames: int = field(default=10, metadata=_param(
        'Hand back to MoNet only after this many consecutive confident decisions',
        (1, 10000)))
    collision_class: str = field(default='CA', metadata=_param(
        "The decoder's class name of collision avoidance"))
    collision_probability: float = field(default=0.4, metadata=_param(
        'The decision is CA when CA is the most probable class or its probability is at '
        'least this', (0.0, 1.0)))
    collision_ttc_s: float = field(default=2.5, metadata=_param(
        'Hand over when the decision is CA and the time to collision is below this, s',
        (0.0, 60.0)))
    ttc_handover_s: float = field(default=1.5, metadata=_param(
        'Hand over when the time to collision is below this whatever the decision, s '
        '(0: off)', (0.0, 60.0)))
    ttc_clear_s: float = field(default=3.0, metadata=_param(
        'Hand back only while the time to collision is at least this, s (>= collision_ttc_s '
        'and ttc_handover_s)', (0.0, 60.0)))
    min_hold_s: float = field(default=1.0, metadata=_param(
        'Hand back only after the controller has driven this long, s', (0.0, 600.0)))
    monet_timeout_s: float = field(default=0.25, metadata=_param(
        'A MoNet command older than this (by arrival) is stale: hand over, s', (0.01, 10.0)))
    decision_timeout_s: float = field(default=0.5, metadata=_param(
        'A decoded decision (probabilities, entropy) older than this is stale: hand over, s',
        (0.01, 10.0)))
    controller_timeout_s: float = field(default=0.25, metadata=_param(
        'A controller command older than this is stale: the controller cannot drive, s',
        (0.01, 10.0)))
    ttc_timeout_s: float = field(default=0.5, metadata=_param(
        'A time to collision (one per scan) older than this is unknown: it neither hands over '
        'nor clears a hand-back, s', (0.01, 10.0)))

    def __post_init__(self):
        if not 0 <= self.entropy_low <= self.entropy_high:
            raise ValueError(f'arbiter: entropy_low ({self.entropy_low}) must be >= 0 and at '
                             f'most entropy_high ({self.entropy_high})')
        if self.entropy_high_frames < 1 or self.entropy_low_frames < 1:
            raise ValueError('arbiter: entropy_high_frames and entropy_low_frames must be >= 1')
        if not self.collision_class:
            raise ValueError('arbiter: collision_class is empty')
        if not 0 <= self.collision_probability <= 1:
            raise ValueError('arbiter: collision_probability must be in [0, 1]')
        if not self.ttc_clear_s >= max(self.collision_ttc_s, self.ttc_handover_s):
            raise ValueError(f'arbiter: ttc_clear_s ({self.ttc_clear_s}) must be at least '
                             f'collision_ttc_s ({self.collision_ttc_s}) and ttc_handover_s '
                             f'({self.ttc_handover_s}), or a hand-back would hand over again')
        for name in ('min_hold_s', 'monet_timeout_s', 'decision_timeout_s',
                     'controller_timeout_s', 'ttc_timeout_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'arbiter: {name} must be finite and >= 0, got {value}')


@dataclass
class TtcConfig:
    """How a command becomes a swept corridor and a speed for the time to collision."""

    max_speed_mps: float = field(default=1.5, metadata=_param(
        'Forward speed at throttle +1, m/s (the time to collision of a commanded throttle)',
        (0.01, 50.0)))
    max_steering_deg: float = field(default=20.0, metadata=_param(
        'Front-wheel angle at steering +1, degrees (the arc of a commanded steering)',
        (1.0, 89.0)))
    wheelbase_m: float = field(default=0.255, metadata=_param(
        'Wheelbase, m (arc curvature = tan(steering angle) / wheelbase)', (0.01, 10.0)))
    half_width_m: float = field(default=0.15, metadata=_param(
        "Half the car's width plus margin: the swept corridor's half width, m", (0.01, 5.0)))
    front_m: float = field(default=0.38, metadata=_param(
        'Front bumper ahead of the scanner, m', (0.0, 5.0)))


def command_curvature(steering, config):
    """Return the arc curvature (1/m, + = left) a normalised steering command drives."""
    angle = float(steering) * math.radians(config.max_steering_deg)
    return math.tan(angle) / config.wheelbase_m


def command_ttc(ranges, angles, *, steering, throttle, config, measured_speed_mps=None,
                range_min=0.0, range_max=math.inf):
    """Return the time to collision (s) of driving ``steering``, ``throttle`` into this scan.

    The corridor is the arc of the commanded steering; the speed is the larger of the
    commanded one (throttle times ``max_speed_mps``) and ``measured_speed_mps`` when given, so
    a car stopped in front of a box still sees the box that the command would drive into.
    """
    speed = max(float(throttle), 0.0) * config.max_speed_mps
    if measured_speed_mps is not None and math.isfinite(measured_speed_mps):
        speed = max(speed, float(measured_speed_mps))
    return time_to_collision(ranges, angles, speed,
                             curvature=command_curvature(steering, config),
                             half_width_m=config.half_width_m, front_m=config.front_m,
                             range_min=range_min, range_max=range_max)


class Command(NamedTuple):
    """A normalised command: steering (+ left) and throttle in [-1, 1], its stamp (ns)."""

    steering: float
    throttle: float
    stamp_ns: Optional[int] = None


NEUTRAL = Command(0.0, 0.0, None)


class Timed(NamedTuple):
    """A value with the steady time (s) it arrived at the arbiter."""

    value: object
    received_s: float


class Arbitration(NamedTuple):
    """What one update decided."""

    command: Command      # the command to drive (NEUTRAL, unstamped, for 'none')
    source: str           # 'monet', 'controller' or 'none'
    reason: str           # why the active source is active: one of REASONS, or 'start'
    text: str             # '<source>: <why>', for the latched source topic and the log
    switched: bool        # whether this update changed the source


def _valid(command):
    """Whether a Command may drive, by the one command-validity rule (vehicle/command.py)."""
    return command_is_valid(command.steering, command.throttle)


def _age(timed, now_s):
    return now_s - timed.received_s


class Arbiter:
    """Chooses MoNet or the controller on every update; holds streaks, hold time and counts."""

    def __init__(self, config=None):
        self.config = config or ArbiterConfig()
        self.source = NONE
        self.reason = 'start'
        self.text = 'none: waiting for MoNet and the controller'
        self.switches = 0
        self.switch_counts = {reason: 0 for reason in REASONS}
        self.time_on = {source: 0.0 for source in SOURCES}
        self.high_streak = 0         # consecutive decisions above entropy_high
        self.low_streak = 0          # consecutive decisions below entropy_low
        self.decisions = 0
        self._since_s = None         # when the active source became active
        self._last_update_s = None
        self._last_decision_s = None

    def _count_decision(self, entropy):
        """Fold one new decision's entropy into the streaks."""
        cfg = self.config
        self.decisions += 1
        value = float(entropy.value)
        if (self._last_decision_s is not None
                and entropy.received_s - self._last_decision_s > cfg.decision_timeout_s):
            # A gap in the decisions: what came before says nothing about what comes now.
            self.high_streak = self.low_streak = 0
        self._last_decision_s = entropy.received_s
        if not math.isfinite(value) or value > cfg.entropy_high:
            self.high_streak += 1       # a non-finite entropy is no confidence at all
        else:
            self.high_streak = 0
        if math.isfinite(value) and value < cfg.entropy_low:
            self.low_streak += 1
        else:
            self.low_streak = 0

    def _collision(self, probabilities):
        """Return (is CA, P(CA)) of a {class: probability} mapping (False, nan without CA)."""
        name = self.config.collision_class
        if not probabilities or name not in probabilities:
            return False, math.nan
        p = float(probabilities[name])
        top = max(probabilities, key=lambda k: float(probabilities[k]))
        return (top == name or p >= self.config.collision_probability), p

    @staticmethod
    def _stale(what, timed, now_s, limit, valid=True):
        if timed is None:
            return f'{what} missing'
        age = _age(timed, now_s)
        if age > limit:
            return f'{what} stale ({age:.2f} s old, limit {limit:g} s)'
        if not valid:
            return f'{what} invalid'
        return None

    def _trigger(self, now_s, monet, probabilities, entropy, ttc):
        """Return (reason, text) of the first hand-over rule that holds, or None."""
        cfg = self.config
        why = self._stale('MoNet command', monet, now_s, cfg.monet_timeout_s,
                          monet is None or _valid(monet.value))
        if why:
            return 'monet_stale', why
        why = (self._stale('MoNet decision (probabilities)', probabilities, now_s,
                           cfg.decision_timeout_s)
               or self._stale('MoNet decision (entropy)', entropy, now_s,
                              cfg.decision_timeout_s))
        if why:
            return 'decision_stale', why
        ttc_s = self._ttc(now_s, ttc)
        is_ca, p_ca = self._collision(probabilities.value)
        if is_ca and ttc_s is not None and ttc_s < cfg.collision_ttc_s:
            return 'collision', (f'{cfg.collision_class} decision (P {p_ca:.2f}) and time to '
                                 f'collision {ttc_s:.2f} s below {cfg.collision_ttc_s:g} s')
        if cfg.ttc_handover_s > 0 and ttc_s is not None and ttc_s < cfg.ttc_handover_s:
            return 'ttc', f'time to collision {ttc_s:.2f} s below {cfg.ttc_handover_s:g} s'
        if self.high_streak >= cfg.entropy_high_frames:
            return 'entropy', (f'entropy {float(entropy.value):.2f} above {cfg.entropy_high:g} '
                               f'for {self.high_streak} decisions')
        return None

    def _ttc(self, now_s, ttc):
        """Return the time to collision (s) if it is known and fresh, else None."""
        if ttc is None or _age(ttc, now_s) > self.config.ttc_timeout_s:
            return None
        value = float(ttc.value)
        return None if math.isnan(value) else value

    def _confident(self, now_s, ttc):
        """Return (whether MoNet may drive again, the reason text either way)."""
        cfg = self.config
        if self.low_streak < cfg.entropy_low_frames:
            return False, (f'MoNet not yet confident: {self.low_streak} of '
                           f'{cfg.entropy_low_frames} decisions below {cfg.entropy_low:g}')
        ttc_s = self._ttc(now_s, ttc)
        if ttc_s is None:
            return False, 'time to collision unknown (no fresh scan)'
        if ttc_s < cfg.ttc_clear_s:
            return False, f'time to collision {ttc_s:.2f} s below {cfg.ttc_clear_s:g} s'
        ttc_text = 'clear' if math.isinf(ttc_s) else f'{ttc_s:.2f} s'
        return True, (f'entropy below {cfg.entropy_low:g} for {self.low_streak} decisions, '
                      f'time to collision {ttc_text}')

    def update(self, now_s, *, monet=None, probabilities=None, entropy=None, controller=None,
               ttc=None):
        """Decide the source at steady time ``now_s`` (s) from the latest inputs.

        ``monet`` and ``controller`` are Timed(Command); ``probabilities`` is
        Timed({class name: probability}); ``entropy`` Timed(float, nats); ``ttc`` Timed(float,
        s) of MoNet's commanded path (math.inf when clear). Any of them may be None (not
        received yet). A decision (entropy) with a new arrival time counts once in the
        streaks, however many updates see it. Returns an Arbitration.
        """
        cfg = self.config
        now_s = float(now_s)
        if self._last_update_s is not None and now_s > self._last_update_s:
            self.time_on[self.source] += now_s - self._last_update_s
        self._last_update_s = now_s
        if self._since_s is None:
            self._since_s = now_s
        if entropy is not None and (self._last_decision_s is None
                                    or entropy.received_s > self._last_decision_s):
            self._count_decision(entropy)
        trigger = self._trigger(now_s, monet, probabilities, entropy, ttc)
        controller_down = self._stale('controller command', controller, now_s,
                                      cfg.controller_timeout_s,
                                      controller is None or _valid(controller.value))
        confident, confidence = (False, None) if trigger else self._confident(now_s, ttc)
        target, reason, why = self.source, None, None
        if self.source == MONET:
            if trigger:
                reason, why = trigger
                target = NONE if controller_down else CONTROLLER
                if controller_down:
                    why = f'{why}, and {controller_down}: neutral'
        elif self.source == CONTROLLER:
            if controller_down:
                reason = 'controller_stale'
                if confident:
                    target, why = MONET, f'{controller_down}; {confidence}'
                else:
                    target = NONE
                    why = f'{controller_down}, and {(trigger or (None, confidence))[1]}: neutral'
            elif confident and now_s - self._since_s >= cfg.min_hold_s:
                target, reason = MONET, 'handback'
                why = f'{confidence}, controller held {now_s - self._since_s:.1f} s'
        else:
            if confident:
                target, reason, why = MONET, 'monet_ready', confidence
            elif not controller_down:
                target = CONTROLLER
                reason, why = trigger if trigger else ('unconfirmed', confidence)
        switched = target != self.source
        if switched:
            self.source, self.reason, self._since_s = target, reason, now_s
            self.text = f'{target}: {why}'
            self.switches += 1
            self.switch_counts[reason] += 1
        if self.source == MONET:
            command = monet.value
        elif self.source == CONTROLLER:
            command = controller.value
        else:
            command = NEUTRAL
        return Arbitration(command, self.source, self.reason, self.text, switched)

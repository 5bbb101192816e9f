"""A safety driver for the simulator: the person beside the track who takes the car when it strays.

Issue 25's loop (docs/flight_recorder.md, "The loop in the simulator"): a trained policy drives
(collect's ``driver``) and ``SafetyDriver`` watches it as a person with the transmitter would.
It takes over when the car

- has left the expert's path (the route with the expert's avoidance shifts) by more than
  ``takeover_offset_m``, or points away from it by more than ``takeover_heading_deg``; or
- would hit a wall or a box within ``takeover_ttc_s`` if it drove on at its speed and its
  present steering angle (the footprint stepped along that arc; ``world.collides``) while its
  steering command is more than ``takeover_steering_gap`` from the expert's: a person sees a
  car heading for a box and not turning away as a good driver would (the expert, heading the
  same way while it turns away, is never taken over).

The path rules wait until the car has driven ``grace_m`` since it was spawned: a spawn before a
box puts the car anywhere across the corridor, off the expert's path, and a person would let
the car start. The collision rule holds from the first frame.

While it has the car the expert drives (the person's sticks, on /rc/command with /vehicle/mode
``rc_override``, as the serial bridge reports an RC override on the car). It hands back after
at least ``hold_s``, once the car is within ``handback_offset_m`` and ``handback_heading_deg``
of the path with nothing ahead within the time to collision. Pure: ``update`` takes the car's
state and the expert's geometry and returns whether the safety driver drives this frame.
"""
from dataclasses import dataclass
import math

import numpy as np

MONET_MODE = 'armed'            # /vehicle/mode while the stack drives (bridge_core.vehicle_mode)
OVERRIDE_MODE = 'rc_override'   # /vehicle/mode while the RC switch has the car
LOOKAHEAD_M = 1.0               # the path point the heading is judged against


@dataclass
class SafetyDriverConfig:
    """When the safety driver takes the car and when it gives it back."""

    enabled: bool = False
    takeover_offset_m: float = 0.45
    takeover_heading_deg: float = 40.0
    takeover_ttc_s: float = 2.0
    takeover_steering_gap: float = 0.25
    hold_s: float = 2.0
    handback_offset_m: float = 0.15
    handback_heading_deg: float = 12.0
    # Steps of the collision check along the arc within takeover_ttc_s.
    ttc_steps: int = 8
    grace_m: float = 1.5

    def __post_init__(self):
        for name in ('takeover_offset_m', 'takeover_heading_deg', 'takeover_ttc_s',
                     'handback_offset_m', 'handback_heading_deg'):
            if not getattr(self, name) > 0:
                raise ValueError(f'safety.{name} must be > 0, got {getattr(self, name)}')
        if not 0 < self.takeover_steering_gap <= 2:
            raise ValueError(f'safety.takeover_steering_gap must be in (0, 2], got '
                             f'{self.takeover_steering_gap}')
        if not self.hold_s >= 0:
            raise ValueError(f'safety.hold_s must be >= 0, got {self.hold_s}')
        if self.handback_offset_m >= self.takeover_offset_m:
            raise ValueError('safety.handback_offset_m must be below takeover_offset_m')
        if self.handback_heading_deg >= self.takeover_heading_deg:
            raise ValueError('safety.handback_heading_deg must be below takeover_heading_deg')
        if not self.grace_m >= 0:
            raise ValueError(f'safety.grace_m must be >= 0, got {self.grace_m}')
        if self.ttc_steps < 1:
            raise ValueError(f'safety.ttc_steps must be >= 1, got {self.ttc_steps}')


def path_error(geometry, s, pose, lookahead_m=LOOKAHEAD_M):
    """(distance from the expert's path, heading error in rad) of ``pose`` at arc length ``s``.

    ``geometry`` is the expert's route geometry (sim/expert.py, Expert.geometry): the route
    point at ``s`` shifted by the avoidance offset along the left normal. The heading error is
    against the bearing of the path point ``lookahead_m`` ahead, not the route's tangent: at a
    corner the tangent turns 90 degrees at once while a car (the expert's too) turns through it.
    """
    samples = np.array([float(s), float(s) + lookahead_m])
    base, _, normal = geometry.frame(samples)
    offset = geometry.avoidance_offset(samples)
    path = base + offset[:, None] * normal
    x, y, yaw = (float(v) for v in pose)
    distance = math.hypot(x - path[0, 0], y - path[0, 1])
    bearing = math.atan2(path[1, 1] - y, path[1, 0] - x)
    return distance, abs(math.remainder(yaw - bearing, 2 * math.pi))


def would_collide(world, pose, speed, curvature, horizon_s, steps, footprint):
    """Return whether the footprint hits a wall or a box within ``horizon_s``.

    Driven on at ``speed`` along an arc of ``curvature`` (1/m, left positive).
    """
    x, y, yaw = (float(v) for v in pose)
    for k in range(1, steps + 1):
        d = max(float(speed), 0.0) * horizon_s * k / steps
        turn = curvature * d
        if abs(turn) < 1e-6:
            px, py = x + d * math.cos(yaw), y + d * math.sin(yaw)
        else:
            r = 1.0 / curvature
            px = x + r * (math.sin(yaw + turn) - math.sin(yaw))
            py = y - r * (math.cos(yaw + turn) - math.cos(yaw))
        if world.collides(np.array([px, py, yaw + turn]), footprint):
            return True
    return False


class SafetyDriver:
    """The takeover state: ``update`` once a frame, ``driving`` while it has the car."""

    def __init__(self, cfg, world, vehicle_cfg):
        self.cfg = cfg
        self.world = world
        self.footprint = vehicle_cfg.footprint
        self.wheelbase = float(vehicle_cfg.wheelbase)
        self.driving = False
        self.since_s = None
        self._start_m = None
        self.takeovers = 0
        self.reasons = {'off_path': 0, 'heading': 0, 'ttc': 0}
        self.last_reason = None

    def reset(self):
        """Start a new drive (a respawn): the driver has the car again."""
        self.driving = False
        self.since_s = None
        self._start_m = None

    def update(self, t_s, pose, speed, steering_angle, driven_m, geometry, s, steering_gap):
        """Return True when the safety driver drives the frame at ``t_s`` (sim seconds).

        ``steering_angle`` is the front wheels' angle (rad), ``driven_m`` the distance the car
        has driven so far (any origin), ``geometry`` and ``s`` the expert's path and the car's
        arc length on the route, ``steering_gap`` the driver's normalised steering command
        less the expert's, absolute.
        """
        cfg = self.cfg
        if self._start_m is None:
            self._start_m = float(driven_m)
        distance, heading = path_error(geometry, s, pose)
        curvature = math.tan(float(steering_angle)) / self.wheelbase
        danger = would_collide(self.world, pose, speed, curvature, cfg.takeover_ttc_s,
                               cfg.ttc_steps, self.footprint)
        astray = danger and steering_gap > cfg.takeover_steering_gap
        judged = driven_m - self._start_m >= cfg.grace_m
        if not self.driving:
            reason = ('ttc' if astray
                      else 'off_path' if judged and distance > cfg.takeover_offset_m
                      else 'heading' if judged and heading > math.radians(
                          cfg.takeover_heading_deg)
                      else None)
            if reason is not None:
                self.driving, self.since_s = True, float(t_s)
                self.takeovers += 1
                self.reasons[reason] += 1
                self.last_reason = reason
        elif (t_s - self.since_s >= cfg.hold_s and not danger
              and distance < cfg.handback_offset_m
              and heading < math.radians(cfg.handback_heading_deg)):
            self.driving, self.since_s = False, None
        return self.driving

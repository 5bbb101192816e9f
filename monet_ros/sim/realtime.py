"""The simulated car stepped against the wall clock, for the sim node: one physics step at a time.

ROS-free. ``RealtimeCar`` integrates the vehicle at ``physics_hz`` and says at which steps a
LiDAR scan and a camera frame are due (rates from EpisodeConfig, which checks they divide the
physics rate); stamps are exact multiples of the physics step. ``CommandHold`` keeps the newest
command and falls back to neutral when it is older than its timeout. ``StepClock`` turns elapsed
wall time into the number of physics steps to run now. Unlike episode.SimCar, which holds one
command for a whole camera period and needs a route, the command here may change at every
physics step (the bridge-in-the-loop mode reads the virtual Arduino's PWM that often).
"""
from dataclasses import replace
import math
from typing import NamedTuple

import numpy as np

from monet_ros.sim.camera import Camera
from monet_ros.sim.episode import EpisodeConfig
from monet_ros.sim.lidar import Lidar
from monet_ros.sim.vehicle import Vehicle

_NS = 1_000_000_000
NEUTRAL = (0.0, 0.0)


class Tick(NamedTuple):
    """One physics step: its end time (int ns from the start), what is due, a new collision."""

    sim_ns: int
    scan_due: bool
    frame_due: bool
    collided: bool


class RealtimeCar:
    """The vehicle in a world with its camera and LiDAR (sensor noise seeded as SimCar does)."""

    def __init__(self, world, *, start_pose, cfg=None, seed=0):
        self.cfg = cfg if cfg is not None else EpisodeConfig()
        self.steps = 0
        self._per_scan = self.cfg.substeps_per_scan
        self._per_frame = self.cfg.substeps_per_control
        self.reset(world, start_pose=start_pose, seed=seed)

    def reset(self, world, *, start_pose, seed=0):
        """Put the car at rest at ``start_pose`` in ``world`` with fresh sensors seeded ``seed``.

        Time runs on (``steps`` is kept), so stamps never go back across a reset, and the
        sensors stay on their schedule. Raises ValueError if the pose collides (the car is
        then left as it was).
        """
        vehicle_cfg = replace(self.cfg.vehicle, dt=1.0 / self.cfg.physics_hz)
        vehicle = Vehicle(world, vehicle_cfg, pose=start_pose)
        if world.collides(vehicle.pose, vehicle_cfg.footprint):
            raise ValueError(f'start pose {tuple(np.round(vehicle.pose, 3))} collides in '
                             f'world {world.name!r}')
        # The same per-sensor seeds as episode.SimCar, so a seed means the same noise in both.
        cam_seed, lidar_seed = np.random.SeedSequence([int(seed), 0x5eed]).generate_state(2)
        self.world = world
        self.vehicle = vehicle
        self.camera = Camera(world, replace(self.cfg.camera, seed=int(cam_seed)))
        self.lidar = Lidar(world, replace(self.cfg.lidar, seed=int(lidar_seed)))

    @property
    def sim_ns(self):
        """Simulated time since the start, int nanoseconds (exact from the step count)."""
        return int(round(self.steps * _NS / self.cfg.physics_hz))

    @property
    def pose(self):
        """Current (x, y, yaw) of the rear axle centre, a copy."""
        return self.vehicle.pose.copy()

    @property
    def collided(self):
        """Whether the car has hit something (it then stays stopped)."""
        return self.vehicle.collided

    def step(self, steering, throttle):
        """Advance one physics step with this command (clipped to [-1, 1]); return the Tick."""
        was = self.vehicle.collided
        self.vehicle.step(steering, throttle)
        self.steps += 1
        return Tick(self.sim_ns, self.steps % self._per_scan == 0,
                    self.steps % self._per_frame == 0, self.vehicle.collided and not was)

    def scan(self, pose=None):
        """Return a LiDAR scan taken from ``pose`` (default: the current pose)."""
        return self.lidar.scan(self.vehicle.pose if pose is None else pose)

    def render(self, pose):
        """Return the camera frame (480, 640) uint8 rendered from ``pose``."""
        return self.camera.render(pose)


class CommandHold:
    """The newest valid command and when it came; neutral once it is older than ``timeout_s``."""

    def __init__(self, timeout_s):
        if not timeout_s > 0:
            raise ValueError(f'command timeout must be > 0, got {timeout_s}')
        self.timeout_s = float(timeout_s)
        self._command = None
        self._time = None

    @staticmethod
    def valid(steering, throttle):
        """Whether both values are finite and in [-1, 1] (invalid commands are never clipped)."""
        return all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in (steering, throttle))

    def update(self, steering, throttle, now_s):
        """Keep a valid command received at ``now_s``; an invalid one also ends the old one.

        Returns whether it was valid.
        """
        if not self.valid(steering, throttle):
            self._command = None
            return False
        self._command = (float(steering), float(throttle))
        self._time = float(now_s)
        return True

    def current(self, now_s):
        """Return ((steering, throttle), state): state 'fresh', 'stale' or 'none' (neutral)."""
        if self._command is None:
            return NEUTRAL, 'none'
        if now_s - self._time > self.timeout_s:
            return NEUTRAL, 'stale'
        return self._command, 'fresh'


class StepClock:
    """How many physics steps are due at a wall time; far behind, the backlog is cut.

    Catching up runs several steps at once (the caller publishes only the sensors of the last
    ``max_lag_s``); more than ``max_lag_s`` behind, the origin moves so the sim never runs
    faster than real time to catch up (``overruns`` counts it).
    """

    def __init__(self, physics_hz, start_s, *, max_lag_s=0.25):
        self.period = 1.0 / float(physics_hz)
        self.origin = float(start_s)
        self.max_lag_s = float(max_lag_s)
        self.overruns = 0
        self.skipped_steps = 0     # wall time given up, in steps (stamps add it back)

    def due(self, steps_done, now_s):
        """Return the number of steps to run now, given ``steps_done`` so far."""
        target = int((now_s - self.origin) / self.period)
        behind = target - steps_done
        lag_steps = int(self.max_lag_s / self.period)
        if behind > lag_steps:
            self.overruns += 1
            self.skipped_steps += behind - lag_steps
            self.origin += (behind - lag_steps) * self.period
            behind = lag_steps
        return max(0, behind)

    @property
    def skipped_ns(self):
        """Wall time given up so far, int ns: add it to sim time for stamps near the wall clock."""
        return int(round(self.skipped_steps * self.period * _NS))

    def next_time(self, steps_done):
        """Wall time at which step ``steps_done + 1`` becomes due."""
        return self.origin + (steps_done + 1) * self.period

"""The simulated car: a kinematic bicycle with first-order actuator lag and collision stops.

The pose (x, y, yaw) is the rear-axle centre in the world/map frame. Commands are the
normalised [steering, throttle] of ``/monet/command`` (steering + = left, REP-103).
"""
from dataclasses import dataclass, field

import numpy as np

from monet_ros.sim.geometry import Footprint


@dataclass(frozen=True)
class VehicleConfig:
    """Bicycle-model parameters, command scaling, actuator lags and integration step."""

    wheelbase: float = 0.255
    max_steering_deg: float = 20.0
    # throttle +1 -> max_speed forward, -1 -> max_reverse_speed backward (m/s).
    max_speed: float = 1.5
    max_reverse_speed: float = 1.5
    # First-order lags of the steering servo and of the drive (speed), seconds.
    steering_time_constant: float = 0.08
    speed_time_constant: float = 0.3
    dt: float = 0.005
    footprint: Footprint = field(default_factory=Footprint)
    # After a collision the car stays stopped until reset() (an episode ends on a crash);
    # otherwise it may drive away again along any collision-free motion.
    latch_collision: bool = True

    def __post_init__(self):
        if not self.wheelbase > 0:
            raise ValueError(f'wheelbase must be > 0, got {self.wheelbase}')
        if not 0 < self.max_steering_deg < 90:
            raise ValueError(f'max_steering_deg must be in (0, 90), got {self.max_steering_deg}')
        if self.max_speed < 0 or self.max_reverse_speed < 0:
            raise ValueError('max_speed and max_reverse_speed must be >= 0')
        if self.steering_time_constant < 0 or self.speed_time_constant < 0:
            raise ValueError('time constants must be >= 0 (0 = no lag)')
        if not self.dt > 0:
            raise ValueError(f'dt must be > 0, got {self.dt}')


def _lag(value, target, dt, tau):
    # Exact step of dx/dt = (target - x) / tau over dt; also returns the mean over the step.
    if tau <= 0:
        return target, target
    decay = np.exp(-dt / tau)
    new = target + (value - target) * decay
    mean = target + (value - target) * tau * (1.0 - decay) / dt
    return new, mean


def _wrap(angle):
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


class Vehicle:
    """Integrates the bicycle model at a fixed step; ``step(steering, throttle, duration)``."""

    def __init__(self, world=None, cfg=VehicleConfig(), pose=(0.0, 0.0, 0.0)):
        self.world = world
        self.cfg = cfg
        self.reset(pose)

    def reset(self, pose):
        """Put the car at ``pose`` (x, y, yaw), at rest, steering centred, no collision."""
        pose = np.asarray(pose, dtype=float).reshape(3)
        if not np.all(np.isfinite(pose)):
            raise ValueError(f'pose must be finite, got {pose}')
        self.pose = np.array([pose[0], pose[1], _wrap(pose[2])])
        self.speed = 0.0
        self.steering_angle = 0.0
        self.time = 0.0
        self.collided = False
        self.collision_count = 0
        self.distance = 0.0

    @property
    def max_steering(self):
        """Steering limit in radians."""
        return float(np.deg2rad(self.cfg.max_steering_deg))

    def command_targets(self, steering, throttle):
        """Map normalised commands to (steering angle rad, speed m/s) set-points.

        Commands are clipped to [-1, 1] as the servos saturate; non-finite ones raise.
        """
        steering = float(steering)
        throttle = float(throttle)
        if not (np.isfinite(steering) and np.isfinite(throttle)):
            raise ValueError(f'commands must be finite, got steering={steering}, '
                             f'throttle={throttle}')
        steering = min(max(steering, -1.0), 1.0)
        throttle = min(max(throttle, -1.0), 1.0)
        speed = throttle * (self.cfg.max_speed if throttle >= 0 else self.cfg.max_reverse_speed)
        return steering * self.max_steering, speed

    def step(self, steering, throttle, duration=None):
        """Hold the command for ``duration`` seconds (default one dt), integrating at cfg.dt.

        Returns True if the car collided during this call.
        """
        cfg = self.cfg
        duration = cfg.dt if duration is None else float(duration)
        if not duration >= 0:
            raise ValueError(f'duration must be >= 0, got {duration}')
        delta_cmd, speed_cmd = self.command_targets(steering, throttle)
        n_steps = int(round(duration / cfg.dt))
        hit = False
        for _ in range(n_steps):
            if self.collided and cfg.latch_collision:
                self.speed = 0.0
                self.time += cfg.dt
                continue
            hit |= self._substep(delta_cmd, speed_cmd, cfg.dt)
        return hit

    def _substep(self, delta_cmd, speed_cmd, dt):
        cfg = self.cfg
        delta, delta_mean = _lag(self.steering_angle, delta_cmd, dt, cfg.steering_time_constant)
        speed, speed_mean = _lag(self.speed, speed_cmd, dt, cfg.speed_time_constant)
        # Exact distance under the speed lag; the arc uses the step's mean steering angle.
        ds = speed_mean * dt
        curvature = np.tan(delta_mean) / cfg.wheelbase
        x, y, yaw = self.pose
        dyaw = ds * curvature
        if abs(dyaw) > 1e-9:
            # Exact arc of radius 1 / curvature.
            x_new = x + (np.sin(yaw + dyaw) - np.sin(yaw)) / curvature
            y_new = y - (np.cos(yaw + dyaw) - np.cos(yaw)) / curvature
        else:
            x_new = x + ds * np.cos(yaw + 0.5 * dyaw)
            y_new = y + ds * np.sin(yaw + 0.5 * dyaw)
        new_pose = np.array([x_new, y_new, _wrap(yaw + dyaw)])
        self.steering_angle = delta
        self.time += dt
        if self.world is not None and self.world.collides(new_pose, cfg.footprint):
            # Stop at the last collision-free pose.
            self.speed = 0.0
            self.collided = True
            self.collision_count += 1
            return True
        self.pose = new_pose
        self.speed = speed
        self.distance += abs(ds)
        return False

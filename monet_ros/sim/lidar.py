"""Simulated 2D LiDAR (Hokuyo UST-20LX): ranges plus the sensor_msgs/LaserScan parameters.

Beam 0 points at angle_min (-135 deg, to the right), angles grow CCW (REP-103). Out-of-range
readings follow REP-117: +inf for no return within range_max, -inf closer than range_min.
"""
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LidarConfig:
    """Scan geometry, timing, noise and mounting of the simulated LiDAR."""

    num_beams: int = 1081
    angle_min_deg: float = -135.0
    angle_max_deg: float = 135.0
    range_min: float = 0.02
    range_max: float = 20.0
    rate_hz: float = 40.0
    # The UST-20LX spins 1440 steps per revolution (0.25 deg), i.e. 1440 beams per scan_time.
    steps_per_revolution: int = 1440
    # Gaussian range noise (metres), seeded; the datasheet repeatability is about 10 mm.
    range_noise_std: float = 0.01
    seed: int = 0
    # Mounting point and yaw relative to the vehicle pose (rear axle centre).
    mount_x: float = 0.0
    mount_y: float = 0.0
    mount_yaw_deg: float = 0.0

    def __post_init__(self):
        if self.num_beams < 2:
            raise ValueError(f'num_beams must be >= 2, got {self.num_beams}')
        if not self.angle_max_deg > self.angle_min_deg:
            raise ValueError('angle_max_deg must exceed angle_min_deg')
        if not 0 <= self.range_min < self.range_max:
            raise ValueError(f'need 0 <= range_min < range_max, got {self.range_min}, '
                             f'{self.range_max}')
        if not self.rate_hz > 0:
            raise ValueError(f'rate_hz must be > 0, got {self.rate_hz}')
        if self.range_noise_std < 0:
            raise ValueError(f'range_noise_std must be >= 0, got {self.range_noise_std}')


@dataclass(frozen=True)
class LaserScan:
    """One scan: float32 ranges (num_beams,) and the sensor_msgs/LaserScan fields."""

    ranges: np.ndarray
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float

    @property
    def angles(self):
        """Return the (num_beams,) beam angles in the sensor frame, radians."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))


class Lidar:
    """Casts the configured beams in a world; ``scan(pose)`` -> LaserScan."""

    def __init__(self, world, cfg=LidarConfig()):
        self.world = world
        self.cfg = cfg
        self._rng = np.random.default_rng(cfg.seed)
        self.angle_min = float(np.deg2rad(cfg.angle_min_deg))
        self.angle_max = float(np.deg2rad(cfg.angle_max_deg))
        self.angle_increment = (self.angle_max - self.angle_min) / (cfg.num_beams - 1)
        self.scan_time = 1.0 / cfg.rate_hz
        self.time_increment = self.scan_time / cfg.steps_per_revolution
        self.angles = self.angle_min + self.angle_increment * np.arange(cfg.num_beams)

    def sensor_pose(self, pose):
        """Return the LiDAR's (x, y, yaw) in the map frame for a vehicle pose (x, y, yaw)."""
        x, y, yaw = (float(v) for v in pose)
        c, s = np.cos(yaw), np.sin(yaw)
        cfg = self.cfg
        return (x + c * cfg.mount_x - s * cfg.mount_y, y + s * cfg.mount_x + c * cfg.mount_y,
                yaw + np.deg2rad(cfg.mount_yaw_deg))

    def true_ranges(self, pose):
        """Noise-free distances (num_beams,) to the nearest wall or box, inf beyond range_max."""
        sx, sy, syaw = self.sensor_pose(pose)
        world_angles = syaw + self.angles
        dirs = np.stack([np.cos(world_angles), np.sin(world_angles)], axis=1)
        return self.world.cast_rays((sx, sy), dirs, max_range=self.cfg.range_max).distance

    def scan(self, pose):
        """Return one noisy LaserScan taken from vehicle ``pose`` (x, y, yaw)."""
        cfg = self.cfg
        ranges = self.true_ranges(pose)
        if cfg.range_noise_std > 0:
            ranges = ranges + self._rng.normal(0.0, cfg.range_noise_std, size=ranges.shape)
        ranges = np.where(ranges > cfg.range_max, np.inf, ranges)
        ranges = np.where(ranges < cfg.range_min, -np.inf, ranges)
        return LaserScan(ranges=ranges.astype(np.float32), angle_min=self.angle_min,
                         angle_max=self.angle_max, angle_increment=self.angle_increment,
                         time_increment=self.time_increment, scan_time=self.scan_time,
                         range_min=cfg.range_min, range_max=cfg.range_max)

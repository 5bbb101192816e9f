"""The ROS-free episode stepper: world + vehicle + sensors at fixed rates, observations on demand.

``SimCar.step(steering, throttle)`` advances one control period (one camera frame at
``control_hz``) by integrating the vehicle at ``physics_hz``; ``SimCar.observe()`` returns an
Observation whose camera frame, scan, topology map and task label are rendered only when read.
A policy is any object with ``act(observation) -> (steering, throttle)``, both in [-1, 1],
steering + = left.
"""
from dataclasses import dataclass, field, replace
import functools

import numpy as np

from monet_ros.navigation.topology_map import render_topology_map, TopologyMapConfig
from monet_ros.sim.camera import Camera, CameraConfig
from monet_ros.sim.lidar import Lidar, LidarConfig
from monet_ros.sim.tasks import TaskLabelConfig, TaskLabeler
from monet_ros.sim.vehicle import Vehicle, VehicleConfig

_NS = 1_000_000_000


@dataclass
class EpisodeConfig:
    """Rates, sensor and renderer configs, and the route-progress window of an episode."""

    # Vehicle integration rate; collisions are checked at every physics step. 120 Hz is the
    # smallest rate that both 15 Hz and 40 Hz divide (8 and 3 steps), and it checks the
    # footprint every 1.25 cm at the car's top speed.
    physics_hz: float = 120.0
    # Policy rate = camera frame rate (the real IR stream arrives at about 12 Hz).
    control_hz: float = 15.0
    lidar_hz: float = 40.0
    # The anchor on the route may move back this far and ahead this far per control step, so
    # a route that passes near itself keeps its anchor moving forward.
    progress_back_m: float = 0.5
    progress_ahead_m: float = 2.0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    topology_map: TopologyMapConfig = field(default_factory=TopologyMapConfig)
    tasks: TaskLabelConfig = field(default_factory=TaskLabelConfig)

    def __post_init__(self):
        if not self.physics_hz > 0:
            raise ValueError(f'episode.physics_hz must be > 0, got {self.physics_hz}')
        for name in ('control_hz', 'lidar_hz'):
            rate = getattr(self, name)
            if not 0 < rate <= self.physics_hz:
                raise ValueError(f'episode.{name} must be in (0, physics_hz], got {rate}')
            ratio = self.physics_hz / rate
            if abs(ratio - round(ratio)) > 1e-9:
                raise ValueError(f'episode.physics_hz ({self.physics_hz:g}) must be a whole '
                                 f'multiple of {name} ({rate:g})')
        if self.progress_back_m < 0 or not self.progress_ahead_m > 0:
            raise ValueError('episode.progress_back_m must be >= 0 and progress_ahead_m > 0')

    @property
    def substeps_per_control(self):
        """Physics steps per control period."""
        return int(round(self.physics_hz / self.control_hz))

    @property
    def substeps_per_scan(self):
        """Physics steps per LiDAR scan."""
        return int(round(self.physics_hz / self.lidar_hz))


class Observation:
    """What a policy sees at one control step; the expensive fields render on first access.

    ``stamp_ns`` (int, sim time), ``pose`` (3,) x, y, yaw (map frame, rear axle), ``speed``
    (m/s, like wheel odometry), ``route`` (Route), ``route_s`` (anchor arc length);
    lazily: ``camera`` (480, 640) uint8 raw IR-like frame, ``topology_map`` (64, 64, 3) uint8
    RGB, ``scan`` (lidar.LaserScan taken at this pose), ``task`` (label name, see tasks.py).
    """

    def __init__(self, car, *, stamp_ns, pose, speed, route, route_s, route_window):
        self._car = car
        self.stamp_ns = int(stamp_ns)
        self.pose = np.array(pose, dtype=float)
        self.pose.setflags(write=False)
        self.speed = float(speed)
        self.route = route
        self.route_s = float(route_s)
        self._route_window = route_window

    @functools.cached_property
    def camera(self):
        """Raw camera frame (480, 640) uint8 at this pose."""
        return self._car.camera.render(self.pose)

    @functools.cached_property
    def topology_map(self):
        """Topology map (64, 64, 3) uint8 RGB at this pose, anchored as the car is."""
        return render_topology_map(self.pose, self._car.graph, self.route,
                                   self._car.cfg.topology_map, route_window=self._route_window)

    @functools.cached_property
    def scan(self):
        """A LiDAR scan taken at this pose."""
        return self._car.lidar.scan(self.pose)

    @functools.cached_property
    def task(self):
        """Task label (one of tasks.TASKS) at this step's route anchor."""
        return self._car.labeler.label_at(self.route_s)

    def __repr__(self):
        x, y, yaw = self.pose
        return (f'Observation(t={self.stamp_ns / _NS:.3f} s, pose=({x:.2f}, {y:.2f}, '
                f'{np.rad2deg(yaw):.1f} deg), speed={self.speed:.2f}, s={self.route_s:.2f})')


class SimCar:
    """Owns the vehicle in a world and its sensors; steps at fixed rates, renders on demand.

    ``route`` is the planned Route the car should follow (its anchor is tracked forward);
    ``graph`` the RoadGraph the topology map draws (default: the world's). ``seed`` seeds the
    camera and LiDAR noise (each from its own stream).
    """

    def __init__(self, world, route, *, start_pose, cfg=None, seed=0, graph=None):
        self.world = world
        self.route = route
        self.cfg = cfg if cfg is not None else EpisodeConfig()
        self.seed = int(seed)
        self.graph = graph if graph is not None else world.road_graph()
        vehicle_cfg = replace(self.cfg.vehicle, dt=1.0 / self.cfg.physics_hz)
        self.vehicle = Vehicle(world, vehicle_cfg, pose=start_pose)
        if world.collides(self.vehicle.pose, vehicle_cfg.footprint):
            raise ValueError(f'start pose {tuple(np.round(self.vehicle.pose, 3))} collides in '
                             f'world {world.name!r}')
        self._substeps = 0
        self._sensor_seeds = np.random.SeedSequence([self.seed, 0x5eed]).generate_state(2)
        self._camera = None
        self._lidar = None
        self._labeler = None
        self.progress = route.nearest(self.vehicle.pose[:2], s_max=self.cfg.progress_ahead_m)

    # ----- sensors, built when first needed (the camera precomputes its planes) ----------
    @property
    def camera(self):
        """The Camera renderer (built on first use)."""
        if self._camera is None:
            self._camera = Camera(self.world, replace(self.cfg.camera,
                                                      seed=int(self._sensor_seeds[0])))
        return self._camera

    @property
    def lidar(self):
        """The Lidar (built on first use)."""
        if self._lidar is None:
            self._lidar = Lidar(self.world, replace(self.cfg.lidar,
                                                    seed=int(self._sensor_seeds[1])))
        return self._lidar

    @property
    def labeler(self):
        """The TaskLabeler of this route and world (built on first use)."""
        if self._labeler is None:
            self._labeler = TaskLabeler(self.route, self.graph, self.world.boxes, self.cfg.tasks)
        return self._labeler

    # ----- state ------------------------------------------------------------------------
    @property
    def stamp_ns(self):
        """Simulation time in integer nanoseconds (exact multiples of the physics step)."""
        # Computed from the step count, so stamps never drift (exact to well under 1 ns for
        # days of simulated time).
        return int(round(self._substeps * _NS / self.cfg.physics_hz))

    @property
    def time_s(self):
        """Simulation time in seconds."""
        return self._substeps / self.cfg.physics_hz

    @property
    def pose(self):
        """Current (x, y, yaw), a copy."""
        return self.vehicle.pose.copy()

    @property
    def collided(self):
        """Whether the car has hit a wall or a box."""
        return self.vehicle.collided

    @property
    def distance(self):
        """Distance driven so far, metres."""
        return self.vehicle.distance

    def route_window(self):
        """(s_min, s_max) where the route anchor may be found next."""
        s = self.progress.s
        return (s - self.cfg.progress_back_m, s + self.cfg.progress_ahead_m)

    def observe(self):
        """Return the Observation at the current time (nothing rendered yet)."""
        return Observation(self, stamp_ns=self.stamp_ns, pose=self.vehicle.pose,
                           speed=self.vehicle.speed, route=self.route, route_s=self.progress.s,
                           route_window=self.route_window())

    def step(self, steering, throttle, *, on_scan=None):
        """Hold (steering, throttle) for one control period; True if the car collided in it.

        ``on_scan(stamp_ns, scan)`` is called at every LiDAR tick within the period when
        given (scans are cast only then).
        """
        n = self.cfg.substeps_per_control
        hit = False
        if on_scan is None:
            hit = self.vehicle.step(steering, throttle, duration=n * self.vehicle.cfg.dt)
            self._substeps += n
        else:
            per_scan = self.cfg.substeps_per_scan
            for _ in range(n):
                hit |= self.vehicle.step(steering, throttle)
                self._substeps += 1
                if self._substeps % per_scan == 0:
                    on_scan(self.stamp_ns, self.lidar.scan(self.vehicle.pose))
        s_min, s_max = self.route_window()
        self.progress = self.route.nearest(self.vehicle.pose[:2], s_min=s_min, s_max=s_max)
        return bool(hit)

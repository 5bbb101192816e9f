"""The conventional controller: pure pursuit on the route plus the corridor rule from the scan.

ROS-free (docs/control.md). ``Controller.act(pose, speed, route_points, scan_ranges,
scan_angles) -> (steering, throttle)``, both normalised to [-1, 1] as /monet/command is
(steering * max_steering_deg, throttle * max_speed_mps; + = left, REP-103). It reads what the
car has: the localised pose (rear-axle centre, map frame), the speed from the localised poses,
the planned route and one LiDAR scan; never the simulator's world.

Per call:

1. Anchor the car on the route (pure_pursuit.RouteAnchor, a forward-moving window).
2. Scan endpoints within ``scan_range_m`` go into route coordinates; the corridor rule
   (corridor.choose_offset) picks the sideways offset of the pursued line: 0 while the route's
   own line is clear, else the free gap nearest the route.
3. Pure pursuit on the route shifted by that offset, look-ahead growing with speed.
4. Speed: cruise, slower before turns and while avoiding, ``sqrt(2 a d)`` before the goal,
   and ``sqrt(2 a (free - stop_distance_m))`` from the free distance on the commanded arc
   (obstacles.free_distance); below ``min_speed_mps`` the throttle is 0: an obstacle stop.
"""
from dataclasses import dataclass, field
import math
from typing import Optional

import numpy as np

from monet_ros.configio import field_param as _param
from monet_ros.control import corridor
from monet_ros.control.obstacles import free_distance
from monet_ros.control.pure_pursuit import (curvature_to_steering, lookahead_distance,
                                            pursuit_curvature, RouteAnchor, RouteFrame)
from monet_ros.navigation.road_graph import Route


@dataclass
class ControllerConfig:
    """Vehicle geometry and command scaling, pursuit, corridor rule and speed settings."""

    # The car (monet_ros/sim/vehicle.py VehicleConfig and sim/geometry.py Footprint).
    wheelbase_m: float = field(default=0.255, metadata=_param(
        'Wheelbase of the kinematic bicycle, m', (0.01, 10.0)))
    max_steering_deg: float = field(default=20.0, metadata=_param(
        'Steering angle at steering command 1', (1.0, 89.0)))
    max_speed_mps: float = field(default=1.5, metadata=_param(
        'Speed at throttle command 1, m/s', (0.01, 100.0)))
    half_width_m: float = field(default=0.15, metadata=_param(
        'Half the car body width, m', (0.01, 5.0)))
    front_m: float = field(default=0.38, metadata=_param(
        'Front bumper ahead of the rear axle (the pose), m', (0.0, 10.0)))
    rear_m: float = field(default=0.12, metadata=_param(
        'Rear bumper behind the rear axle, m', (0.0, 10.0)))
    lidar_x_m: float = field(default=0.0, metadata=_param(
        'LiDAR x in the base frame, m (as the pose node has it)', (-10.0, 10.0)))
    lidar_y_m: float = field(default=0.0, metadata=_param(
        'LiDAR y in the base frame, m', (-10.0, 10.0)))
    lidar_yaw_rad: float = field(default=0.0, metadata=_param(
        'LiDAR yaw in the base frame, rad', (-3.1416, 3.1416)))
    # Pure pursuit.
    lookahead_min_m: float = field(default=0.6, metadata=_param(
        'Look-ahead distance at rest, m', (0.05, 20.0)))
    lookahead_time_s: float = field(default=0.6, metadata=_param(
        'Look-ahead grows by speed times this, s', (0.0, 10.0)))
    lookahead_max_m: float = field(default=1.6, metadata=_param(
        'Longest look-ahead distance, m', (0.05, 20.0)))
    progress_back_m: float = field(default=0.5, metadata=_param(
        'The route anchor may move back this far per call, m', (0.0, 100.0)))
    progress_ahead_m: float = field(default=2.0, metadata=_param(
        'The route anchor may move ahead this far per call, m', (0.01, 100.0)))
    reanchor_m: float = field(default=1.0, metadata=_param(
        'A new route is anchored anywhere on it when the car is farther than this from its '
        'first progress_ahead_m, m', (0.01, 100.0)))
    # Speeds (the expert's, monet_ros/sim/expert.py).
    cruise_speed_mps: float = field(default=1.0, metadata=_param(
        'Speed on a clear straight route, m/s', (0.0, 100.0)))
    turn_speed_mps: float = field(default=0.55, metadata=_param(
        'Speed before and through turns of at least turn_slow_deg, m/s', (0.0, 100.0)))
    avoid_speed_mps: float = field(default=0.65, metadata=_param(
        "Speed while the route's line is blocked or the car drives offset, m/s", (0.0, 100.0)))
    turn_slow_deg: float = field(default=30.0, metadata=_param(
        'Route vertices turning at least this much slow the car down', (0.0, 180.0)))
    turn_slow_ahead_m: float = field(default=2.5, metadata=_param(
        'Slow down from this far beyond the look-ahead point before a turn, m', (0.0, 100.0)))
    turn_slow_behind_m: float = field(default=0.5, metadata=_param(
        'Keep the turn speed until the turn is this far behind, m', (0.0, 100.0)))
    goal_decel_mps2: float = field(default=0.6, metadata=_param(
        'Stop at the end of the route: speed <= sqrt(2 * this * distance left)', (0.01, 100.0)))
    brake_decel_mps2: float = field(default=1.0, metadata=_param(
        'Obstacles: speed <= sqrt(2 * this * (free distance - stop_distance_m))',
        (0.01, 100.0)))
    stop_distance_m: float = field(default=0.25, metadata=_param(
        'Free distance on the commanded arc at which the car stands, m', (0.0, 10.0)))
    min_speed_mps: float = field(default=0.1, metadata=_param(
        'An obstacle-limited speed below this stops the car (throttle 0), m/s', (0.0, 10.0)))
    speed_margin_m: float = field(default=0.03, metadata=_param(
        'Added to half_width_m for the free distance on the commanded arc, m', (0.0, 5.0)))
    # The corridor rule (monet_ros/control/corridor.py).
    horizon_m: float = field(default=4.0, metadata=_param(
        'How far ahead the corridor rule looks for a clear line, m', (0.1, 50.0)))
    max_offset_m: float = field(default=1.3, metadata=_param(
        'Largest sideways offset from the route tried, m', (0.0, 10.0)))
    offset_step_m: float = field(default=0.05, metadata=_param(
        'Step between the offsets tried, m', (0.005, 1.0)))
    margin_m: float = field(default=0.08, metadata=_param(
        'An endpoint closer than this to the body band blocks an offset, m', (0.0, 5.0)))
    preferred_clearance_m: float = field(default=0.3, metadata=_param(
        'Clearance below this costs clearance_weight per metre (centres narrow gaps), m',
        (0.0, 5.0)))
    offset_weight: float = field(default=1.0, metadata=_param(
        'Cost per metre of offset from the route (in metres of free length)', (0.0, 100.0)))
    clearance_weight: float = field(default=3.0, metadata=_param(
        'Cost per metre of clearance below preferred_clearance_m', (0.0, 100.0)))
    switch_weight: float = field(default=0.5, metadata=_param(
        'Cost per metre of change from the previous offset (hysteresis)', (0.0, 100.0)))
    ramp_min_m: float = field(default=0.8, metadata=_param(
        'Shortest arc length over which the rule models the car reaching an offset, m',
        (0.05, 50.0)))
    ramp_max_m: float = field(default=2.0, metadata=_param(
        'Longest such arc length; an offset must be clear under both, m', (0.05, 50.0)))
    # The arc fan, when the pursued arc would stop the car.
    fan_arcs: int = field(default=21, metadata=_param(
        'Arcs tried from full right to full left when the pursued arc is blocked (0: none)',
        (0, 1001)))
    fan_clear_m: float = field(default=0.3, metadata=_param(
        'A fan arc is usable when its free distance exceeds stop_distance_m by this, m',
        (0.0, 10.0)))
    scan_range_m: float = field(default=8.0, metadata=_param(
        'Scan endpoints farther than this are not obstacles for the corridor rule, m',
        (0.1, 100.0)))

    def __post_init__(self):
        if self.lookahead_max_m < self.lookahead_min_m:
            raise ValueError('controller: lookahead_max_m must be >= lookahead_min_m')
        if self.ramp_max_m < self.ramp_min_m:
            raise ValueError('controller: ramp_max_m must be >= ramp_min_m')
        for name in ('wheelbase_m', 'max_speed_mps', 'half_width_m', 'horizon_m', 'ramp_min_m',
                     'offset_step_m', 'goal_decel_mps2', 'brake_decel_mps2', 'lookahead_min_m',
                     'progress_ahead_m', 'reanchor_m', 'scan_range_m'):
            if not getattr(self, name) > 0:
                raise ValueError(f'controller: {name} must be > 0, got {getattr(self, name)}')
        if not 0 < self.max_steering_deg < 90:
            raise ValueError(f'controller: max_steering_deg must be in (0, 90), got '
                             f'{self.max_steering_deg}')
        for name in ('front_m', 'rear_m', 'lookahead_time_s', 'progress_back_m',
                     'cruise_speed_mps', 'turn_speed_mps', 'avoid_speed_mps', 'stop_distance_m',
                     'min_speed_mps', 'speed_margin_m', 'max_offset_m', 'margin_m',
                     'preferred_clearance_m', 'offset_weight', 'clearance_weight',
                     'switch_weight', 'turn_slow_deg', 'turn_slow_ahead_m',
                     'turn_slow_behind_m', 'fan_arcs', 'fan_clear_m'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'controller: {name} must be >= 0, got {getattr(self, name)}')

    @property
    def max_steering_rad(self):
        """Steering limit in radians."""
        return math.radians(self.max_steering_deg)


def _thin(along, lateral, along_step=0.04, lateral_step=0.02):
    """Keep one endpoint per (along_step x lateral_step) cell.

    Walls near the car are sampled every few millimetres, far denser than the corridor rule
    resolves; thinning cuts its cost about threefold.
    """
    cells = (np.round(along / along_step).astype(np.int64) * 1_000_003
             + np.round(lateral / lateral_step).astype(np.int64))
    _, first = np.unique(cells, return_index=True)
    return along[first], lateral[first]


@dataclass(frozen=True)
class ControlStatus:
    """What one ``act`` saw and decided (for diagnostics, tests and the docs' figures)."""

    steering: float
    throttle: float
    speed_target_mps: float
    curvature: float                 # of the commanded steering, 1/m
    offset_m: float                  # sideways offset of the pursued line
    free_distance_m: float           # on the commanded arc (inf: clear)
    route_s: float                   # anchor arc length
    route_distance_m: float          # car to the route
    blocked: bool                    # the route's own line is blocked within the horizon
    obstacle_stop: bool              # throttle 0 because of the free distance
    limit: str                       # what set the speed: cruise, turn, avoid, goal, obstacle
    target: Optional[np.ndarray] = None   # the pursuit target (x, y)


class Controller:
    """Pure pursuit along the route with the corridor rule around what the scan sees."""

    def __init__(self, config=None):
        self.config = config or ControllerConfig()
        cfg = self.config
        self._anchor = RouteAnchor(back_m=cfg.progress_back_m, ahead_m=cfg.progress_ahead_m,
                                   reanchor_m=cfg.reanchor_m)
        self._offsets = corridor.candidate_offsets(cfg.max_offset_m, cfg.offset_step_m)
        self._route_key = None
        self._route = None
        self._frame = None
        self._offset = 0.0
        self.status = None

    def reset(self):
        """Forget the route, its anchor and the offset (a new drive)."""
        self._anchor.reset()
        self._route_key = None
        self._route = self._frame = None
        self._offset = 0.0
        self.status = None

    def _set_route(self, route_points):
        if isinstance(route_points, Route):
            points = route_points.points
        else:
            points = np.asarray(route_points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
            raise ValueError(f'route_points must be a finite (M, 2) array, got shape '
                             f'{points.shape}')
        key = points.tobytes()
        if key != self._route_key:
            route = route_points if isinstance(route_points, Route) else Route(points)
            if route.points.shape[0] < 2:
                raise ValueError('the route needs at least two distinct points')
            self._route_key, self._route = key, route
            self._frame = RouteFrame(route, extend_m=self.config.horizon_m + 2.0)
            self._offset = 0.0

    def _scan_points(self, ranges, angles):
        """Return the valid endpoints (K, 2) in the base frame."""
        r = np.asarray(ranges, dtype=np.float64).ravel()
        a = np.asarray(angles, dtype=np.float64).ravel()
        if r.shape != a.shape:
            raise ValueError(f'scan_ranges {r.shape} and scan_angles {a.shape} differ in shape')
        ok = np.isfinite(r) & (r > 0.0) & np.isfinite(a)
        cfg = self.config
        phi = a[ok] + cfg.lidar_yaw_rad
        return np.stack([cfg.lidar_x_m + r[ok] * np.cos(phi),
                         cfg.lidar_y_m + r[ok] * np.sin(phi)], axis=1)

    def act(self, pose, speed, route_points, scan_ranges, scan_angles):
        """Return normalised (steering, throttle) for one scan; ``status`` tells why.

        ``pose`` (x, y, yaw) is the rear-axle centre in the route's frame, ``speed`` m/s
        forward, ``route_points`` (M, 2) the planned route (or a Route), ``scan_ranges`` and
        ``scan_angles`` one scan's beams in the LiDAR frame (REP-117: non-finite = no return).
        """
        cfg = self.config
        pose = np.asarray(pose, dtype=np.float64).reshape(-1)
        if pose.size != 3 or not np.all(np.isfinite(pose)):
            raise ValueError(f'pose must be finite (x, y, yaw), got {pose!r}')
        speed = float(speed)
        if not math.isfinite(speed):
            raise ValueError(f'speed must be finite, got {speed}')
        self._set_route(route_points)
        frame = self._frame
        x, y, yaw = pose
        proj = self._anchor.update(self._route, pose[:2])
        s_car = proj.s
        _, _, normal = frame.sample(np.array([s_car]))
        lateral_car = float((pose[:2] - proj.point) @ normal[0])

        # Scan endpoints: base frame -> map frame -> route coordinates.
        base = self._scan_points(scan_ranges, scan_angles)
        near = np.hypot(base[:, 0], base[:, 1]) <= cfg.scan_range_m
        c, s = math.cos(yaw), math.sin(yaw)
        pts = base[near]
        world = np.stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]],
                         axis=1)
        s_lo = s_car - cfg.rear_m - 1.0
        s_hi = s_car + cfg.horizon_m + cfg.front_m + 1.0
        along, lateral = frame.project(world, s_lo, s_hi)
        along, lateral = _thin(along, lateral)
        choice = corridor.choose_offset(
            along, lateral, s_car=s_car, lateral_car=lateral_car, offsets=self._offsets,
            horizon_m=cfg.horizon_m, half_width_m=cfg.half_width_m, margin_m=cfg.margin_m,
            front_m=cfg.front_m, rear_m=cfg.rear_m, ramps=(cfg.ramp_min_m, cfg.ramp_max_m),
            previous=self._offset,
            preferred_clearance_m=cfg.preferred_clearance_m, offset_weight=cfg.offset_weight,
            clearance_weight=cfg.clearance_weight, switch_weight=cfg.switch_weight,
            route_end=frame.length)
        self._offset = choice.offset

        # Pure pursuit on the shifted line: the first sample at least the look-ahead away.
        lookahead = lookahead_distance(speed, minimum=cfg.lookahead_min_m,
                                       per_speed_s=cfg.lookahead_time_s,
                                       maximum=cfg.lookahead_max_m)
        samples = s_car + np.arange(0.0, cfg.lookahead_max_m + 1.0, 0.05)
        line, _, normals = frame.sample(samples)
        line = line + choice.offset * normals
        dist = np.hypot(line[:, 0] - x, line[:, 1] - y)
        ahead = np.flatnonzero(dist >= lookahead)
        target = line[ahead[0]] if len(ahead) else line[-1]
        steering = curvature_to_steering(pursuit_curvature(pose, target),
                                         wheelbase_m=cfg.wheelbase_m,
                                         max_steering_rad=cfg.max_steering_rad)
        steering = float(np.clip(steering, -1.0, 1.0))
        curvature = math.tan(steering * cfg.max_steering_rad) / cfg.wheelbase_m

        # Speed: the lowest of the limits.
        limits = {'cruise': cfg.cruise_speed_mps}
        if frame.turning(s_car - cfg.turn_slow_behind_m,
                         s_car + lookahead + cfg.turn_slow_ahead_m,
                         math.radians(cfg.turn_slow_deg)):
            limits['turn'] = cfg.turn_speed_mps
        if choice.blocked or abs(choice.offset) > 1e-9:
            limits['avoid'] = cfg.avoid_speed_mps
        limits['goal'] = math.sqrt(2.0 * cfg.goal_decel_mps2 * max(frame.length - s_car, 0.0))
        # The whole scan counts here: every return near the swept arc.
        ranges, angles = np.hypot(base[:, 0], base[:, 1]), np.arctan2(base[:, 1], base[:, 0])
        free = self._free(ranges, angles, curvature)
        if self._speed_for(free) < cfg.min_speed_mps and cfg.fan_arcs > 0:
            # The pursued arc would stop the car (a box beside the bumper, a corner cut):
            # the fan arc nearest it with room to move on.
            steering, curvature, free = self._fan(ranges, angles, steering, free)
        obstacle = self._speed_for(free)
        if math.isfinite(obstacle):
            limits['obstacle'] = obstacle
        limit = min(limits, key=limits.get)
        v = limits[limit]
        obstacle_stop = limit == 'obstacle' and v < cfg.min_speed_mps
        if obstacle_stop:
            v = 0.0
        throttle = float(np.clip(v / cfg.max_speed_mps, 0.0, 1.0))
        self.status = ControlStatus(
            steering=steering, throttle=throttle, speed_target_mps=v, curvature=curvature,
            offset_m=choice.offset, free_distance_m=free, route_s=s_car,
            route_distance_m=proj.distance, blocked=choice.blocked,
            obstacle_stop=obstacle_stop, limit=limit, target=np.asarray(target).copy())
        return steering, throttle

    def _free(self, ranges, angles, curvature):
        cfg = self.config
        return free_distance(ranges, angles, curvature=curvature,
                             half_width_m=cfg.half_width_m + cfg.speed_margin_m,
                             front_m=cfg.front_m)

    def _speed_for(self, free):
        """Return the speed (m/s) that still stops before ``free`` metres (inf when clear)."""
        cfg = self.config
        if not math.isfinite(free):
            return math.inf
        return math.sqrt(2.0 * cfg.brake_decel_mps2 * max(free - cfg.stop_distance_m, 0.0))

    def _fan(self, ranges, angles, steering, free):
        """Return (steering, curvature, free distance) of the usable fan arc nearest steering.

        Usable: free distance above stop_distance_m + fan_clear_m; with none, the pursued arc.
        """
        cfg = self.config
        best = None
        for candidate in np.linspace(-1.0, 1.0, cfg.fan_arcs):
            kappa = math.tan(candidate * cfg.max_steering_rad) / cfg.wheelbase_m
            room = self._free(ranges, angles, kappa)
            if room > cfg.stop_distance_m + cfg.fan_clear_m:
                key = abs(candidate - steering)
                if best is None or key < best[0]:
                    best = (key, float(candidate), kappa, room)
        if best is None:
            return steering, math.tan(steering * cfg.max_steering_rad) / cfg.wheelbase_m, free
        return best[1], best[2], best[3]

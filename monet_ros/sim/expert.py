"""The privileged expert driver: pure pursuit on the route, shifted laterally around boxes.

It knows the world (walls and boxes) and the route of each observation. The pursuit path is the
route polyline offset sideways by a smooth profile that passes every box blocking the route on
its freer side and returns to the centre line after it; the look-ahead distance grows with speed;
speed drops before turns, beside boxes and towards the goal. For data collection it can add
seeded Gaussian noise to its commands and occasional perturbations (a quick sideways shift of
the pursuit path, held for a moment, then released) so recordings contain recoveries.
"""
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from monet_ros.sim.geometry import WALL
from monet_ros.sim.tasks import box_extents, vertex_turns
from monet_ros.sim.vehicle import VehicleConfig


@dataclass(frozen=True)
class ExpertConfig:
    """Speeds, pursuit geometry, avoidance clearances and the imperfection options."""

    cruise_speed: float = 1.0
    turn_speed: float = 0.55
    avoid_speed: float = 0.65
    # Slow down for route vertices turning at least this much, from this far before the
    # look-ahead point up to this far behind the car.
    turn_slow_deg: float = 30.0
    turn_slow_ahead_m: float = 2.5
    turn_slow_behind_m: float = 0.5
    # Stop at the end of the route: speed <= sqrt(2 * goal_decel * distance left).
    stop_at_goal: bool = True
    goal_decel: float = 0.6
    lookahead_min_m: float = 0.6
    lookahead_time_s: float = 0.6
    lookahead_max_m: float = 1.6
    # Lateral clearance kept from a box (car half width 0.15 m + 0.25 m) and from a wall.
    clearance_m: float = 0.4
    wall_margin_m: float = 0.35
    # The shift is fully applied from avoid_before_m before a box's near edge to avoid_after_m
    # past its far edge, and ramps in and out over avoid_ramp_m.
    avoid_before_m: float = 0.9
    avoid_after_m: float = 0.5
    avoid_ramp_m: float = 1.5
    # Which side a box is passed on. 0: the side needing the smaller shift, so the side flips
    # where a box crosses the route's centre line and a head-on box's label is a coin toss an
    # imitating network averages into driving straight at it (docs/model.md "The side a box is
    # passed on"). > 0: pass on the left while the left gap (box to wall) is at most twice this
    # narrower than the right one and at least pass_min_gap_m wide.
    pass_left_within_m: float = 0.0
    # True: the side is chosen again at every step from the car itself, the side of the box's
    # centre the car would pass it on if it held its heading, so the label follows the car
    # (and the side flips only where the car heads at the box's centre). Either side must leave
    # pass_min_gap_m to its wall. Not with pass_left_within_m.
    pass_side_from_car: bool = False
    # The narrowest gap beside a box the car is sent through when a side is chosen by
    # pass_left_within_m or pass_side_from_car: the car's 0.3 m width and 0.1 m either side.
    pass_min_gap_m: float = 0.5
    path_horizon_m: float = 5.0
    path_step_m: float = 0.1
    # Human-like imperfection for data collection (all off by default, seeded).
    steering_noise_std: float = 0.0
    throttle_noise_std: float = 0.0
    perturb_rate_hz: float = 0.0
    perturb_offset_m: Tuple[float, float] = (0.25, 0.5)
    perturb_hold_s: Tuple[float, float] = (1.0, 2.0)
    perturb_ramp_m: float = 0.3
    recover_ramp_m: float = 1.5
    # Perturb only with no turn, box or goal within this distance ahead.
    perturb_clear_m: float = 5.0
    seed: int = 0

    def __post_init__(self):
        for name in ('cruise_speed', 'turn_speed', 'avoid_speed', 'lookahead_min_m',
                     'lookahead_max_m', 'clearance_m', 'path_horizon_m', 'path_step_m',
                     'avoid_ramp_m', 'perturb_ramp_m', 'recover_ramp_m', 'goal_decel'):
            if not getattr(self, name) > 0:
                raise ValueError(f'expert.{name} must be > 0, got {getattr(self, name)}')
        for name in ('steering_noise_std', 'throttle_noise_std', 'perturb_rate_hz',
                     'wall_margin_m', 'lookahead_time_s', 'pass_left_within_m',
                     'pass_min_gap_m'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'expert.{name} must be >= 0, got {getattr(self, name)}')
        if self.pass_side_from_car and self.pass_left_within_m > 0:
            raise ValueError('expert.pass_side_from_car and expert.pass_left_within_m are two '
                             'rules for one choice: set one')
        if self.lookahead_max_m < self.lookahead_min_m:
            raise ValueError('expert.lookahead_max_m must be >= lookahead_min_m')
        for name in ('perturb_offset_m', 'perturb_hold_s'):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f'expert.{name} must be 0 <= lo <= hi, got {(lo, hi)}')


@dataclass(frozen=True)
class AvoidanceShift:
    """A lateral offset (m, + = left) of the pursuit path, fully held over [s_start, s_end]."""

    s_start: float
    s_end: float
    offset: float


@dataclass(frozen=True)
class SideChoice:
    """A box's two passes for pass_side_from_car: its centre (arc length, lateral) and offsets.

    ``left`` / ``right`` is the shift passing on that side, None where that gap is too narrow.
    """

    s_center: float
    lat_center: float
    left: Optional[float]
    right: Optional[float]


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class _RouteGeometry:
    """Per-route cache: vertex turns, segment frames and the avoidance shifts."""

    def __init__(self, route, world, cfg):
        self.route = route
        self.turn_s, self.turn_angle = vertex_turns(route)
        d = np.diff(route.points, axis=0)  # (M, 2) -> (M - 1, 2)
        if len(d) == 0:
            raise ValueError('the expert needs a route with at least two distinct points')
        self.axes = d / np.hypot(d[:, 0], d[:, 1])[:, None]
        self.normals = np.stack([-self.axes[:, 1], self.axes[:, 0]], axis=1)
        self.world = world
        self.cfg = cfg
        shifts = [self._shift_for(ext) for box in world.boxes
                  for ext in box_extents(route, box.corners())]
        self.shifts = tuple(sh for sh, _ in filter(None, shifts))
        # pass_side_from_car: each shift's two passes, chosen again by follow_car().
        self.choices = tuple(choice for _, choice in filter(None, shifts))

    def frame(self, s):
        """Return route points, unit axes and left normals at ``s`` (extended past the end)."""
        route = self.route
        s = np.asarray(s, dtype=float)
        k = np.clip(np.searchsorted(route.arc_length, s, side='right') - 1, 0, len(self.axes) - 1)
        base = route.points[k] + (s - route.arc_length[k])[:, None] * self.axes[k]
        return base, self.axes[k], self.normals[k]

    def room(self, s):
        """Free distance (left, right) from the route point at ``s`` to the walls."""
        base, _, normal = self.frame(np.array([s]))
        dirs = np.stack([normal[0], -normal[0]])
        hits = self.world.cast_rays(base[0], dirs, max_range=10.0, kind=WALL)
        return float(hits.distance[0]), float(hits.distance[1])

    def _shift_for(self, ext):
        cfg = self.cfg
        c = cfg.clearance_m
        if not (ext.lat_lo < c and ext.lat_hi > -c):
            return None
        if ext.s_hi < 0 or ext.s_lo > self.route.length:
            return None
        rooms = [self.room(s) for s in (ext.s_lo, ext.s_center, ext.s_hi)]
        left = min(r[0] for r in rooms) - cfg.wall_margin_m
        right = min(r[1] for r in rooms) - cfg.wall_margin_m
        # Feasible centre-line offsets passing left of the box and passing right of it.
        options = [(ext.lat_hi + c, left), (-right, ext.lat_lo - c)]
        span = dict(s_start=ext.s_lo - cfg.avoid_before_m, s_end=ext.s_hi + cfg.avoid_after_m)
        if cfg.pass_left_within_m > 0:
            offset = self._biased_offset(ext, options, left, right)
            return AvoidanceShift(**span, offset=offset), None
        choice = None
        if cfg.pass_side_from_car:
            gaps = self._gaps(ext, left, right)
            passes = [self._side_offset(ext, options, left, right, side == 0)
                      if gaps[side] >= cfg.pass_min_gap_m else None for side in (0, 1)]
            if passes != [None, None]:
                choice = SideChoice(s_center=ext.s_center,
                                    lat_center=0.5 * (ext.lat_lo + ext.lat_hi),
                                    left=passes[0], right=passes[1])
        feasible = [(lo, hi) for lo, hi in options if lo <= hi]
        if feasible:
            offset = min((float(np.clip(0.0, lo, hi)) for lo, hi in feasible), key=abs)
        else:
            # No side has the full clearance: drive through the middle of the wider gap.
            gaps = self._gaps(ext, left, right)
            offset = self._side_offset(ext, options, left, right, gaps[0] >= gaps[1])
        return AvoidanceShift(**span, offset=float(offset)), choice

    def _gaps(self, ext, left, right):
        """Return the gaps (left, right) from the box's edges to the walls."""
        wall = self.cfg.wall_margin_m
        return (left + wall) - ext.lat_hi, ext.lat_lo + (right + wall)

    def _side_offset(self, ext, options, left, right, go_left):
        """Return the offset passing on one side (``go_left``) of the box.

        The smallest with the full clearance, or, where that side has less room, the middle of
        its gap.
        """
        lo, hi = options[0 if go_left else 1]
        if lo <= hi:
            return float(np.clip(0.0, lo, hi))
        wall = self.cfg.wall_margin_m
        edges = (left + wall, ext.lat_hi) if go_left else (ext.lat_lo, -right - wall)
        return 0.5 * (edges[0] + edges[1])

    def _biased_offset(self, ext, options, left, right):
        """Return the offset passing on the side pass_left_within_m chooses (see ExpertConfig).

        The left gap runs from the box's left edge to the left wall, the right one likewise; a
        side whose gap is narrower than pass_min_gap_m is not chosen while the other one is wide
        enough. On the chosen side the shift is the smallest with the full clearance, or, where
        that side has less room, the middle of its gap.
        """
        cfg = self.cfg
        gaps = self._gaps(ext, left, right)
        fits = [g >= cfg.pass_min_gap_m for g in gaps]
        if fits[0] and fits[1]:
            go_left = gaps[0] + 2.0 * cfg.pass_left_within_m >= gaps[1]
        elif fits[0] or fits[1]:
            go_left = fits[0]
        else:
            go_left = gaps[0] >= gaps[1]
        return self._side_offset(ext, options, left, right, go_left)

    def follow_car(self, s, pose):
        """Choose every box's side from the car at arc length ``s`` (pass_side_from_car).

        The car's lateral offset from the route, carried on its heading to the box's centre (its
        own offset once it is beside or past it), against the box's centre line: the side the
        car is on is the side it passes on, while that side's gap is wide enough.
        """
        if not self.choices:
            return
        base, axis, normal = self.frame(np.array([s]))
        x, y, yaw = (float(v) for v in pose)
        rel = np.array([x, y]) - base[0]
        lateral = float(rel @ normal[0])
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        slope = float(heading @ normal[0]) / max(float(heading @ axis[0]), 0.2)
        shifts = []
        for sh, choice in zip(self.shifts, self.choices):
            if choice is not None:
                at_box = lateral + max(choice.s_center - s, 0.0) * slope
                go_left = at_box >= choice.lat_center
                offset = choice.left if go_left else choice.right
                if offset is None:
                    offset = choice.right if go_left else choice.left
                sh = AvoidanceShift(sh.s_start, sh.s_end, float(offset))
            shifts.append(sh)
        self.shifts = tuple(shifts)

    def avoidance_offset(self, s):
        """Return the blended lateral offset of all avoidance shifts at arc lengths ``s``."""
        s = np.asarray(s, dtype=float)
        ramp = self.cfg.avoid_ramp_m
        total = np.zeros_like(s)
        weight = np.zeros_like(s)
        for sh in self.shifts:
            w = (_smoothstep((s - (sh.s_start - ramp)) / ramp)
                 * _smoothstep(((sh.s_end + ramp) - s) / ramp))
            total += w * sh.offset
            weight += w
        # Overlapping ramps of two boxes blend; never more than the largest shift.
        return total / np.maximum(weight, 1.0)

    def turning(self, s_lo, s_hi, min_angle):
        """Whether the route turns by at least ``min_angle`` (rad) at a vertex in [s_lo, s_hi]."""
        sel = (self.turn_s >= s_lo) & (self.turn_s <= s_hi)
        return bool(np.any(np.abs(self.turn_angle[sel]) >= min_angle))

    def avoiding(self, s_lo, s_hi):
        """Whether an avoidance shift (with its ramps) overlaps [s_lo, s_hi]."""
        ramp = self.cfg.avoid_ramp_m
        return any(sh.s_start - ramp <= s_hi and s_lo <= sh.s_end + ramp for sh in self.shifts)


class Expert:
    """Policy ``act(observation) -> (steering, throttle)`` driving the observation's route.

    ``world`` is the privileged ground truth (walls and boxes); ``vehicle_cfg`` gives the
    wheelbase, steering limit and top speed that map geometry to normalised commands.
    ``perturbing`` is True while a perturbation pushes the car off the path (the recovery after
    it is ordinary driving), so a recorder can drop or tag those frames.
    """

    def __init__(self, world, *, cfg=ExpertConfig(), vehicle_cfg=VehicleConfig(), seed=None):
        self.world = world
        self.cfg = cfg
        self.vehicle_cfg = vehicle_cfg
        self._rng = np.random.default_rng(cfg.seed if seed is None else seed)
        self._geometry = None
        self._last_stamp = None
        self._perturbation = None
        self.perturbing = False
        self.last_target = None

    def geometry(self, route):
        """Return the cached turns, frames and avoidance shifts for ``route``."""
        if self._geometry is None or self._geometry.route is not route:
            self._geometry = _RouteGeometry(route, self.world, self.cfg)
            self._perturbation = None
        return self._geometry

    def act(self, obs):
        """Return normalised (steering, throttle) for the observation."""
        cfg = self.cfg
        geo = self.geometry(obs.route)
        route = obs.route
        s = float(obs.route_s)
        x, y, yaw = (float(v) for v in obs.pose)
        speed = max(float(obs.speed), 0.0)
        dt = 0.0 if self._last_stamp is None else (obs.stamp_ns - self._last_stamp) * 1e-9
        self._last_stamp = obs.stamp_ns
        lookahead = float(np.clip(cfg.lookahead_min_m + cfg.lookahead_time_s * speed,
                                  cfg.lookahead_min_m, cfg.lookahead_max_m))
        self._update_perturbation(geo, s, obs.stamp_ns, dt)
        if cfg.pass_side_from_car:
            geo.follow_car(s, (x, y, yaw))

        # Pursuit path: route samples ahead of the anchor, shifted sideways.
        samples = s + np.arange(0.0, cfg.path_horizon_m + cfg.path_step_m, cfg.path_step_m)
        base, _, normal = geo.frame(samples)
        offset = geo.avoidance_offset(samples) + self._perturbation_offset(samples)
        path = base + offset[:, None] * normal  # (K, 2)
        dist = np.hypot(path[:, 0] - x, path[:, 1] - y)
        ahead = np.flatnonzero(dist >= lookahead)
        target = path[ahead[0]] if len(ahead) else path[-1]
        self.last_target = target
        dx, dy = target[0] - x, target[1] - y
        c, sn = np.cos(yaw), np.sin(yaw)
        fwd, left = c * dx + sn * dy, -sn * dx + c * dy
        curvature = 2.0 * left / max(fwd * fwd + left * left, 1e-9)
        delta = np.arctan(curvature * self.vehicle_cfg.wheelbase)
        steering = delta / np.deg2rad(self.vehicle_cfg.max_steering_deg)

        v = cfg.cruise_speed
        if geo.turning(s - cfg.turn_slow_behind_m, s + lookahead + cfg.turn_slow_ahead_m,
                       np.deg2rad(cfg.turn_slow_deg)):
            v = min(v, cfg.turn_speed)
        if geo.avoiding(s, s + lookahead + 1.0):
            v = min(v, cfg.avoid_speed)
        if cfg.stop_at_goal:
            v = min(v, float(np.sqrt(2.0 * cfg.goal_decel * max(route.length - s, 0.0))))
        throttle = v / self.vehicle_cfg.max_speed if self.vehicle_cfg.max_speed > 0 else 0.0

        if cfg.steering_noise_std > 0:
            steering += self._rng.normal(0.0, cfg.steering_noise_std)
        if cfg.throttle_noise_std > 0:
            throttle += self._rng.normal(0.0, cfg.throttle_noise_std)
        return float(np.clip(steering, -1.0, 1.0)), float(np.clip(throttle, -1.0, 1.0))

    # ----- perturbations --------------------------------------------------------------------
    def _update_perturbation(self, geo, s, stamp_ns, dt):
        cfg = self.cfg
        p = self._perturbation
        if p is not None:
            if p['release_s'] is None and stamp_ns >= p['release_ns']:
                p['release_s'] = s
            if p['release_s'] is not None and s > p['release_s'] + cfg.recover_ramp_m:
                self._perturbation = None
        elif cfg.perturb_rate_hz > 0 and dt > 0:
            if self._rng.random() < 1.0 - np.exp(-cfg.perturb_rate_hz * dt):
                self._start_perturbation(geo, s, stamp_ns)
        p = self._perturbation
        self.perturbing = p is not None and p['release_s'] is None

    def _start_perturbation(self, geo, s, stamp_ns):
        cfg = self.cfg
        clear = cfg.perturb_clear_m
        if (geo.route.length - s < clear + cfg.recover_ramp_m
                or geo.turning(s - 1.0, s + clear, np.deg2rad(cfg.turn_slow_deg))
                or geo.avoiding(s - 1.0, s + clear)):
            return
        rooms = [geo.room(q) for q in np.arange(s, s + clear, 0.5)]
        side = 1.0 if self._rng.random() < 0.5 else -1.0
        room = min(r[0 if side > 0 else 1] for r in rooms) - cfg.wall_margin_m
        lo, hi = cfg.perturb_offset_m
        magnitude = min(float(self._rng.uniform(lo, hi)), room)
        hold = float(self._rng.uniform(*cfg.perturb_hold_s))
        if magnitude < lo or magnitude <= 0:
            return
        self._perturbation = {'s0': s, 'offset': side * magnitude,
                              'release_ns': stamp_ns + int(hold * 1e9), 'release_s': None}

    def _perturbation_offset(self, s):
        p = self._perturbation
        if p is None:
            return np.zeros_like(s)
        w = _smoothstep((s - p['s0']) / self.cfg.perturb_ramp_m)
        if p['release_s'] is not None:
            w = w * (1.0 - _smoothstep((s - p['release_s']) / self.cfg.recover_ramp_m))
        return w * p['offset']


def expert_factory(cfg=ExpertConfig()):
    """Return ``factory(car, seed) -> Expert`` for the evaluator and data collection."""
    def factory(car, seed):
        return Expert(car.world, cfg=cfg, vehicle_cfg=car.vehicle.cfg, seed=seed)
    return factory

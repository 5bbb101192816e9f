"""Pure pursuit on a route polyline: the forward-moving anchor, look-ahead target, curvature.

ROS-free (docs/control.md). The pose is the rear-axle centre (x, y, yaw) in the map frame, as
the simulated car's and the pose node's are; curvature is 1/m, + = left (REP-103). A route is
a navigation.road_graph.Route; ``RouteFrame`` extends it straight past both ends so targets and
projections near its start and its goal stay defined.
"""
import math

import numpy as np

from monet_ros.navigation.road_graph import Route


def lookahead_distance(speed, *, minimum, per_speed_s, maximum):
    """Return the look-ahead distance (m): ``minimum + per_speed_s * speed``, clamped."""
    return float(np.clip(minimum + per_speed_s * max(float(speed), 0.0), minimum, maximum))


def pursuit_curvature(pose, target):
    """Return the curvature of the arc from the rear axle at ``pose`` through ``target``.

    The classic pure-pursuit law: kappa = 2 * lateral / distance^2, with the target's lateral
    offset in the car frame (+ = left). A target on the rear axle gives 0.
    """
    x, y, yaw = (float(v) for v in pose)
    dx, dy = float(target[0]) - x, float(target[1]) - y
    c, s = math.cos(yaw), math.sin(yaw)
    forward, left = c * dx + s * dy, -s * dx + c * dy
    d2 = forward * forward + left * left
    return 0.0 if d2 < 1e-12 else 2.0 * left / d2


def curvature_to_steering(curvature, *, wheelbase_m, max_steering_rad):
    """Return the normalised steering (+ = left, unclipped) of a kinematic-bicycle curvature."""
    return math.atan(float(curvature) * wheelbase_m) / max_steering_rad


def steering_to_curvature(steering, *, wheelbase_m, max_steering_rad):
    """Return the curvature (1/m) that a normalised steering command drives."""
    return math.tan(float(steering) * max_steering_rad) / wheelbase_m


def vertex_turns(points):
    """Return (arc length of each interior vertex (V,), its signed turn in rad (V,), + = left)."""
    p = np.asarray(points, dtype=np.float64)
    d = np.diff(p, axis=0)  # (M, 2) -> (M - 1, 2)
    if len(d) < 2:
        return np.zeros(0), np.zeros(0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = (np.diff(heading) + np.pi) % (2.0 * np.pi) - np.pi
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])
    return s[1:-1], turn


class RouteFrame:
    """A route extended straight by ``extend_m`` past both ends, with segment frames.

    Arc length ``s`` is the route's own (0 at its first point, ``length`` at its goal); the
    extension runs from ``-extend_m`` to ``length + extend_m``.
    """

    def __init__(self, points, *, extend_m=6.0):
        route = points if isinstance(points, Route) else Route(points)
        if route.points.shape[0] < 2:
            raise ValueError('a route needs at least two distinct points')
        self.route = route
        self.length = route.length
        p = route.points
        first = (p[1] - p[0]) / np.hypot(*(p[1] - p[0]))
        last = (p[-1] - p[-2]) / np.hypot(*(p[-1] - p[-2]))
        self.points = np.vstack([p[0] - extend_m * first, p, p[-1] + extend_m * last])
        d = np.diff(self.points, axis=0)  # (M + 1, 2)
        seg_len = np.hypot(d[:, 0], d[:, 1])
        self.axes = d / seg_len[:, None]
        self.normals = np.stack([-self.axes[:, 1], self.axes[:, 0]], axis=1)
        self.arc_length = np.concatenate([[0.0], np.cumsum(seg_len)]) - extend_m
        self.turn_s, self.turn_angle = vertex_turns(route.points)

    def sample(self, s):
        """Return points (K, 2), unit axes (K, 2) and left normals (K, 2) at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        k = np.clip(np.searchsorted(self.arc_length, s, side='right') - 1, 0, len(self.axes) - 1)
        base = self.points[k] + (s - self.arc_length[k])[:, None] * self.axes[k]
        return base, self.axes[k], self.normals[k]

    def project(self, xy, s_min, s_max):
        """Project points ``xy`` (K, 2) on the part [s_min, s_max]: (along (K,), lateral (K,)).

        Lateral is the signed distance (+ = left) to the nearest point of that part; along its
        arc length. Beyond a convex vertex, where the nearest point is the vertex of two
        segments, the segment the point lies most to the side of gives the sign.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        lo = np.searchsorted(self.arc_length, s_min, side='right') - 1
        hi = np.searchsorted(self.arc_length, s_max, side='left')
        lo = int(np.clip(lo, 0, len(self.axes) - 1))
        hi = int(np.clip(hi, lo + 1, len(self.axes)))
        starts = self.points[lo:hi]                       # (S, 2)
        axes, normals = self.axes[lo:hi], self.normals[lo:hi]
        s0 = np.maximum(self.arc_length[lo:hi], s_min)
        s1 = np.minimum(self.arc_length[lo + 1:hi + 1], s_max)
        rel = xy[:, None, :] - starts[None, :, :]         # (K, S, 2)
        along = np.einsum('ksj,sj->ks', rel, axes) + self.arc_length[lo:hi][None, :]
        along = np.clip(along, s0[None, :], s1[None, :])
        closest = starts[None] + (along - self.arc_length[lo:hi][None, :])[..., None] * axes
        off = xy[:, None, :] - closest                    # (K, S, 2)
        dist = np.hypot(off[..., 0], off[..., 1])
        side = np.einsum('ksj,sj->ks', off, normals)
        # Ties at a shared vertex go to the segment with the larger sideways component.
        key = dist * (1.0 + 1e-6) - 1e-6 * np.abs(side)
        best = np.argmin(key, axis=1)
        rows = np.arange(xy.shape[0])
        sign = np.where(side[rows, best] < 0.0, -1.0, 1.0)
        return along[rows, best], sign * dist[rows, best]

    def turning(self, s_lo, s_hi, min_angle_rad):
        """Whether the route turns by at least ``min_angle_rad`` at a vertex in [s_lo, s_hi]."""
        sel = (self.turn_s >= s_lo) & (self.turn_s <= s_hi)
        return bool(np.any(np.abs(self.turn_angle[sel]) >= min_angle_rad))


class RouteAnchor:
    """The car's arc length on the route, moving within a window per update.

    As episode.SimCar's and route_tracker.RouteTracker's anchor: per update it may move back
    ``back_m`` and ahead ``ahead_m``, so a route passing near itself keeps moving on. A new
    route is anchored in its first ``ahead_m``; if the car is farther than ``reanchor_m`` from
    that part (a route received late), anywhere on it.
    """

    def __init__(self, *, back_m=0.5, ahead_m=2.0, reanchor_m=1.0):
        if back_m < 0 or not ahead_m > 0 or not reanchor_m > 0:
            raise ValueError('anchor: back_m must be >= 0, ahead_m and reanchor_m > 0')
        self.back_m, self.ahead_m, self.reanchor_m = float(back_m), float(ahead_m), reanchor_m
        self.route = None
        self.s = 0.0

    def reset(self):
        """Forget the route; the next update anchors afresh."""
        self.route = None

    def update(self, route, xy):
        """Return the RouteProjection of ``xy`` on ``route`` (a Route) within the window."""
        if route is not self.route:
            self.route = route
            proj = route.nearest(xy, s_max=self.ahead_m)
            if proj.distance > self.reanchor_m:
                proj = route.nearest(xy)
        else:
            proj = route.nearest(xy, s_min=self.s - self.back_m, s_max=self.s + self.ahead_m)
        self.s = proj.s
        return proj

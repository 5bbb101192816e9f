"""Per-step task labels (ST, SI, LT, RT, CA) from route and world geometry, never from commands.

Used for evaluation and for fitting the task decoder only; training never reads them.

Rules, at the car's anchor ``s`` (arc length of its nearest route point), first match wins:

1. ``CA`` (collision avoidance): some box blocks the route corridor and ``s`` lies in
   ``[s_lo - ca_ahead_m, s_hi + ca_behind_m]``. A box blocks when, in the frame of a route
   segment its centre projects onto, its footprint's lateral extent overlaps
   ``[-ca_half_width_m, +ca_half_width_m]``; ``[s_lo, s_hi]`` is its extent along the route.
   A route that passes the same box twice (out and back) meets it twice.
   Defaults: 3.0 m ahead of the box's near edge until 0.5 m past its far edge; half width
   0.45 m (car half width 0.15 m + 0.30 m clearance).
2. ``LT`` / ``RT`` (turn): the route's signed heading changes at its vertices with arc length in
   ``[s - turn_after_m, s + turn_before_m]`` sum to at least ``turn_min_deg`` in magnitude;
   positive (counter-clockwise) is ``LT``. Defaults: 3.0 m before to 1.0 m after the vertex,
   45 deg. Turns at intersections and at corners of one corridor count alike; an S-bend that
   cancels out is not a turn.
3. ``SI`` (straight through an intersection): a road-graph node of degree >= 3 lies on the
   route (within 5 cm) strictly between its start and its end, with arc length in the same
   window as turns (3.0 m before to 1.0 m after). The route's end is a goal, not a crossing.
4. ``ST`` otherwise (straight corridor).

SI stays distinct here; the decoder merges SI into ST.
"""
from dataclasses import dataclass

import numpy as np

TASKS = ('ST', 'SI', 'LT', 'RT', 'CA')
ST, SI, LT, RT, CA = range(len(TASKS))

# A graph node this close to the route polyline is on it.
_ON_ROUTE_TOL = 0.05


@dataclass(frozen=True)
class TaskLabelConfig:
    """Windows and thresholds of the labelling rules (module docstring)."""

    turn_before_m: float = 3.0
    turn_after_m: float = 1.0
    turn_min_deg: float = 45.0
    intersection_before_m: float = 3.0
    intersection_after_m: float = 1.0
    intersection_min_degree: int = 3
    ca_ahead_m: float = 3.0
    ca_behind_m: float = 0.5
    ca_half_width_m: float = 0.45

    def __post_init__(self):
        for name in ('turn_before_m', 'turn_after_m', 'intersection_before_m',
                     'intersection_after_m', 'ca_ahead_m', 'ca_behind_m'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'tasks.{name} must be >= 0, got {getattr(self, name)}')
        if not 0 < self.turn_min_deg < 180:
            raise ValueError(f'tasks.turn_min_deg must be in (0, 180), got {self.turn_min_deg}')
        if self.intersection_min_degree < 3:
            raise ValueError('tasks.intersection_min_degree must be >= 3, got '
                             f'{self.intersection_min_degree}')
        if not self.ca_half_width_m > 0:
            raise ValueError(f'tasks.ca_half_width_m must be > 0, got {self.ca_half_width_m}')


@dataclass(frozen=True)
class BoxExtent:
    """A box in route coordinates: along-route interval [s_lo, s_hi], lateral [lat_lo, lat_hi].

    Lateral is positive to the left of the route direction; the frame is that of the route
    segment the box centre projects onto.
    """

    s_lo: float
    s_hi: float
    lat_lo: float
    lat_hi: float
    s_center: float
    segment: int


def wrap_angle(angle):
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def segment_headings(route):
    """Return the (M - 1,) heading (rad, CCW from +x) of every route segment."""
    d = np.diff(route.points, axis=0)  # (M, 2) -> (M - 1, 2)
    return np.arctan2(d[:, 1], d[:, 0])


def vertex_turns(route):
    """Return (s, turn) of the route's interior vertices: arc length and signed heading change."""
    if route.points.shape[0] < 3:
        return np.zeros(0), np.zeros(0)
    heading = segment_headings(route)
    return route.arc_length[1:-1].copy(), wrap_angle(np.diff(heading))


def _extent_on_segment(route, corners, k, s_center, point):
    axis = route.points[k + 1] - route.points[k]
    axis = axis / np.hypot(*axis)
    normal = np.array([-axis[1], axis[0]])
    rel = corners - point  # (4, 2)
    along = rel @ axis
    lateral = rel @ normal
    return BoxExtent(s_lo=float(s_center + along.min()), s_hi=float(s_center + along.max()),
                     lat_lo=float(lateral.min()), lat_hi=float(lateral.max()),
                     s_center=float(s_center), segment=int(k))


def box_extents(route, corners, max_lateral=2.0):
    """Project a box footprint (4, 2) onto every passage of the route near it: [BoxExtent].

    A passage is a route segment onto which the box centre projects inside the segment and
    within ``max_lateral`` metres; a route that drives down a corridor twice meets the box
    twice. A box beside no segment (only near a vertex) gets the nearest point's extent.
    """
    corners = np.asarray(corners, dtype=float).reshape(-1, 2)
    if route.points.shape[0] < 2:
        raise ValueError('a route of one point has no direction to project boxes on')
    center = corners.mean(axis=0)
    a = route.points[:-1]
    e = route.points[1:] - a  # (M - 1, 2)
    seg_len = np.hypot(e[:, 0], e[:, 1])
    t = np.einsum('ij,ij->i', center - a, e) / seg_len ** 2
    closest = a + np.clip(t, 0.0, 1.0)[:, None] * e
    dist = np.hypot(*(closest - center).T)
    out = []
    for k in np.flatnonzero((t >= 0.0) & (t <= 1.0) & (dist <= max_lateral)):
        s_center = route.arc_length[k] + t[k] * seg_len[k]
        # A centre projecting onto the shared vertex of two collinear segments is one passage.
        if any(abs(s_center - x.s_center) < 1e-3 for x in out):
            continue
        out.append(_extent_on_segment(route, corners, k, s_center, closest[k]))
    if not out:
        proj = route.nearest(center)
        out.append(_extent_on_segment(route, corners, proj.segment, proj.s, proj.point))
    return out


def _nodes_on_route(route, graph, min_degree):
    """Arc lengths where graph nodes of degree >= ``min_degree`` lie on the route."""
    if graph is None or route.points.shape[0] < 2:
        return np.zeros(0)
    degree = np.zeros(graph.num_nodes, dtype=int)
    for i, j in graph.edges:
        degree[i] += 1
        degree[j] += 1
    a = route.points[:-1]
    e = route.points[1:] - a  # (M - 1, 2)
    seg_len = np.hypot(e[:, 0], e[:, 1])
    hits = []
    for node in graph.nodes[degree >= min_degree]:
        t = np.clip(np.einsum('ij,ij->i', node - a, e) / seg_len ** 2, 0.0, 1.0)
        closest = a + t[:, None] * e
        dist = np.hypot(*(closest - node).T)
        for k in np.flatnonzero(dist <= _ON_ROUTE_TOL):
            s = route.arc_length[k] + t[k] * seg_len[k]
            # A loop passes a node twice; the two ends of adjacent segments are one passage.
            if not any(abs(s - h) < 1e-6 for h in hits):
                hits.append(float(s))
    hits = np.array(sorted(hits))
    return hits[(hits > _ON_ROUTE_TOL) & (hits < route.length - _ON_ROUTE_TOL)]


class TaskLabeler:
    """Labels positions along one route; geometry is precomputed, a label is a few compares.

    ``graph`` (a RoadGraph) supplies intersection degrees; ``boxes`` are the world's obstacles
    (objects with ``corners()``, or (4, 2) corner arrays).
    """

    def __init__(self, route, graph, boxes=(), cfg=TaskLabelConfig()):
        self.route = route
        self.cfg = cfg
        self.turn_s, self.turn_angle = vertex_turns(route)
        self.intersection_s = _nodes_on_route(route, graph, cfg.intersection_min_degree)
        extents = []
        for box in boxes:
            corners = box.corners() if hasattr(box, 'corners') else box
            w = cfg.ca_half_width_m
            extents += [x for x in box_extents(route, corners) if x.lat_lo < w and x.lat_hi > -w]
        self.blocking_boxes = tuple(extents)

    def label_index_at(self, s):
        """Index into TASKS of the label at arc length ``s`` (scalar or array)."""
        s = np.asarray(s, dtype=float)
        cfg = self.cfg
        out = np.full(s.shape, ST, dtype=np.int64)
        # Lowest priority first, so later rules overwrite.
        if len(self.intersection_s):
            near = ((self.intersection_s[None, :] >= s.reshape(-1, 1) - cfg.intersection_after_m)
                    & (self.intersection_s[None, :] <= s.reshape(-1, 1)
                       + cfg.intersection_before_m))
            out[np.any(near, axis=1).reshape(s.shape)] = SI
        if len(self.turn_s):
            flat = s.reshape(-1, 1)
            window = ((self.turn_s[None, :] >= flat - cfg.turn_after_m)
                      & (self.turn_s[None, :] <= flat + cfg.turn_before_m))
            net = (window * self.turn_angle[None, :]).sum(axis=1).reshape(s.shape)
            limit = np.deg2rad(cfg.turn_min_deg)
            out[net >= limit] = LT
            out[net <= -limit] = RT
        for ext in self.blocking_boxes:
            out[(s >= ext.s_lo - cfg.ca_ahead_m) & (s <= ext.s_hi + cfg.ca_behind_m)] = CA
        return out

    def label_at(self, s):
        """Task name at arc length ``s`` (a scalar)."""
        return TASKS[int(self.label_index_at(float(s)))]

    def label(self, pose, *, s_min=None, s_max=None):
        """Task name for a pose (x, y[, yaw]) anchored on the route (window as Route.nearest)."""
        return self.label_at(self.route.nearest(pose, s_min=s_min, s_max=s_max).s)

    def labels_along(self, s_values):
        """Task names (list) for a sequence of arc lengths."""
        return [TASKS[int(i)] for i in np.atleast_1d(self.label_index_at(s_values))]

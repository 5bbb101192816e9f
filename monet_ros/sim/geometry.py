"""Exact 2D geometry of a corridor world: wall segments, ray casting, free space, collisions.

Everything is plain numpy in the world/map frame (metres, radians, x forward / y left, yaw CCW);
the camera, the LiDAR, the vehicle and the occupancy grid all read the same segments.
"""
from dataclasses import dataclass

import numpy as np

# Segment kinds: the camera shades them differently, the LiDAR treats them alike.
WALL = 0
BOX = 1
KIND_NAMES = {WALL: 'wall', BOX: 'box'}

# Slack on the segment parameter so a ray through the shared corner of two walls cannot slip
# between them through rounding.
_EDGE_SLACK = 1e-9


@dataclass(frozen=True)
class Footprint:
    """The car's rectangle relative to its pose (the rear-axle centre, x forward)."""

    length: float = 0.5
    width: float = 0.3
    # Distance from the rear axle back to the rear bumper.
    rear_overhang: float = 0.12

    def __post_init__(self):
        if not (self.length > 0 and self.width > 0):
            raise ValueError(f'footprint length and width must be > 0, got '
                             f'{self.length} x {self.width}')
        if not 0 <= self.rear_overhang <= self.length:
            raise ValueError(f'rear_overhang must be in [0, length], got {self.rear_overhang}')


@dataclass(frozen=True)
class RayHits:
    """Nearest hit per ray: distance in units of the direction vectors, segment and position.

    ``distance`` is inf and ``segment`` is -1 where a ray hits nothing within range;
    ``along`` is the hit's coordinate along its segment's direction (texture coordinate).
    """

    distance: np.ndarray
    segment: np.ndarray
    kind: np.ndarray
    along: np.ndarray


def rotated_rect_corners(center, length, width, yaw):
    """Return the (4, 2) corners (CCW) of a rectangle centred at ``center`` rotated by ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    half = np.array([[length, width], [-length, width], [-length, -width], [length, -width]])
    half = half * 0.5
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(center, dtype=float) + half @ rot.T


def footprint_corners(pose, footprint):
    """Return the (4, 2) corners of the car's footprint at ``pose`` = (x, y, yaw)."""
    x, y, yaw = (float(v) for v in pose)
    # The rectangle's centre sits ahead of the rear axle by half the length minus the overhang.
    offset = 0.5 * footprint.length - footprint.rear_overhang
    center = (x + offset * np.cos(yaw), y + offset * np.sin(yaw))
    return rotated_rect_corners(center, footprint.length, footprint.width, yaw)


def polygon_edges(corners):
    """Return the (start, end) arrays of a closed polygon's edges, each (K, 2)."""
    corners = np.asarray(corners, dtype=float)
    # Index shift instead of np.roll: this runs at every vehicle step.
    return corners, corners[np.r_[1:len(corners), 0]]


def points_in_convex_polygon(points, corners):
    """Boolean mask of ``points`` (N, 2) inside (or on) the CCW convex polygon ``corners``."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    a, b = polygon_edges(corners)
    e = b - a
    # Cross product of each edge with (point - edge start): >= 0 on the left of every CCW edge.
    rel = points[:, None, :] - a[None, :, :]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return np.all(cross >= -1e-12, axis=1)


def segments_intersect(p0, p1, q0, q1):
    """Matrix (K, M) of whether segments ``p0->p1`` (K, 2) cross segments ``q0->q1`` (M, 2).

    Touching counts as crossing, so a footprint resting exactly on a wall is a collision.
    """
    p0, p1, q0, q1 = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (p0, p1, q0, q1))
    r = p1 - p0
    s = q1 - q0
    qp = q0[None, :, :] - p0[:, None, :]
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]
    t_num = qp[..., 0] * s[None, :, 1] - qp[..., 1] * s[None, :, 0]
    u_num = qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]
    with np.errstate(divide='ignore', invalid='ignore'):
        t = t_num / denom
        u = u_num / denom
    crossing = (np.abs(denom) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    # Collinear overlapping segments (denominator zero, both cross products zero).
    collinear = (np.abs(denom) <= 1e-15) & (np.abs(t_num) <= 1e-12)
    if np.any(collinear):
        rr = np.maximum(np.einsum('ij,ij->i', r, r), 1e-30)[:, None]
        ta = np.einsum('kmj,kj->km', qp, r) / rr
        tb = np.einsum('kmj,kj->km', qp + s[None, :, :], r) / rr
        overlap = (np.maximum(ta, tb) >= 0) & (np.minimum(ta, tb) <= 1)
        crossing |= collinear & overlap
    return crossing


def point_segment_distance(point, a, b):
    """Distance from ``point`` (2,) to each segment ``a->b`` (M, 2)."""
    point = np.asarray(point, dtype=float)
    e = b - a
    ee = np.maximum(np.einsum('ij,ij->i', e, e), 1e-30)
    t = np.clip(np.einsum('ij,ij->i', point - a, e) / ee, 0.0, 1.0)
    closest = a + t[:, None] * e
    return np.hypot(*(closest - point).T)


def rect_union_boundary(rects):
    """Exact boundary of a union of axis-aligned rectangles as maximal wall segments.

    ``rects`` is (K, 4) of (x_min, y_min, x_max, y_max). Returns ``(starts, ends)``, each (M, 2),
    oriented so that free space lies on the left of every segment (CCW around free space).
    """
    rects = np.asarray(rects, dtype=float).reshape(-1, 4)
    if len(rects) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    xs = np.unique(np.concatenate([rects[:, 0], rects[:, 2]]))
    ys = np.unique(np.concatenate([rects[:, 1], rects[:, 3]]))
    cx = 0.5 * (xs[:-1] + xs[1:])
    cy = 0.5 * (ys[:-1] + ys[1:])
    # Compressed grid: a cell between consecutive distinct coordinates is wholly in or out.
    inside = np.zeros((len(cx), len(cy)), dtype=bool)
    for x0, y0, x1, y1 in rects:
        inside |= ((cx >= x0) & (cx <= x1))[:, None] & ((cy >= y0) & (cy <= y1))[None, :]
    # Pad with empty cells so the outermost edges are found like the inner ones.
    free = np.zeros((len(cx) + 2, len(cy) + 2), dtype=bool)
    free[1:-1, 1:-1] = inside
    starts, ends = [], []

    def emit_runs(flags, fixed, coords, vertical, free_positive):
        # Merge consecutive boundary pieces on the same line with free space on the same side.
        j = 0
        n = len(flags)
        while j < n:
            if not flags[j]:
                j += 1
                continue
            k = j
            while k + 1 < n and flags[k + 1]:
                k += 1
            lo, hi = coords[j], coords[k + 1]
            if vertical:
                # Free on +x: walk downwards keeps free space on the left.
                a, b = ((fixed, hi), (fixed, lo)) if free_positive else ((fixed, lo), (fixed, hi))
            else:
                a, b = ((lo, fixed), (hi, fixed)) if free_positive else ((hi, fixed), (lo, fixed))
            starts.append(a)
            ends.append(b)
            j = k + 1

    # Vertical lines x = xs[i]: compare cell column i-1 (left) with i (right); padded index + 1.
    for i, x in enumerate(xs):
        left = free[i, 1:-1]
        right = free[i + 1, 1:-1]
        emit_runs(right & ~left, x, ys, True, True)
        emit_runs(left & ~right, x, ys, True, False)
    for j, y in enumerate(ys):
        below = free[1:-1, j]
        above = free[1:-1, j + 1]
        emit_runs(above & ~below, y, xs, False, True)
        emit_runs(below & ~above, y, xs, False, False)
    return np.array(starts, dtype=float), np.array(ends, dtype=float)


class RayCaster:
    """Vectorised ray / segment intersection over a fixed set of tagged segments.

    Every ray is tested against every segment within range (segments farther than
    ``max_range`` from the origin are pruned first), which for indoor worlds of a few hundred
    segments is a single (rays x segments) numpy pass.
    """

    def __init__(self, starts, ends, kinds):
        self.starts = np.asarray(starts, dtype=float).reshape(-1, 2)
        self.ends = np.asarray(ends, dtype=float).reshape(-1, 2)
        self.kinds = np.asarray(kinds, dtype=np.int8).reshape(-1)
        if not len(self.starts) == len(self.ends) == len(self.kinds):
            raise ValueError('starts, ends and kinds must have the same length')
        e = self.ends - self.starts
        length = np.hypot(e[:, 0], e[:, 1])
        if np.any(length <= 0):
            raise ValueError('segments must have a positive length')
        self.directions = e / length[:, None]
        # Texture coordinate of a hit = its projection on the segment's unit direction, so
        # collinear walls share one continuous coordinate.
        self.along_offset = np.einsum('ij,ij->i', self.starts, self.directions)

    def __len__(self):
        return len(self.starts)

    def cast(self, origin, directions, max_range=np.inf, kind=None):
        """Nearest hit along each ray ``origin + t * directions[r]`` with ``0 < t <= max_range``.

        ``directions`` is (R, 2) and need not be unit length: ``distance`` is in units of each
        direction vector (unit vectors give metres, camera rays with unit forward component give
        depth). ``kind`` restricts the search to segments of that kind (WALL or BOX).
        """
        origin = np.asarray(origin, dtype=float).reshape(2)
        directions = np.asarray(directions, dtype=float).reshape(-1, 2)
        n_rays = len(directions)
        distance = np.full(n_rays, np.inf)
        segment = np.full(n_rays, -1, dtype=np.int64)
        along = np.zeros(n_rays)
        select = np.ones(len(self), dtype=bool) if kind is None else self.kinds == kind
        if np.isfinite(max_range):
            norms = np.hypot(directions[:, 0], directions[:, 1])
            reach = float(max_range) * float(norms.max(initial=0.0))
            select &= point_segment_distance(origin, self.starts, self.ends) <= reach
        idx = np.flatnonzero(select)
        if n_rays == 0 or len(idx) == 0:
            return RayHits(distance, segment, np.full(n_rays, -1, dtype=np.int8), along)
        a = self.starts[idx]
        e = self.ends[idx] - a
        ao = a - origin
        dx, dy = directions[:, 0:1], directions[:, 1:2]
        # origin + t d = a + s e  ->  t = (ao x e) / (d x e),  s = (ao x d) / (d x e).
        denom = dx * e[None, :, 1] - dy * e[None, :, 0]
        t_num = ao[None, :, 0] * e[None, :, 1] - ao[None, :, 1] * e[None, :, 0]
        s_num = ao[None, :, 0] * dy - ao[None, :, 1] * dx
        with np.errstate(divide='ignore', invalid='ignore'):
            t = t_num / denom
            s = s_num / denom
        valid = ((np.abs(denom) > 1e-15) & (t > 1e-12) & (s >= -_EDGE_SLACK)
                 & (s <= 1.0 + _EDGE_SLACK))
        t = np.where(valid, t, np.inf)
        best = np.argmin(t, axis=1)
        rows = np.arange(n_rays)
        distance = t[rows, best]
        hit = np.isfinite(distance) & (distance <= max_range)
        distance = np.where(hit, distance, np.inf)
        segment = np.where(hit, idx[best], -1)
        kinds = np.where(hit, self.kinds[idx[best]], -1).astype(np.int8)
        seg_len = np.hypot(e[best, 0], e[best, 1])
        along = np.where(hit, self.along_offset[idx[best]] + s[rows, best] * seg_len, 0.0)
        return RayHits(distance, segment, kinds, along)


@dataclass(frozen=True)
class OccupancyGrid:
    """A 2D occupancy grid in the map frame, laid out as nav_msgs/OccupancyGrid.

    ``data[row, col]`` is 100 (occupied) or 0 (free); row 0 is the lowest y. Cell (row, col)
    covers x in [origin_x + col * resolution, origin_x + (col + 1) * resolution), likewise y.
    """

    data: np.ndarray
    resolution: float
    origin_x: float
    origin_y: float

    OCCUPIED = 100
    FREE = 0

    @property
    def occupied(self):
        """Boolean (rows, cols) mask of occupied cells."""
        return self.data == self.OCCUPIED

    @property
    def shape(self):
        return self.data.shape

    def cell_centers(self):
        """Return (xs, ys): the x of every column centre and the y of every row centre."""
        rows, cols = self.data.shape
        xs = self.origin_x + (np.arange(cols) + 0.5) * self.resolution
        ys = self.origin_y + (np.arange(rows) + 0.5) * self.resolution
        return xs, ys

    def world_to_cell(self, points):
        """Return integer (row, col) arrays of the cells holding ``points`` (N, 2)."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        col = np.floor((points[:, 0] - self.origin_x) / self.resolution).astype(np.int64)
        row = np.floor((points[:, 1] - self.origin_y) / self.resolution).astype(np.int64)
        return row, col

    def cell_to_world(self, row, col):
        """Return the (N, 2) map-frame centres of cells ``(row, col)``."""
        row = np.asarray(row, dtype=float)
        col = np.asarray(col, dtype=float)
        return np.stack([self.origin_x + (col + 0.5) * self.resolution,
                         self.origin_y + (row + 0.5) * self.resolution], axis=-1)

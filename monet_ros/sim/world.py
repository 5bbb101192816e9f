"""The simulated indoor world: corridors, seeded box obstacles, spawn poses and the road graph.

A world is described in YAML (shipped ones live in ``monet_ros/sim/worlds``) and built by
``load_world(name_or_path, seed)``. Schema (all lengths in metres, map frame, x east, y north)::

    name: env1                       # optional; defaults to the file's stem
    description: free text
    wall_height: 2.5                 # camera renders walls this tall
    corridors:                       # straight, axis-aligned centreline segments
      - {name: south, start: [1, 1], end: [70, 1], width: 2.0}
    obstacle_areas:                  # where boxes may stand, by corridor and distance along it
      - {corridor: south, along: [5, 13], count: [0, 2]}   # count drawn in [lo, hi]
    obstacles:                       # how boxes are drawn (see ObstacleConfig)
      size_min: [0.3, 0.3]           # [length, width] lower bounds
      size_max: [0.6, 0.6]
      height: [0.4, 0.8]
      yaw_max_deg: 20                # boxes are turned by up to this much off the corridor axis
      min_gap: 1.0                   # free width left beside every box (car 0.3 m + margin)
      total: null                    # an int places exactly that many boxes over all areas
    spawns:                          # named start poses, collision-free for the default car
      - {name: start, x: 3.0, y: 1.0, yaw_deg: 0}

Free space is the union of the corridor rectangles; the outer walls are its exact boundary.
A corridor end either lies on another corridor's centreline (a T junction: the rectangle stops
there), coincides with another corridor's end (a corner: both extend by half their width), or is
free (a dead end, extended by half the width so its end node has clearance). Two corridors
crossing in their interiors make a four-way intersection. The road graph has a node at every
corridor end and centreline crossing and an edge along the centreline between neighbours.

A world is bounded: its occupancy grid at 0.05 m (what ``up sim`` and ``monet-ros export-map``
rasterise) may have at most MAX_GRID_CELLS cells, and World() refuses a bigger one in one line
naming the corridor that reaches farthest, before the walls, the graph or any grid exist.
"""
from dataclasses import dataclass, field
import math
import pathlib
from typing import List, Optional, Tuple

import numpy as np

from monet_ros import configio
from monet_ros.sim import geometry
from monet_ros.sim.geometry import BOX, Footprint, WALL

WORLDS_DIR = pathlib.Path(__file__).resolve().parent / 'worlds'
_TOL = 1e-6

# The shipped worlds that are only ever driven to be judged, never to train: heldout and heldout2
# (held-out test worlds: heldout2 is run once per candidate, at the end) and val1 (the validation
# world recipe choices are tuned on). `monet-ros collect` refuses to record them (in any copy of
# their layout) except those named in COLLECT_ALLOWED_EVALUATION_WORLDS, with the reason.
EVALUATION_WORLDS = ('heldout', 'heldout2', 'val1')
COLLECT_ALLOWED_EVALUATION_WORLDS = {
    # tools/build_study_data.sh records it into ds_heldout: the held-out frames the study judges
    # task specificity on; no run trains on them (study/study.yaml heldout_data).
    'heldout': 'held-out frames for the task-specificity analysis only',
}

# The most cells an occupancy grid of a world may have: 2**24 (16.8 M cells, 16 MiB of int8, a
# 204.8 m square at 0.05 m). The largest shipped world, env2 (88 x 35 m), is 1780 x 720 = 1.28 M
# cells at 0.05 m, so the bound leaves it 13x room. What a grid costs downstream sets the limit:
# occupancy_grid peaks at 2 bytes a cell, but the pose node's map (its signed distance field,
# gradients and likelihood field, navigation/localisation.py OccupancyMap) peaks near 61 bytes a
# cell (tracemalloc, env2), so 2**24 cells keep it near 1 GiB. A world asking for more (a typo
# in a coordinate, a kilometre loop) is refused by World() in one line before any allocation.
MAX_GRID_CELLS = 2 ** 24
# The grid every World is checked at when it is built: `monet-ros export-map` and `up sim`
# rasterise at 0.05 m (bringup.MAP_RESOLUTION) with occupancy_grid's default padding. A finer
# occupancy_grid(resolution) is checked again at its own resolution.
GRID_RESOLUTION = 0.05
GRID_PADDING = 0.5


@dataclass
class CorridorSpec:
    """A straight corridor: axis-aligned centreline from ``start`` to ``end`` and its width."""

    name: str = ''
    start: Tuple[float, float] = (0.0, 0.0)
    end: Tuple[float, float] = (10.0, 0.0)
    width: float = 2.0


@dataclass
class ObstacleAreaSpec:
    """A stretch of one corridor where boxes may be placed, and how many to draw there."""

    corridor: str = ''
    # Distances from the corridor's start along its centreline, bounding the box centres.
    along: Tuple[float, float] = (0.0, 0.0)
    count: Tuple[int, int] = (0, 1)


@dataclass
class ObstacleConfig:
    """Random box obstacles: sizes, clearances, and an optional fixed total count."""

    size_min: Tuple[float, float] = (0.3, 0.3)
    size_max: Tuple[float, float] = (0.6, 0.6)
    height: Tuple[float, float] = (0.4, 0.8)
    yaw_max_deg: float = 20.0
    # Free corridor width left beside every box: the 0.3 m car plus 0.35 m margin each side.
    min_gap: float = 1.0
    # Boxes stand this far off the walls (so box and wall segments never touch).
    wall_clearance: float = 0.05
    # Free length along a corridor between two boxes, so the car can weave between them.
    spacing: float = 1.5
    # Boxes keep this far from the mouth of any junction and from road-graph nodes.
    junction_clearance: float = 0.5
    spawn_clearance: float = 2.0
    # When set, exactly this many boxes over all areas (areas drawn by length), else per area.
    total: Optional[int] = None
    max_tries: int = 300


@dataclass
class SpawnSpec:
    """A named start pose; yaw in degrees, CCW from +x."""

    name: str = ''
    x: float = 0.0
    y: float = 0.0
    yaw_deg: float = 0.0


@dataclass
class WorldDescription:
    """The YAML world description (schema in this module's docstring)."""

    name: str = ''
    description: str = ''
    wall_height: float = 2.5
    corridors: List[CorridorSpec] = field(default_factory=list)
    obstacle_areas: List[ObstacleAreaSpec] = field(default_factory=list)
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    spawns: List[SpawnSpec] = field(default_factory=list)


@dataclass(frozen=True)
class Box:
    """A box obstacle: centre, footprint size (length along its yaw, width), yaw and height."""

    x: float
    y: float
    length: float
    width: float
    yaw: float
    height: float

    def corners(self):
        """Return the (4, 2) CCW corners of the box's footprint."""
        return geometry.rotated_rect_corners((self.x, self.y), self.length, self.width, self.yaw)


class WorldError(ValueError):
    """A world description that does not describe a valid world."""


@dataclass(frozen=True)
class _Corridor:
    name: str
    start: np.ndarray
    end: np.ndarray
    width: float
    axis: np.ndarray      # unit vector start -> end
    normal: np.ndarray    # unit vector to the left of the axis
    length: float
    rect: Tuple[float, float, float, float]


def available_worlds():
    """Names of the shipped worlds (the YAML files in ``monet_ros/sim/worlds``)."""
    return sorted(p.stem for p in WORLDS_DIR.glob('*.yaml'))


def load_world(name_or_path, seed=0, overrides=None):
    """Build a world from a shipped name ('env1') or a YAML path, boxes drawn from ``seed``.

    ``overrides`` is a nested mapping applied over the YAML (e.g. ``{'obstacles': {'total': 0}}``
    for an obstacle-free world).
    """
    text = str(name_or_path)
    path = pathlib.Path(text)
    if not (text.endswith(('.yaml', '.yml')) or '/' in text):
        path = WORLDS_DIR / f'{text}.yaml'
        if not path.exists():
            raise WorldError(f'unknown world {text!r}; shipped worlds: {available_worlds()}')
    data = configio.load_yaml(path)
    try:
        desc = configio.from_dict(WorldDescription, data, where=str(path))
        if overrides:
            desc = configio.merge(WorldDescription, desc, overrides)
    except configio.ConfigError as exc:
        raise WorldError(str(exc)) from None
    if not desc.name:
        desc.name = path.stem
    return World(desc, seed=seed)


def _as_description(desc):
    if isinstance(desc, WorldDescription):
        return desc
    if isinstance(desc, dict):
        try:
            return configio.from_dict(WorldDescription, desc)
        except configio.ConfigError as exc:
            raise WorldError(str(exc)) from None
    raise WorldError(f'expected a WorldDescription or a mapping, got {type(desc).__name__}')


def _build_corridors(specs):
    if not specs:
        raise WorldError('a world needs at least one corridor')
    names = [c.name for c in specs]
    if len(set(names)) != len(names) or any(not n for n in names):
        raise WorldError(f'corridor names must be unique and non-empty, got {names}')
    raw = []
    for c in specs:
        start = np.asarray(c.start, dtype=float)
        end = np.asarray(c.end, dtype=float)
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))
                and math.isfinite(c.width)):
            raise WorldError(f'corridor {c.name!r}: start, end and width must be finite, got '
                             f'{c.start} -> {c.end}, width {c.width}')
        delta = end - start
        length = float(np.hypot(*delta))
        if length <= _TOL:
            raise WorldError(f'corridor {c.name!r}: start and end coincide')
        if min(abs(delta[0]), abs(delta[1])) > _TOL:
            raise WorldError(f'corridor {c.name!r}: centreline must be axis-aligned, '
                             f'got {c.start} -> {c.end}')
        if not c.width > 0:
            raise WorldError(f'corridor {c.name!r}: width must be > 0, got {c.width}')
        axis = delta / length
        raw.append((c, start, end, axis, length))

    def on_interior(p, other):
        _, s, e, axis, length = other
        rel = p - s
        along = float(rel @ axis)
        lateral = abs(float(rel[0] * axis[1] - rel[1] * axis[0]))
        return lateral <= _TOL and _TOL < along < length - _TOL

    # Collinear corridors may meet end to end but must not overlap along their length.
    for i, a in enumerate(raw):
        for b in raw[i + 1:]:
            if abs(abs(float(a[3] @ b[3])) - 1.0) < _TOL:
                if on_interior(b[1], a) or on_interior(b[2], a) or on_interior(a[1], b) \
                        or on_interior(a[2], b):
                    raise WorldError(f'corridors {a[0].name!r} and {b[0].name!r} overlap '
                                     f'along their length')
    corridors = []
    for i, (c, start, end, axis, length) in enumerate(raw):
        others = [o for j, o in enumerate(raw) if j != i]
        ext = []
        for p in (start, end):
            if any(on_interior(p, o) for o in others):
                ext.append(0.0)                      # T junction: the through corridor covers it
            else:
                ext.append(0.5 * c.width)            # corner or dead end
        p0 = start - axis * ext[0]
        p1 = end + axis * ext[1]
        normal = np.array([-axis[1], axis[0]])
        half = 0.5 * c.width * np.abs(normal)
        lo = np.minimum(p0, p1) - half
        hi = np.maximum(p0, p1) + half
        corridors.append(_Corridor(c.name, start, end, float(c.width), axis, normal, length,
                                   (lo[0], lo[1], hi[0], hi[1])))
    # A corridor end must not stop inside another corridor off its centreline (a sliver wall).
    for i, c in enumerate(corridors):
        for p in (c.start, c.end):
            for j, o in enumerate(corridors):
                if j == i:
                    continue
                x0, y0, x1, y1 = o.rect
                inside = x0 + _TOL < p[0] < x1 - _TOL and y0 + _TOL < p[1] < y1 - _TOL
                if inside and not (on_interior(p, raw[j]) or any(
                        _allclose2(p, q, _TOL) for q in (o.start, o.end))):
                    raise WorldError(f'corridor {c.name!r} ends at {tuple(p)} inside corridor '
                                     f'{o.name!r} but not on its centreline')
    return corridors


def _allclose2(p, q, atol):
    """Return ``np.allclose(p, q, atol=atol)`` for two 2-vectors, its rtol 1e-5 included.

    Without numpy's per-call cost: the world's construction asked it thousands of times.
    """
    return all(abs(float(a) - float(b)) <= atol + 1e-5 * abs(float(b)) for a, b in zip(p, q))


def _build_graph(corridors):
    nodes = []

    def node_index(p):
        for k, q in enumerate(nodes):
            if _allclose2(p, q, 1e-4):
                return k
        nodes.append(np.asarray(p, dtype=float))
        return len(nodes) - 1

    edges = {}
    for ci, c in enumerate(corridors):
        # Points on this centreline: its ends and every crossing with another centreline.
        points = [c.start, c.end]
        for o in corridors:
            if o is c or abs(float(c.axis @ o.axis)) > 0.5:
                continue
            # Perpendicular axis-aligned lines cross at (vertical x, horizontal y).
            vert, horiz = (c, o) if abs(c.axis[0]) < 0.5 else (o, c)
            p = np.array([vert.start[0], horiz.start[1]])
            if _on_segment(p, c) and _on_segment(p, o):
                points.append(p)
        along = sorted({round(float((p - c.start) @ c.axis), 6) for p in points})
        ids = [node_index(c.start + s * c.axis) for s in along]
        for a, b in zip(ids, ids[1:]):
            if a != b:
                edges.setdefault((min(a, b), max(a, b)), ci)
    keys = sorted(edges)
    return np.array(nodes, dtype=float).reshape(-1, 2), keys, [edges[k] for k in keys]


def _on_segment(p, c):
    rel = p - c.start
    along = float(rel @ c.axis)
    lateral = abs(float(rel @ c.normal))
    return lateral <= _TOL and -_TOL <= along <= c.length + _TOL


def _connected_components(n, edges):
    parent = list(range(n))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    for a, b in edges:
        parent[find(a)] = find(b)
    return len({find(i) for i in range(n)})


def _amount(n):
    """Format a cell count for a message: exact up to a trillion, then three digits."""
    if n < 1e12:
        return f'{n:,}'
    return f'{min(float(n), math.inf):.3g}' if n < 1e300 else '> 1e300'


def _metres(v):
    """Format metres for a message: to the centimetre, no trailing zeros (1502, not 1.5e+03)."""
    v = float(v)
    return f'{v:.2f}'.rstrip('0').rstrip('.') if abs(v) < 1e12 else f'{v:.3g}'


def _point(p):
    return '(' + ', '.join(_metres(v) for v in p) + ')'


class World:
    """A built world: free space, wall and box segments, road graph, spawns, and queries."""

    def __init__(self, description, seed=0):
        desc = _as_description(description)
        self.description = desc
        self.name = desc.name
        self.seed = int(seed)
        if not desc.wall_height > 0:
            raise WorldError(f'wall_height must be > 0, got {desc.wall_height}')
        self.wall_height = float(desc.wall_height)
        self._corridors = _build_corridors(desc.corridors)
        self.corridor_names = [c.name for c in self._corridors]
        # (K, 4) rectangles (x_min, y_min, x_max, y_max) whose union is the free space.
        self.corridor_rects = np.array([c.rect for c in self._corridors], dtype=float)
        # Before the walls, the graph or any grid: a world too big to rasterise stops here.
        self._check_grid(GRID_RESOLUTION, GRID_PADDING)
        self.graph_nodes, self.graph_edges, self.edge_corridors = _build_graph(self._corridors)
        if _connected_components(len(self.graph_nodes), self.graph_edges) != 1:
            raise WorldError(f'world {self.name!r}: corridors do not form one connected network')
        self._wall_starts, self._wall_ends = geometry.rect_union_boundary(self.corridor_rects)
        self._boxes = ()
        self._set_segments()
        self.spawns = {}
        for s in desc.spawns:
            if not s.name or s.name in self.spawns:
                raise WorldError(f'spawn names must be unique and non-empty, got {s.name!r}')
            pose = np.array([s.x, s.y, np.deg2rad(s.yaw_deg)], dtype=float)
            if self.collides(pose):
                raise WorldError(f'world {self.name!r}: spawn {s.name!r} at {tuple(pose[:2])} '
                                 f'is not collision-free')
            self.spawns[s.name] = pose
        self._boxes = tuple(self._place_boxes(np.random.default_rng(self.seed)))
        self._set_segments()

    # ----- construction -------------------------------------------------------------------
    def _set_segments(self):
        starts = [self._wall_starts]
        ends = [self._wall_ends]
        kinds = [np.full(len(self._wall_starts), WALL, dtype=np.int8)]
        for box in self._boxes:
            a, b = geometry.polygon_edges(box.corners())
            starts.append(a)
            ends.append(b)
            kinds.append(np.full(4, BOX, dtype=np.int8))
        self.segments = geometry.RayCaster(np.concatenate(starts), np.concatenate(ends),
                                           np.concatenate(kinds))
        self._box_corners = (np.array([b.corners() for b in self._boxes])
                             if self._boxes else np.zeros((0, 4, 2)))
        self._box_xy = np.array([(b.x, b.y) for b in self._boxes], dtype=float).reshape(-1, 2)
        self._box_cos = np.cos([b.yaw for b in self._boxes])
        self._box_sin = np.sin([b.yaw for b in self._boxes])
        self._box_half = 0.5 * np.array([(b.length, b.width) for b in self._boxes],
                                        dtype=float).reshape(-1, 2)
        # The same as plain floats, for one point at a time (_point_is_free).
        self._rect_list = [tuple(map(float, r)) for r in self.corridor_rects]
        self._box_list = [tuple(map(float, v)) for v in zip(
            self._box_xy[:, 0], self._box_xy[:, 1], self._box_cos, self._box_sin,
            self._box_half[:, 0], self._box_half[:, 1])]

    def _place_boxes(self, rng):
        cfg = self.description.obstacles
        areas = self.description.obstacle_areas
        by_name = {c.name: c for c in self._corridors}
        for k, area in enumerate(areas):
            if area.corridor not in by_name:
                raise WorldError(f'obstacle area {k}: unknown corridor {area.corridor!r}')
            c = by_name[area.corridor]
            lo, hi = area.along
            if not 0 <= lo <= hi <= c.length:
                raise WorldError(f'obstacle area {k}: along {area.along} must lie within '
                                 f'[0, {c.length:g}] of corridor {c.name!r}')
            if not 0 <= area.count[0] <= area.count[1]:
                raise WorldError(f'obstacle area {k}: count {area.count} must be 0 <= lo <= hi')
        if not all(0 < a <= b for a, b in zip(cfg.size_min, cfg.size_max)):
            raise WorldError(f'obstacles: need 0 < size_min <= size_max, got {cfg.size_min} '
                             f'and {cfg.size_max}')
        if not 0 < cfg.height[0] <= cfg.height[1]:
            raise WorldError(f'obstacles: need 0 < height[0] <= height[1], got {cfg.height}')
        if cfg.total is not None:
            if cfg.total < 0:
                raise WorldError(f'obstacles.total must be >= 0, got {cfg.total}')
            if cfg.total and not areas:
                raise WorldError('obstacles.total > 0 but the world has no obstacle areas')
            lengths = np.array([a.along[1] - a.along[0] for a in areas], dtype=float)
            weights = lengths / lengths.sum() if lengths.sum() > 0 else None
            plan = (list(rng.choice(len(areas), size=cfg.total, p=weights))
                    if cfg.total else [])
        else:
            plan = []
            for k, area in enumerate(areas):
                plan += [k] * int(rng.integers(area.count[0], area.count[1] + 1))
        boxes = []
        placed = []          # (corridor name, along interval) of accepted boxes
        for k in plan:
            area = areas[k]
            box = self._draw_box(rng, by_name[area.corridor], area, cfg, placed)
            if box is None:
                raise WorldError(f'world {self.name!r}: could not place box {len(boxes) + 1} in '
                                 f'obstacle area {k} ({area.corridor!r} {area.along}) after '
                                 f'{cfg.max_tries} tries; the area is too short for the count')
            boxes.append(box)
        return boxes

    def _draw_box(self, rng, c, area, cfg, placed):
        yaw_max = np.deg2rad(cfg.yaw_max_deg)
        corridor_yaw = float(np.arctan2(c.axis[1], c.axis[0]))
        half_w = 0.5 * c.width
        # Along-axis intervals occupied by the junctions on this corridor (other rectangles).
        junctions = []
        for o in self._corridors:
            if o is c:
                continue
            ox0, oy0, ox1, oy1 = o.rect
            cx0, cy0, cx1, cy1 = c.rect
            if ox0 <= cx1 and cx0 <= ox1 and oy0 <= cy1 and cy0 <= oy1:
                proj = [float((np.array(p) - c.start) @ c.axis)
                        for p in ((ox0, oy0), (ox1, oy1))]
                junctions.append((min(proj), max(proj)))
        extent = [float((np.array(c.rect[:2]) - c.start) @ c.axis),
                  float((np.array(c.rect[2:]) - c.start) @ c.axis)]
        end_lo, end_hi = min(extent), max(extent)
        spawn_xy = np.array([p[:2] for p in self.spawns.values()]).reshape(-1, 2)
        for _ in range(cfg.max_tries):
            length, width = rng.uniform(cfg.size_min, cfg.size_max)
            height = float(rng.uniform(*cfg.height))
            rel_yaw = float(rng.uniform(-yaw_max, yaw_max))
            s = float(rng.uniform(*area.along))
            lat_half = 0.5 * (length * abs(np.sin(rel_yaw)) + width * abs(np.cos(rel_yaw)))
            lon_half = 0.5 * (length * abs(np.cos(rel_yaw)) + width * abs(np.sin(rel_yaw)))
            room = half_w - cfg.wall_clearance - lat_half
            if room <= 0:
                continue
            lateral = float(rng.uniform(-room, room))
            # A passage of at least min_gap must remain on one side of the box.
            gap_left = half_w - (lateral + lat_half)
            gap_right = (lateral - lat_half) + half_w
            if max(gap_left, gap_right) < cfg.min_gap:
                continue
            lo, hi = s - lon_half, s + lon_half
            if lo < end_lo + cfg.wall_clearance or hi > end_hi - cfg.wall_clearance:
                continue
            margin = cfg.junction_clearance
            if any(lo < j_hi + margin and j_lo - margin < hi for j_lo, j_hi in junctions):
                continue
            if any(name == c.name and lo < p_hi + cfg.spacing and p_lo - cfg.spacing < hi
                   for name, (p_lo, p_hi) in placed):
                continue
            center = c.start + s * c.axis + lateral * c.normal
            if len(spawn_xy) and np.min(np.hypot(*(spawn_xy - center).T)) < cfg.spawn_clearance:
                continue
            box = Box(float(center[0]), float(center[1]), float(length), float(width),
                      corridor_yaw + rel_yaw, height)
            corners = box.corners()
            near_node = np.any(geometry.points_in_convex_polygon(self.graph_nodes, corners))
            a, b = geometry.polygon_edges(corners)
            for node in self.graph_nodes:
                near_node |= np.min(geometry.point_segment_distance(node, a, b)) < margin
            if near_node:
                continue
            placed.append((c.name, (lo, hi)))
            return box
        return None

    def grid_shape(self, resolution=GRID_RESOLUTION, padding=GRID_PADDING):
        """(rows, cols) of occupancy_grid(resolution, padding), computed without allocating.

        Either may be inf for a world whose extent overflows a float; ``_check_grid`` refuses it.
        """
        if not resolution > 0:
            raise ValueError(f'resolution must be > 0, got {resolution}')
        x0, y0, x1, y1 = self.bounds
        # Floats first: a kilometre-wide world must not overflow an int before it is judged.
        sides = ((x1 - x0 + 2 * padding) / resolution, (y1 - y0 + 2 * padding) / resolution)
        cols, rows = (math.ceil(v) if math.isfinite(v) else math.inf for v in sides)
        return rows, cols

    def _check_grid(self, resolution, padding, hint='shorten the corridors'):
        """Raise WorldError, naming the widest corridor, if the grid would exceed the bound."""
        rows, cols = self.grid_shape(resolution, padding)
        cells = rows * cols
        if cells <= MAX_GRID_CELLS:
            return
        # The corridor reaching farthest is the one to look at (a typo'd end, a long loop side).
        r = self.corridor_rects
        k = int(np.argmax(np.maximum(r[:, 2] - r[:, 0], r[:, 3] - r[:, 1])))
        c = self.description.corridors[k]
        x0, y0, x1, y1 = self.bounds
        raise WorldError(
            f'world {self.name!r}: corridor {c.name!r} (index {k}, {_point(c.start)} -> '
            f'{_point(c.end)}, {_metres(c.width)} m wide) makes the free space '
            f'{_metres(x1 - x0)} x {_metres(y1 - y0)} m; its occupancy grid at {resolution:g} m '
            f'would be {_amount(cols)} x {_amount(rows)} = {_amount(cells)} cells, over the '
            f'bound of {MAX_GRID_CELLS} cells (MAX_GRID_CELLS, monet_ros/sim/world.py): {hint}')

    # ----- properties ---------------------------------------------------------------------
    @property
    def boxes(self):
        """The placed box obstacles (a tuple of Box)."""
        return self._boxes

    @property
    def bounds(self):
        """(x_min, y_min, x_max, y_max) of the free space."""
        r = self.corridor_rects
        return (float(r[:, 0].min()), float(r[:, 1].min()), float(r[:, 2].max()),
                float(r[:, 3].max()))

    @property
    def size(self):
        """(width along x, height along y) of the free space's bounding box, metres."""
        x0, y0, x1, y1 = self.bounds
        return x1 - x0, y1 - y0

    @property
    def wall_segments(self):
        """(starts, ends) of the outer walls only, each (M, 2); free space on the left."""
        return self._wall_starts.copy(), self._wall_ends.copy()

    def spawn_pose(self, name):
        """Return the (x, y, yaw) spawn pose called ``name``."""
        if name not in self.spawns:
            raise KeyError(f'world {self.name!r} has no spawn {name!r}; '
                           f'spawns: {sorted(self.spawns)}')
        return self.spawns[name].copy()

    def road_graph(self):
        """Build the RoadGraph (monet_ros.navigation.road_graph) over this world's graph."""
        from monet_ros.navigation.road_graph import RoadGraph
        return RoadGraph(nodes=self.graph_nodes.copy(), edges=list(self.graph_edges))

    # ----- queries ------------------------------------------------------------------------
    def is_free(self, points):
        """Boolean mask of ``points`` (N, 2) lying in a corridor and in no box."""
        points = np.atleast_2d(np.asarray(points, dtype=float))
        r = self.corridor_rects
        x = points[:, 0:1]
        y = points[:, 1:2]
        free = np.any((x >= r[None, :, 0]) & (x <= r[None, :, 2]) & (y >= r[None, :, 1])
                      & (y <= r[None, :, 3]), axis=1)
        if self._boxes:
            # Points in every box's own frame: (N, 1) - (1, B) -> (N, B).
            dx = x - self._box_xy[None, :, 0]
            dy = y - self._box_xy[None, :, 1]
            c, s = self._box_cos[None, :], self._box_sin[None, :]
            in_box = ((np.abs(dx * c + dy * s) <= self._box_half[None, :, 0] + 1e-12)
                      & (np.abs(dy * c - dx * s) <= self._box_half[None, :, 1] + 1e-12))
            free &= ~np.any(in_box, axis=1)
        return free

    def _point_is_free(self, x, y):
        """``is_free`` for one point, without numpy's per-call cost: the same comparisons."""
        if not any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in self._rect_list):
            return False
        for bx, by, c, s, hx, hy in self._box_list:
            dx, dy = x - bx, y - by
            if abs(dx * c + dy * s) <= hx + 1e-12 and abs(dy * c - dx * s) <= hy + 1e-12:
                return False
        return True

    def collides(self, pose, footprint=Footprint()):
        """Whether the car's ``footprint`` at ``pose`` (x, y, yaw) touches a wall or a box."""
        corners = geometry.footprint_corners(pose, footprint)
        center = corners.mean(axis=0)
        radius = 0.5 * float(np.hypot(footprint.length, footprint.width))
        seg = self.segments
        near = geometry.point_segment_distance(center, seg.starts, seg.ends) <= radius + 1e-9
        if not np.any(near):
            # No wall or box edge within the circle around the footprint: the circle lies
            # wholly on one side of every edge of the free space, free or not as its centre is.
            return not self._point_is_free(float(center[0]), float(center[1]))
        a, b = geometry.polygon_edges(corners)
        if np.any(geometry.segments_intersect(a, b, seg.starts[near], seg.ends[near])):
            return True
        # No edge crossings: the footprint lies wholly in free space, outside it, in a box, or
        # it wholly contains a box.
        if not np.all(self.is_free(corners)):
            return True
        if len(self._box_corners):
            inside = geometry.points_in_convex_polygon(self._box_corners.reshape(-1, 2), corners)
            if np.any(inside):
                return True
        return False

    def cast_rays(self, origin, directions, max_range=np.inf, kind=None):
        """Nearest wall/box hit per ray; see geometry.RayCaster.cast."""
        return self.segments.cast(origin, directions, max_range=max_range, kind=kind)

    def occupancy_grid(self, resolution=0.05, padding=0.5):
        """Rasterise free space into an OccupancyGrid (cells judged at their centres).

        Everything outside the corridors (and inside boxes) is occupied; ``padding`` metres of
        occupied border surround the free space's bounding box.
        """
        if not resolution > 0:
            raise ValueError(f'resolution must be > 0, got {resolution}')
        self._check_grid(resolution, padding, hint='use a coarser resolution')
        x0, y0, x1, y1 = self.bounds
        ox, oy = x0 - padding, y0 - padding
        rows, cols = self.grid_shape(resolution, padding)
        xs = ox + (np.arange(cols) + 0.5) * resolution
        ys = oy + (np.arange(rows) + 0.5) * resolution
        free = np.zeros((rows, cols), dtype=bool)
        for rx0, ry0, rx1, ry1 in self.corridor_rects:
            c0, c1 = np.searchsorted(xs, rx0, 'left'), np.searchsorted(xs, rx1, 'right')
            r0, r1 = np.searchsorted(ys, ry0, 'left'), np.searchsorted(ys, ry1, 'right')
            free[r0:r1, c0:c1] = True
        for corners in self._box_corners:
            bx0, by0 = corners.min(axis=0)
            bx1, by1 = corners.max(axis=0)
            c0, c1 = np.searchsorted(xs, bx0, 'left'), np.searchsorted(xs, bx1, 'right')
            r0, r1 = np.searchsorted(ys, by0, 'left'), np.searchsorted(ys, by1, 'right')
            gx, gy = np.meshgrid(xs[c0:c1], ys[r0:r1])
            # (rows, cols) patch -> (rows * cols, 2) points and back.
            pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
            inside = geometry.points_in_convex_polygon(pts, corners).reshape(gx.shape)
            free[r0:r1, c0:c1] &= ~inside
        # Filled in place: np.where with Python ints would build an int64 temporary, 8 bytes a
        # cell, the 6.72 GiB a 1500 m loop asked for (issue 20).
        data = np.full((rows, cols), geometry.OccupancyGrid.OCCUPIED, dtype=np.int8)
        data[free] = geometry.OccupancyGrid.FREE
        return geometry.OccupancyGrid(data=data, resolution=float(resolution),
                                      origin_x=float(ox), origin_y=float(oy))

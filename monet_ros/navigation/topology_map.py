"""The ego-centric coarse topology map M (64x64x3 RGB, heading up) and its model-input form.

A pure function of pose, road graph, route and config (docs/model.md, Inputs).

Window. The method's description gives two readings that disagree: "4 m behind to 8 m ahead and 6 m
to each side" and "ego at column 50, row 60 of a 100x100 canvas" at 10 px/m (= 6 m ahead, 4 m
behind, 5 m each side). The authors' renderer does both: it keeps points with -4 < x < 8 and |y| <
6 m, then clamps pixels into the 100x100 canvas, so what lands in the image is the 10 x 10 m window
and anything 6-8 m ahead (or 5-6 m aside) is squashed onto the border. The default here is the
window the authors' images actually show (ahead 6, behind 4, side 5, 10 px/m, 100x100) without the
clamping artefact; every bound is in TopologyMapConfig, so the 12 x 12 m reading is ``ahead_m: 8,
side_m: 6``.

Pixel geometry: heading up, image x (columns) to the car's right. Pixel (row r, col c) has its
centre at continuous coordinates (r, c); the canvas spans [-0.5, W - 0.5], so the ego sits at
column ``side_m * px_per_m - 0.5`` (the canvas centre line: left and right are symmetric) and
row ``ahead_m * px_per_m - 0.5``.
"""
from dataclasses import dataclass, field
import typing

import cv2
import numpy as np

from monet_ros.configio import field_param as _param
from monet_ros.navigation.road_graph import LOOKAHEAD_M

# Fixed-point bits for OpenCV drawing: sub-pixel positions, so a rotated world renders the same.
_SHIFT = 4
_SCALE = float(1 << _SHIFT)
_INTERPOLATION = {'linear': cv2.INTER_LINEAR, 'area': cv2.INTER_AREA,
                  'nearest': cv2.INTER_NEAREST}
VIEW_ORIGINS = ('pose', 'anchor')


Rgb = typing.Tuple[int, int, int]


@dataclass
class TopologyMapConfig:
    """How the topology map is drawn; defaults reproduce the authors' images (module docstring)."""

    px_per_m: float = field(default=10.0, metadata=_param(
        'Canvas resolution in pixels per metre before the resize', (1.0, 100.0)))
    ahead_m: float = field(default=6.0, metadata=_param(
        'Metres shown ahead of the ego', (0.0, 100.0)))
    behind_m: float = field(default=4.0, metadata=_param(
        'Metres shown behind the ego', (0.0, 100.0)))
    side_m: float = field(default=5.0, metadata=_param(
        'Metres shown to each side of the ego', (0.1, 100.0)))
    output_size: int = field(default=64, metadata=_param(
        'Side of the square output image in pixels', (8, 1024)))
    lookahead_m: float = field(default=LOOKAHEAD_M, metadata=_param(
        'Length of route drawn red from the anchored point', (0.0, 1000.0)))
    route_behind_m: float = field(default=0.0, metadata=_param(
        'Length of route drawn red behind the anchored point', (0.0, 1000.0)))
    view_origin: str = field(default='pose', metadata=_param(
        'Centre of the view: pose (the car) or anchor (its nearest point on the route, '
        "as in the authors' renderer, which hides the lateral offset)"))
    road_width_px: int = field(default=7, metadata=_param(
        'Road line width on the canvas (authors: discs of radius 3)', (1, 100)))
    route_width_px: int = field(default=7, metadata=_param(
        'Route line width on the canvas', (1, 100)))
    ego_radius_px: int = field(default=4, metadata=_param(
        'Radius of the ego disc on the canvas', (1, 100)))
    road_rgb: Rgb = field(default=(255, 255, 255), metadata=_param('Road colour (R, G, B)'))
    route_rgb: Rgb = field(default=(255, 0, 0), metadata=_param('Route colour (R, G, B)'))
    ego_rgb: Rgb = field(default=(0, 255, 0), metadata=_param('Ego colour (R, G, B)'))
    background_rgb: Rgb = field(default=(0, 0, 0), metadata=_param('Background (R, G, B)'))
    antialias: bool = field(default=True, metadata=_param('Anti-aliased lines'))
    interpolation: str = field(default='linear', metadata=_param(
        'Resize from canvas to output: linear (cv2 default, authors), area or nearest'))

    def __post_init__(self):
        for name in ('px_per_m', 'side_m'):
            if not getattr(self, name) > 0:
                raise ValueError(f'topology_map.{name} must be > 0, got {getattr(self, name)}')
        for name in ('ahead_m', 'behind_m', 'lookahead_m', 'route_behind_m'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'topology_map.{name} must be >= 0, got {getattr(self, name)}')
        if self.ahead_m + self.behind_m <= 0:
            raise ValueError('topology_map: ahead_m + behind_m must be > 0')
        for name in ('output_size', 'road_width_px', 'route_width_px', 'ego_radius_px'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'topology_map.{name} must be >= 1, got {getattr(self, name)}')
        for name in ('road_rgb', 'route_rgb', 'ego_rgb', 'background_rgb'):
            value = tuple(getattr(self, name))
            if len(value) != 3 or not all(isinstance(v, (int, np.integer)) and 0 <= v <= 255
                                          for v in value):
                raise ValueError(f'topology_map.{name} must be 3 integers in 0..255, '
                                 f'got {getattr(self, name)!r}')
            setattr(self, name, tuple(int(v) for v in value))
        if self.view_origin not in VIEW_ORIGINS:
            raise ValueError(f'topology_map.view_origin {self.view_origin!r} is not one of '
                             f'{VIEW_ORIGINS}')
        if self.interpolation not in _INTERPOLATION:
            raise ValueError(f'topology_map.interpolation {self.interpolation!r} is not one of '
                             f'{tuple(_INTERPOLATION)}')

    @property
    def canvas_shape(self):
        """(rows, cols) of the canvas before the resize (100, 100 with the defaults)."""
        rows = max(1, int(round((self.ahead_m + self.behind_m) * self.px_per_m)))
        cols = max(1, int(round(2.0 * self.side_m * self.px_per_m)))
        return rows, cols

    @property
    def canvas_ego(self):
        """(row, col) of the ego on the canvas, continuous pixel coordinates."""
        return self.ahead_m * self.px_per_m - 0.5, self.side_m * self.px_per_m - 0.5


def ego_pixel(config=None):
    """Return (row, col) of the ego in the output image; (37.9, 31.5) with the defaults.

    Continuous pixel coordinates: pixel centres are integers.
    """
    cfg = config or TopologyMapConfig()
    rows, cols = cfg.canvas_shape
    row, col = cfg.canvas_ego
    # cv2.resize maps output centre u to input (u + 0.5) * in / out - 0.5; this is its inverse.
    return ((row + 0.5) * cfg.output_size / rows - 0.5,
            (col + 0.5) * cfg.output_size / cols - 0.5)


def world_to_canvas(points, origin, yaw, config=None):
    """Map world points (K, 2) to canvas (col, row) (K, 2) for a view at ``origin``, ``yaw``.

    Forward is up, the car's left is image left.
    """
    cfg = config or TopologyMapConfig()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    d = pts - np.asarray(origin, dtype=np.float64)[:2]
    c, s = np.cos(yaw), np.sin(yaw)
    forward = c * d[:, 0] + s * d[:, 1]
    left = -s * d[:, 0] + c * d[:, 1]
    row0, col0 = cfg.canvas_ego
    return np.stack([col0 - left * cfg.px_per_m, row0 - forward * cfg.px_per_m], axis=1)


def _clip_segments(p0, p1, lo, hi):
    """Liang-Barsky: clip segments p0[k] -> p1[k] (K, 2) to the box [lo, hi]^2 per axis.

    Returns the clipped (p0, p1) of the segments that touch the box. Clipping first keeps the
    fixed-point coordinates handed to OpenCV small however far away the graph reaches.
    """
    d = p1 - p0
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    keep = np.ones(len(p0), dtype=bool)
    for axis in range(2):
        for bound, sign in ((lo[axis], -1.0), (hi[axis], 1.0)):
            # Inside when sign * (p0 + t d - bound) <= 0.
            num = sign * (bound - p0[:, axis])
            den = sign * d[:, axis]
            parallel = np.abs(den) < 1e-12
            keep &= ~(parallel & (num < 0))
            with np.errstate(divide='ignore', invalid='ignore'):
                t = np.where(parallel, 0.0, num / np.where(parallel, 1.0, den))
            entering = ~parallel & (den < 0)
            leaving = ~parallel & (den > 0)
            t0 = np.where(entering, np.maximum(t0, t), t0)
            t1 = np.where(leaving, np.minimum(t1, t), t1)
    keep &= t0 <= t1
    q0 = p0 + t0[:, None] * d
    q1 = p0 + t1[:, None] * d
    return q0[keep], q1[keep]


def _draw_segments(canvas, p0, p1, colour, width, line_type):
    rows, cols = canvas.shape[:2]
    margin = width + 2.0
    q0, q1 = _clip_segments(p0, p1, (-margin, -margin), (cols - 1 + margin, rows - 1 + margin))
    if len(q0) == 0:
        return
    lines = np.round(np.stack([q0, q1], axis=1) * _SCALE).astype(np.int32)  # (K, 2, 2)
    cv2.polylines(canvas, list(lines), False, colour, int(width), line_type, _SHIFT)


def render_topology_map(pose, graph, route=None, config=None, *, route_window=None):
    """Render the topology map for ``pose`` (x, y, yaw): (S, S, 3) uint8 RGB, S = output_size.

    The road graph is white, the route from its anchor (the point nearest to the pose) up to
    ``lookahead_m`` ahead is red, the ego is a green disc. ``route`` may be None (no goal yet).
    ``route_window`` = (s_min, s_max) limits where the anchor may be (see Route.nearest).
    """
    cfg = config or TopologyMapConfig()
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.size != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f'pose must be finite (x, y, yaw), got {pose!r}')
    x, y, yaw = p
    s_min, s_max = route_window if route_window is not None else (None, None)
    anchor = route.nearest(p[:2], s_min=s_min, s_max=s_max) if route is not None else None
    origin = p[:2]
    if cfg.view_origin == 'anchor':
        if anchor is not None:
            origin = anchor.point
        elif graph.num_edges:
            origin = graph.project(p[:2]).point

    rows, cols = cfg.canvas_shape
    canvas = np.empty((rows, cols, 3), dtype=np.uint8)
    canvas[:] = cfg.background_rgb
    line_type = cv2.LINE_AA if cfg.antialias else cv2.LINE_8

    if graph.num_edges:
        ends = world_to_canvas(graph.nodes, origin, yaw, cfg)  # (N, 2) -> col, row
        _draw_segments(canvas, ends[graph.edges[:, 0]], ends[graph.edges[:, 1]],
                       cfg.road_rgb, cfg.road_width_px, line_type)
    if anchor is not None:
        path = route.between(anchor.s - cfg.route_behind_m, anchor.s + cfg.lookahead_m)
        if path.shape[0] >= 2:
            pts = world_to_canvas(path, origin, yaw, cfg)
            _draw_segments(canvas, pts[:-1], pts[1:], cfg.route_rgb, cfg.route_width_px,
                           line_type)
    row0, col0 = cfg.canvas_ego
    centre = (int(round(col0 * _SCALE)), int(round(row0 * _SCALE)))
    cv2.circle(canvas, centre, int(round(cfg.ego_radius_px * _SCALE)), cfg.ego_rgb, -1,
               line_type, _SHIFT)
    size = int(cfg.output_size)
    if (rows, cols) == (size, size):
        return canvas
    return cv2.resize(canvas, (size, size), interpolation=_INTERPOLATION[cfg.interpolation])


def to_model_input(topology_map):
    """uint8 RGB (H, W, 3) or (B, H, W, 3) -> float32 (3, H, W) or (B, 3, H, W) in [0, 1]."""
    m = np.asarray(topology_map)
    if m.dtype != np.uint8:
        raise ValueError(f'topology map must be uint8 RGB, got dtype {m.dtype}')
    if m.ndim not in (3, 4) or m.shape[-1] != 3:
        raise ValueError(f'topology map must be (H, W, 3) or (B, H, W, 3), got {m.shape}')
    # (..., H, W, 3) -> (..., 3, H, W)
    return np.ascontiguousarray(np.moveaxis(m, -1, -3), dtype=np.float32) / np.float32(255.0)


__all__ = ['TopologyMapConfig', 'VIEW_ORIGINS', 'ego_pixel', 'render_topology_map',
           'to_model_input', 'world_to_canvas']

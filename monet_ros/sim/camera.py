"""First-person renderer of the simulated front camera: a 640x480 mono8 frame like the D435i IR.

One ray per image column (a pinhole camera, level with the floor) finds the nearest wall and the
nearest box; rows are then filled per pixel from the exact projection of floor, wall, box and
ceiling. The horizon is placed inside the shared preprocessing crop (rows 70-310).
Only the nearest box per column is drawn, as its vertical faces (box tops are not drawn, which
is exact while boxes are taller than the camera's mounting height).

How a frame is assembled (every pixel equals the plain per-pixel formula, bit for bit): floor and
ceiling shading, with and without grout / lights, are fixed per pixel and tabulated once; a frame
only computes where the grout and lights fall. A wall or box column takes a handful of values
(plain, baseboard, trim, tape), so they are computed per column, turned into grey levels per
column and painted as row intervals found by binary search on the row centres. Without noise or
brightness jitter the floor and ceiling tables are kept as final uint8 levels too.
"""
from dataclasses import dataclass

import numpy as np

from monet_ros.sensors import camera_input
from monet_ros.sim.geometry import BOX, WALL


@dataclass(frozen=True)
class CameraConfig:
    """Image size, intrinsics, mounting, shading and image-degradation options."""

    # The training camera (sensors/camera_input.py): real frames are mapped onto this view.
    width: int = camera_input.TRAINING_WIDTH
    height: int = camera_input.TRAINING_HEIGHT
    # D435i infrared stream: about 87 deg horizontal field of view.
    hfov_deg: float = camera_input.TRAINING_HFOV_DEG
    # Principal point row: the horizon of a level camera. 190 is the middle of the 440x240
    # preprocessing crop at y=70, so the corridor ahead and the floor both reach the model.
    horizon_row: float = camera_input.TRAINING_PRINCIPAL_ROW
    mount_height: float = 0.2
    # Mounting point ahead of / left of the pose origin (rear axle), metres.
    mount_x: float = 0.25
    mount_y: float = 0.0
    # Rays that hit nothing within this depth see a dark void (never happens in closed worlds).
    max_depth: float = 100.0
    # Wall panels, baseboards, floor tiles and box tape; off gives flat shading per surface.
    texture: bool = True
    # Grey levels of lit surfaces before distance falloff.
    wall_level: float = 150.0
    box_level: float = 225.0
    floor_level: float = 100.0
    ceiling_level: float = 55.0
    # Brightness decays with distance towards this fraction of the level (IR emitter falloff).
    ambient: float = 0.35
    falloff_m: float = 12.0
    # Image degradations: gain and offset, a seeded per-frame random gain, Gaussian noise.
    brightness_gain: float = 1.0
    brightness_offset: float = 0.0
    brightness_jitter: float = 0.0
    noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if self.width < 2 or self.height < 2:
            raise ValueError(f'image size must be at least 2x2, got {self.width}x{self.height}')
        if not 0 < self.hfov_deg < 180:
            raise ValueError(f'hfov_deg must be in (0, 180), got {self.hfov_deg}')
        if not self.mount_height > 0:
            raise ValueError(f'mount_height must be > 0, got {self.mount_height}')
        if self.noise_std < 0 or self.brightness_jitter < 0:
            raise ValueError('noise_std and brightness_jitter must be >= 0')

    @property
    def focal_px(self):
        """Focal length in pixels from the horizontal field of view."""
        return 0.5 * self.width / np.tan(0.5 * np.deg2rad(self.hfov_deg))


@dataclass(frozen=True)
class ColumnGeometry:
    """Per-column projection: depths (along the optical axis), rows, what was hit.

    ``wall_top`` / ``wall_bottom`` are continuous image rows (pixel centres at r + 0.5) of the
    wall's top and foot; a pixel row r shows the wall when wall_top <= r + 0.5 < wall_bottom.
    """

    wall_depth: np.ndarray
    wall_top: np.ndarray
    wall_bottom: np.ndarray
    wall_along: np.ndarray
    wall_segment: np.ndarray
    box_depth: np.ndarray
    box_top: np.ndarray
    box_bottom: np.ndarray
    box_along: np.ndarray
    box_segment: np.ndarray


def _panel_hash(index):
    # Deterministic per-panel brightness jitter in [0, 1) from an integer panel index.
    h = (index.astype(np.int64) * 2654435761) % 4294967296
    return ((h >> 8) % 1000).astype(np.float32) / 1000.0


class Camera:
    """Renders the world from a vehicle pose; ``render(pose)`` -> (H, W) uint8 frame."""

    def __init__(self, world, cfg=CameraConfig()):
        self.world = world
        self.cfg = cfg
        self._rng = np.random.default_rng(cfg.seed)
        f = cfg.focal_px
        self.focal = f
        self.cx = 0.5 * cfg.width
        self.cy = float(cfg.horizon_row)
        # Camera-frame ray slopes: right of the optical axis per column, down per row.
        self.col_slope = ((np.arange(cfg.width) + 0.5 - self.cx) / f).astype(np.float64)
        self.row_slope = ((np.arange(cfg.height) + 0.5 - self.cy) / f).astype(np.float32)
        self._ray_norm = np.sqrt(1.0 + self.col_slope ** 2).astype(np.float32)
        self._floor_rows = np.flatnonzero(self.row_slope > 0)
        self._ceiling_rows = np.flatnonzero(self.row_slope < 0)
        self._segments = world.segments
        if len(self._segments):
            e = self._segments.ends - self._segments.starts
            n = np.stack([-e[:, 1], e[:, 0]], axis=1)
            self._seg_normals = n / np.hypot(n[:, 0], n[:, 1])[:, None]
            boxes = world.boxes
            self._seg_height = np.full(len(self._segments), world.wall_height)
            box_idx = np.flatnonzero(self._segments.kinds == BOX)
            # Box segments were appended four per box, in box order.
            if len(box_idx) != 4 * len(boxes):
                raise ValueError('world segments do not hold four edges per box')
            for k, box in enumerate(boxes):
                self._seg_height[box_idx[4 * k:4 * k + 4]] = box.height
        self._row_centres = (np.arange(cfg.height, dtype=np.float32) + 0.5)[:, None]
        self._centres = self._row_centres[:, 0]
        self._row_index = np.arange(cfg.height, dtype=np.int16 if cfg.height < 2 ** 15
                                    else np.int32)[:, None]
        self._planes = self._precompute_planes()
        self._plane_tables = self._precompute_plane_tables()
        # Final uint8 plane tables per image dtype (frames without noise or jitter).
        self._level_tables = {}

    def camera_pose(self, pose):
        """Return the camera's (x, y, yaw) in the map frame for a vehicle pose (x, y, yaw)."""
        x, y, yaw = (float(v) for v in pose)
        c, s = np.cos(yaw), np.sin(yaw)
        return (x + c * self.cfg.mount_x - s * self.cfg.mount_y,
                y + s * self.cfg.mount_x + c * self.cfg.mount_y, yaw)

    def _ray_directions(self, yaw):
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        right = np.array([np.sin(yaw), -np.cos(yaw)])
        # Unit forward component, so a hit's ray parameter is its depth along the optical axis.
        return fwd[None, :] + self.col_slope[:, None] * right[None, :]

    def column_geometry(self, pose):
        """Per-column depths and wall / box rows for a vehicle ``pose`` (no shading)."""
        cam_x, cam_y, yaw = self.camera_pose(pose)
        return self._column_geometry(cam_x, cam_y, self._ray_directions(yaw))

    def _column_geometry(self, cam_x, cam_y, dirs):
        cfg = self.cfg
        walls = self._segments.cast((cam_x, cam_y), dirs, max_range=cfg.max_depth, kind=WALL)
        boxes = self._segments.cast((cam_x, cam_y), dirs, max_range=cfg.max_depth, kind=BOX)
        f, h = self.focal, cfg.mount_height
        wall_depth = walls.distance
        box_depth = np.where(boxes.distance < wall_depth, boxes.distance, np.inf)
        box_height = np.where(np.isfinite(box_depth),
                              self._seg_height[np.maximum(boxes.segment, 0)], 0.0)
        with np.errstate(divide='ignore'):
            inv_w = 1.0 / wall_depth
            inv_b = 1.0 / box_depth
        return ColumnGeometry(
            wall_depth=wall_depth,
            wall_top=self.cy - f * (self.world.wall_height - h) * inv_w,
            wall_bottom=self.cy + f * h * inv_w,
            wall_along=walls.along,
            wall_segment=walls.segment,
            box_depth=box_depth,
            box_top=self.cy - f * (box_height - h) * inv_b,
            box_bottom=self.cy + f * h * inv_b,
            box_along=boxes.along,
            box_segment=np.where(np.isfinite(box_depth), boxes.segment, -1))

    def _shade(self, level, distance):
        # Illumination falls off with distance towards an ambient floor.
        c = self.cfg
        return level * (c.ambient + (1.0 - c.ambient) * np.exp(-distance / c.falloff_m))

    def _facing(self, segment, dirs):
        # Surfaces facing the camera look brighter than ones seen at grazing angles.
        n = self._seg_normals[np.maximum(segment, 0)]
        d = dirs / np.hypot(dirs[:, 0], dirs[:, 1])[:, None]
        return (0.55 + 0.45 * np.abs(np.einsum('ij,ij->i', n, d))).astype(np.float32)

    def _precompute_planes(self):
        # Floor and ceiling pixels see fixed depths (a level camera), so their shading and the
        # camera-frame offsets of the points they see are computed once; per frame only the
        # pose moves the texture.
        cfg = self.cfg
        h = cfg.mount_height
        planes = {}
        for name, rows, height, level in (
                ('floor', self._floor_rows, h, cfg.floor_level),
                ('ceiling', self._ceiling_rows, self.world.wall_height - h, cfg.ceiling_level)):
            depth = (height / np.abs(self.row_slope[rows].astype(np.float64)))[:, None]
            dist = depth * self._ray_norm[None, :]
            lateral = depth * self.col_slope[None, :]
            planes[name] = {
                'rows': rows,
                'depth': depth.astype(np.float32),
                'lateral': lateral.astype(np.float32),
                'shade': self._shade(level, dist).astype(np.float32),
                # Fade texture with distance: far lines are thinner than a pixel and alias.
                'contrast': (np.clip(1.0 - dist / 10.0, 0.0, 1.0) * 0.35).astype(np.float32),
            }
        return planes

    def _precompute_plane_tables(self):
        # Full-frame float32 floor / ceiling levels without (plain) and with (marked) grout or a
        # ceiling light, from the very expressions a frame would evaluate per pixel with its
        # texture mask all False or all True. Rows at the horizon itself stay 0.
        cfg = self.cfg
        plain = np.zeros((cfg.height, cfg.width), dtype=np.float32)
        marked = np.zeros_like(plain)
        floor, ceiling = self._planes['floor'], self._planes['ceiling']
        if cfg.texture:
            for on, table in ((False, plain), (True, marked)):
                grout = np.full(floor['shade'].shape, on)
                table[floor['rows']] = floor['shade'] * (1.0 - floor['contrast'] * grout)
                light = np.full(ceiling['shade'].shape, on)
                table[ceiling['rows']] = ceiling['shade'] * (1.0 + 1.2 * light)
        else:
            for table in (plain, marked):
                table[floor['rows']] = floor['shade']
                table[ceiling['rows']] = ceiling['shade']
        return plain, marked

    def _levels(self, img, gain):
        # Gain, offset and the +0.5 of rounding, in ``img``'s own dtype (float32 or float64:
        # the same level can truncate to different grey values in the two).
        if gain != 1.0 or self.cfg.brightness_offset != 0.0:
            img = img * np.float32(gain) + np.float32(self.cfg.brightness_offset + 0.5)
        else:
            img = img + np.float32(0.5)
        return img

    def _level_table(self, dtype):
        # The plane tables as final uint8 levels when the frame's image is of ``dtype``.
        key = np.dtype(dtype).char
        if key not in self._level_tables:
            self._level_tables[key] = tuple(
                np.clip(self._levels(t.astype(dtype), self.cfg.brightness_gain), 0, 255)
                .astype(np.uint8) for t in self._plane_tables)
        return self._level_tables[key]

    @staticmethod
    def _plane_stripes(plane, rows, cols, cam_x, cam_y, c, s, period, width):
        # Stripe hits of both world coordinates of a block of floor / ceiling pixels, in float32:
        # x = cam_x + c depth + s lateral, y = cam_y + s depth - c lateral (camera + depth *
        # forward + lateral * right), then u = coord / period and hit = u - floor(u) < width /
        # period: True in the first ``width`` of each ``period`` (grout, lights).
        depth, lateral = plane['depth'][rows], plane['lateral'][rows, cols]
        k, edge = np.float32(1.0 / period), np.float32(width / period)
        px = np.multiply(lateral, s)
        px += np.float32(cam_x) + c * depth
        py = np.multiply(lateral, c)
        np.subtract(np.float32(cam_y) + s * depth, py, out=py)
        scratch = np.empty_like(px)
        hits = []
        for u in (px, py):
            u *= k
            np.floor(u, out=scratch)
            np.subtract(u, scratch, out=u)
            hits.append(u < edge)
        return hits

    def _visible_block(self, first, end, hidden):
        # Rows [r0, r1) and columns [c0, c1) bounding the pixels of plane rows [first, end) that
        # the walls leave visible (``hidden``: the wall's rows [lo, hi) per column, or None);
        # None when there are none.
        cfg = self.cfg
        if hidden is None:
            return first, end, 0, cfg.width
        lo, hi = hidden
        empty = lo >= hi
        above = np.where(empty, cfg.height, lo)     # rows < above[c] are visible above a wall
        below = np.where(empty, 0, hi)              # rows >= below[c] are visible under it
        top, bottom = above.max(), below.min()
        r0 = first if first < top or first >= bottom else bottom
        r1 = end if end - 1 < top or end - 1 >= bottom else top
        if r0 >= r1:
            return None
        cols = np.flatnonzero((above > r0) | (below < r1))
        return r0, r1, cols[0], cols[-1] + 1

    def _mark_texture(self, img, marked, cam_x, cam_y, yaw, hidden):
        # Copy the plane tables' marked levels into ``img`` where the floor has grout and the
        # ceiling a light, for the pixels the walls leave visible (_visible_block); hidden ones
        # keep the plain level, which the walls paint over anyway.
        c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
        for name, period, width, combine in (('floor', 0.6, 0.03, np.logical_or),
                                             ('ceiling', 3.0, 0.6, np.logical_and)):
            plane = self._planes[name]
            rows = plane['rows']
            if not len(rows):
                continue
            # A level camera's floor (ceiling) rows are one run: row slopes rise with the row.
            first = rows[0]
            block = self._visible_block(first, rows[-1] + 1, hidden)
            if block is None:
                continue
            r0, r1, c0, c1 = block
            a, b = self._plane_stripes(plane, slice(r0 - first, r1 - first), slice(c0, c1),
                                       cam_x, cam_y, c, s, period, width)
            combine(a, b, out=a)
            np.copyto(img[r0:r1, c0:c1], marked[r0:r1, c0:c1], where=a)

    def _rows_from(self, level):
        # Per column, the first row whose centre is >= ``level`` (float32): rows >= it qualify.
        return np.searchsorted(self._centres, level, side='left').astype(self._row_index.dtype)

    def _rows_below(self, level):
        # Per column, the number of rows whose centre is < ``level`` (float32): rows < it qualify.
        n = np.searchsorted(self._centres, level, side='left')
        return np.where(np.isnan(level), 0, n).astype(self._row_index.dtype)

    def _surface(self, depth, top, bottom, level, segment, dirs):
        # The columns where a wall (or box) is seen: its depth (inf elsewhere), its rows
        # [lo, hi) and its shaded level per column; None where none is seen.
        seen = np.isfinite(depth)
        if not np.any(seen):
            return None
        depth = np.where(seen, depth, np.inf)
        top = np.where(seen, top, np.inf).astype(np.float32)
        lo, hi = self._rows_from(top), self._rows_below(bottom.astype(np.float32))
        col = self._shade(level, np.where(seen, depth, 0.0) * self._ray_norm)
        return depth, lo, hi, col * self._facing(segment, dirs)

    def _wall_layers(self, geo, dirs):
        # Row intervals [lo, hi) and per-column values of the walls, painted in order.
        cfg = self.cfg
        f, h = self.focal, cfg.mount_height
        surface = self._surface(geo.wall_depth, geo.wall_top, geo.wall_bottom, cfg.wall_level,
                                geo.wall_segment, dirs)
        if surface is None:
            return []
        wd, lo, hi, col = surface
        if not cfg.texture:
            return [(lo, hi, col.astype(np.float32))]
        panel = np.floor(geo.wall_along / 1.25)
        col = col * (0.85 + 0.3 * _panel_hash(panel))
        seam = (geo.wall_along - 1.25 * panel) < 0.04
        col = np.where(seam, col * 0.55, col).astype(np.float32)
        # Dark baseboard (lowest 0.12 m) and a trim line under the ceiling, as rows.
        base_row = (self.cy + f * (h - 0.12) / wd).astype(np.float32)
        trim_row = (self.cy - f * (self.world.wall_height - 0.08 - h) / wd).astype(np.float32)
        base, trim = self._rows_from(base_row), self._rows_below(trim_row)
        # The four shadings: plain, baseboard, trim, both (in float64, as per pixel).
        on_base = np.array([False, True, False, True])[:, None]
        on_trim = np.array([False, False, True, True])[:, None]
        values = col[None, :] * (1.0 - 0.55 * on_base - 0.3 * on_trim)
        base_lo, trim_hi = np.maximum(lo, base), np.minimum(hi, trim)
        return [(lo, hi, values[0]), (base_lo, hi, values[1]), (lo, trim_hi, values[2]),
                (base_lo, trim_hi, values[3])]

    def _box_layers(self, geo, dirs):
        # Row intervals [lo, hi) and per-column values of the nearest boxes, painted in order.
        cfg = self.cfg
        f, h = self.focal, cfg.mount_height
        surface = self._surface(geo.box_depth, geo.box_top, geo.box_bottom, cfg.box_level,
                                geo.box_segment, dirs)
        if surface is None:
            return []
        bd, lo, hi, col = surface
        if not cfg.texture:
            return [(lo, hi, col.astype(np.float32))]
        seg = np.maximum(geo.box_segment, 0)
        seg_len = np.hypot(*(self._segments.ends[seg] - self._segments.starts[seg]).T)
        along = geo.box_along - self._segments.along_offset[seg]
        edge = (along < 0.03) | (along > seg_len - 0.03)
        col = np.where(edge, col * 0.5, col).astype(np.float32)
        # Packing-tape band across the middle of every box face (0.42-0.58 of height).
        box_h = self._seg_height[seg]
        tape_top = (self.cy - f * (0.58 * box_h - h) / bd).astype(np.float32)
        tape_bottom = (self.cy - f * (0.42 * box_h - h) / bd).astype(np.float32)
        tape_lo = np.maximum(lo, self._rows_from(tape_top))
        tape_hi = np.minimum(hi, self._rows_below(tape_bottom))
        values = col[None, :] * (1.0 - 0.4 * np.array([False, True])[:, None])
        return [(lo, hi, values[0]), (tape_lo, tape_hi, values[1])]

    def _paint(self, img, lo, hi, values):
        # img[r, c] = values[c] for lo[c] <= r < hi[c], touching only the block that holds them.
        live = np.flatnonzero(lo < hi)
        if not len(live):
            return
        c0, c1 = live[0], live[-1] + 1
        r0, r1 = lo[live].min(), hi[live].max()
        rows = self._row_index[r0:r1]
        inside = rows >= lo[c0:c1]
        inside &= rows < hi[c0:c1]
        np.copyto(img[r0:r1, c0:c1], values[c0:c1], where=inside)

    def render(self, pose):
        """Render the raw (height, width) uint8 frame seen from vehicle ``pose`` (x, y, yaw)."""
        cfg = self.cfg
        cam_x, cam_y, yaw = self.camera_pose(pose)
        dirs = self._ray_directions(yaw)
        geo = self._column_geometry(cam_x, cam_y, dirs)
        walls = self._wall_layers(geo, dirs)
        layers = walls + self._box_layers(geo, dirs)
        # Textured wall and box shadings are float64, which makes the whole image float64.
        dtype = np.float64 if cfg.texture and layers else np.float32
        gain = cfg.brightness_gain
        if cfg.brightness_jitter > 0:
            gain = gain * float(np.exp(self._rng.normal(0.0, cfg.brightness_jitter)))
        # Without noise or jitter every level is known before the frame: paint final uint8
        # levels directly. Otherwise build the float image and finish it as a whole.
        final = cfg.noise_std == 0 and cfg.brightness_jitter == 0
        plain, marked = self._level_table(dtype) if final else self._plane_tables
        img = plain.copy()
        if cfg.texture:
            self._mark_texture(img, marked, cam_x, cam_y, yaw, walls[0][:2] if walls else None)
        if final:
            for lo, hi, values in layers:
                levels = np.clip(self._levels(values, gain), 0, 255).astype(np.uint8)
                self._paint(img, lo, hi, levels)
            return img

        img = img.astype(dtype, copy=False)
        for lo, hi, values in layers:
            self._paint(img, lo, hi, values)
        img = self._levels(img, gain)
        if cfg.noise_std > 0:
            img += self._rng.standard_normal(img.shape, dtype=np.float32) * np.float32(
                cfg.noise_std)
        return np.clip(img, 0, 255).astype(np.uint8)

"""The simulated camera: pinhole projection of walls, openings and boxes, crop, noise, gain."""
import numpy as np
import pytest

from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig
from monet_ros.sim.camera import Camera, CameraConfig
from monet_ros.sim.world import World

WIDTH = 2.4
LENGTH = 12.0
# Flat, well separated levels so the wall's rows can be read straight off the frame.
FLAT = dict(texture=False, ambient=1.0, wall_level=200.0, floor_level=20.0, ceiling_level=20.0,
            mount_x=0.0)


def straight_world(**extra):
    return World({'corridors': [{'name': 'c', 'start': [0, 0], 'end': [LENGTH, 0],
                                 'width': WIDTH}], **extra})


def wall_rows(frame, col):
    # First and last row of the run of wall-coloured pixels (anything brighter than floor).
    rows = np.flatnonzero(frame[:, col] > 50)
    assert len(rows) and np.all(np.diff(rows) == 1), f'column {col} wall is not one run'
    return rows[0], rows[-1]


def expected_rows(cfg, depth, wall_height=2.5):
    f = cfg.focal_px
    top = cfg.horizon_row - f * (wall_height - cfg.mount_height) / depth
    bottom = cfg.horizon_row + f * cfg.mount_height / depth
    # Pixel r shows the wall when top <= r + 0.5 < bottom.
    return int(np.ceil(top - 0.5)), int(np.ceil(bottom - 0.5)) - 1, top, bottom


def test_frame_is_raw_mono8_with_the_horizon_inside_the_crop():
    cam = Camera(straight_world())
    frame = cam.render((2.0, 0.0, 0.0))
    assert frame.shape == (480, 640) and frame.dtype == np.uint8
    crop = PreprocessConfig()
    assert crop.crop_y < cam.cfg.horizon_row < crop.crop_y + crop.crop_height
    assert preprocess_image(frame).shape == (224, 224)
    assert cam.cfg.focal_px == pytest.approx(320 / np.tan(np.deg2rad(43.5)))


def test_side_walls_project_at_their_analytic_depth():
    cfg = CameraConfig(**FLAT)
    cam = Camera(straight_world(), cfg)
    x0 = 1.0
    geo = cam.column_geometry((x0, 0.0, 0.0))
    frame = cam.render((x0, 0.0, 0.0))
    f = cfg.focal_px
    checked = 0
    for col in list(range(0, 200, 7)) + list(range(440, 640, 7)):
        slope = (col + 0.5 - 320) / f
        depth = (WIDTH / 2) / abs(slope)         # a side wall, reached at lateral = half width
        if x0 + depth > LENGTH + WIDTH / 2:
            continue
        assert geo.wall_depth[col] == pytest.approx(depth, rel=1e-9)
        first, last, top, bottom = expected_rows(cfg, depth)
        assert geo.wall_top[col] == pytest.approx(top, rel=1e-9)
        assert geo.wall_bottom[col] == pytest.approx(bottom, rel=1e-9)
        if min(abs(top - 0.5 - round(top - 0.5)), abs(bottom - 0.5 - round(bottom - 0.5))) < 1e-3:
            continue                              # boundary on a pixel centre: float32 tie
        assert wall_rows(frame, col) == (max(first, 0), min(last, 479)), col
        checked += 1
    assert checked > 40


def test_end_wall_projects_at_its_distance():
    cfg = CameraConfig(**FLAT)
    cam = Camera(straight_world(), cfg)
    end_wall = LENGTH + WIDTH / 2
    for x0 in (5.0, 8.3, 11.0):
        depth = end_wall - x0
        frame = cam.render((x0, 0.0, 0.0))
        first, last, _, _ = expected_rows(cfg, depth)
        for col in (316, 319, 320, 323):
            assert wall_rows(frame, col) == (max(first, 0), min(last, 479))
    # Farther away the wall's image shrinks (monotone in distance).
    near = wall_rows(cam.render((10.0, 0.0, 0.0)), 320)
    far = wall_rows(cam.render((4.0, 0.0, 0.0)), 320)
    assert far[1] - far[0] < near[1] - near[0]


def test_intersection_shows_as_an_opening():
    # A cross corridor at x = 8: columns looking into it see much farther walls.
    world = World({'corridors': [
        {'name': 'h', 'start': [0, 0], 'end': [16, 0], 'width': 2.0},
        {'name': 'v', 'start': [8, -8], 'end': [8, 8], 'width': 2.0}]})
    cam = Camera(world, CameraConfig(**FLAT))
    geo = cam.column_geometry((4.0, 0.0, 0.0))
    f = cam.cfg.focal_px
    slope = (np.arange(640) + 0.5 - 320) / f
    side = 1.0 / np.abs(slope)
    # Rays that would meet the side wall at 7 < x < 9 pass the opening and reach the cross
    # corridor's far wall at x = 9, depth 5.
    opening = (side > 3.0) & (side < 5.0)
    assert opening.sum() > 20
    assert np.allclose(geo.wall_depth[opening], 5.0)
    solid = side < 2.5
    assert np.allclose(geo.wall_depth[solid], side[solid])


def test_boxes_are_brighter_than_walls():
    world = straight_world(
        obstacle_areas=[{'corridor': 'c', 'along': [7, 7], 'count': [1, 1]}],
        obstacles={'size_min': [0.5, 0.5], 'size_max': [0.5, 0.5], 'height': [0.6, 0.6],
                   'yaw_max_deg': 0.0})
    box = world.boxes[0]
    cam = Camera(world)
    pose = (box.x - 3.0 - cam.cfg.mount_x, box.y, 0.0)
    geo = cam.column_geometry(pose)
    frame = cam.render(pose)
    rows = np.arange(480)[:, None] + 0.5
    box_px = (rows >= geo.box_top[None, :]) & (rows < geo.box_bottom[None, :])
    wall_px = (rows >= geo.wall_top[None, :]) & (rows < geo.wall_bottom[None, :]) & ~box_px
    assert geo.box_depth[320] == pytest.approx(3.0 - 0.25)
    assert box_px.sum() > 2000
    assert np.median(frame[box_px]) > np.percentile(frame[wall_px], 95)


def test_noise_and_brightness_are_seeded_options():
    world = straight_world()
    pose = (3.0, 0.2, 0.1)
    clean = Camera(world).render(pose).astype(float)
    noisy_cfg = CameraConfig(noise_std=4.0, seed=3)
    a, b = Camera(world, noisy_cfg), Camera(world, noisy_cfg)
    frames_a = [a.render(pose) for _ in range(2)]
    frames_b = [b.render(pose) for _ in range(2)]
    assert all(np.array_equal(fa, fb) for fa, fb in zip(frames_a, frames_b))
    assert not np.array_equal(frames_a[0], frames_a[1])
    assert not np.array_equal(frames_a[0], Camera(world, CameraConfig(noise_std=4.0, seed=4))
                              .render(pose))
    diff = frames_a[0].astype(float) - clean
    inside = (clean > 20) & (clean < 230)          # away from clipping
    assert np.std(diff[inside]) == pytest.approx(4.0, rel=0.1)
    dim = Camera(world, CameraConfig(brightness_gain=0.5, brightness_offset=10.0)).render(pose)
    assert np.abs(dim.astype(float) - (0.5 * clean + 10.0)).max() <= 1.0
    jitter = CameraConfig(brightness_jitter=0.2, seed=1)
    means = [Camera(world, jitter).render(pose).mean() for _ in range(2)]
    assert means[0] == means[1] != pytest.approx(clean.mean(), abs=0.5)


def test_texture_moves_with_the_car():
    # Floor tiles and wall panels are fixed in the world: driving forward changes the frame,
    # and so does turning; a flat-shaded straight corridor does not change going forward.
    world = World({'corridors': [{'name': 'c', 'start': [0, 0], 'end': [200, 0],
                                  'width': 2.4}]})
    cam = Camera(world)
    a = cam.render((50.0, 0.0, 0.0)).astype(int)
    b = cam.render((50.3, 0.0, 0.0)).astype(int)
    assert np.mean(np.abs(a - b)) > 1.0
    flat = Camera(world, CameraConfig(texture=False, ambient=1.0))
    assert np.array_equal(flat.render((50.0, 0.0, 0.0)), flat.render((50.3, 0.0, 0.0)))

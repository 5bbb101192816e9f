"""The simulated UST-20LX: scan parameters, analytic wall distances, REP-117 limits, noise."""
import numpy as np
import pytest

from monet_ros.sim.lidar import Lidar, LidarConfig
from monet_ros.sim.world import World

WIDTH = 2.4
LENGTH = 50.0


def straight_world(length=LENGTH, width=WIDTH):
    return World({'corridors': [{'name': 'c', 'start': [0, 0], 'end': [length, 0],
                                 'width': width}]})


def analytic_ranges(x, y, yaw, angles, x_min, x_max, half):
    # Distance to the rectangle [x_min, x_max] x [-half, half] from inside, per beam.
    a = yaw + angles
    dx, dy = np.cos(a), np.sin(a)
    with np.errstate(divide='ignore'):
        tx = np.where(dx > 0, (x_max - x) / dx, np.where(dx < 0, (x_min - x) / dx, np.inf))
        ty = np.where(dy > 0, (half - y) / dy, np.where(dy < 0, (-half - y) / dy, np.inf))
    return np.minimum(tx, ty)


def test_scan_parameters_are_the_ust20lx():
    lidar = Lidar(straight_world())
    scan = lidar.scan((10.0, 0.0, 0.0))
    assert scan.ranges.shape == (1081,) and scan.ranges.dtype == np.float32
    assert scan.angle_min == pytest.approx(np.deg2rad(-135))
    assert scan.angle_max == pytest.approx(np.deg2rad(135))
    assert scan.angle_increment == pytest.approx(np.deg2rad(0.25))
    assert scan.angle_min + 1080 * scan.angle_increment == pytest.approx(scan.angle_max)
    assert scan.scan_time == pytest.approx(1 / 40)
    assert scan.time_increment == pytest.approx(1 / 40 / 1440)
    assert (scan.range_min, scan.range_max) == (0.02, 20.0)
    assert scan.angles[540] == pytest.approx(0.0, abs=1e-12)


def test_ranges_match_analytic_wall_distances():
    lidar = Lidar(straight_world(), LidarConfig(range_noise_std=0.0))
    half = WIDTH / 2
    # Centred, heading along the corridor: beam 900 (+90 deg, left) and 180 (-90 deg, right).
    ranges = lidar.scan((10.0, 0.0, 0.0)).ranges
    assert ranges[900] == pytest.approx(half, abs=1e-6)
    assert ranges[180] == pytest.approx(half, abs=1e-6)
    # Oblique beams: half width / sin(angle); the end walls lie beyond range: +inf straight on.
    theta = np.deg2rad(30.0)
    assert ranges[540 + 120] == pytest.approx(half / np.sin(theta), abs=1e-5)
    assert ranges[540] == np.inf
    # Every beam, from an off-centre, turned pose near a dead end (end wall at x = L + w/2).
    x, y, yaw = LENGTH - 3.0, 0.4, 0.3
    scan = lidar.scan((x, y, yaw))
    expected = analytic_ranges(x, y, yaw, scan.angles, -half, LENGTH + half, half)
    expected = np.where(expected > 20.0, np.inf, expected)
    assert np.allclose(scan.ranges, expected, atol=1e-5, rtol=1e-6)
    assert np.isfinite(scan.ranges).sum() > 500


def test_out_of_range_readings_follow_rep117():
    lidar = Lidar(straight_world(), LidarConfig(range_noise_std=0.0, range_min=0.05))
    # 3 cm from the left wall: the beam straight left is too close -> -inf.
    ranges = lidar.scan((10.0, WIDTH / 2 - 0.03, 0.0)).ranges
    assert ranges[900] == -np.inf
    assert ranges[180] == pytest.approx(WIDTH - 0.03, abs=1e-5)
    assert ranges[540] == np.inf


def test_noise_is_seeded_and_has_the_configured_spread():
    world = straight_world()
    pose = (10.0, 0.0, 0.0)
    cfg = LidarConfig(range_noise_std=0.02, seed=7)
    a, b = Lidar(world, cfg), Lidar(world, cfg)
    scans_a = [a.scan(pose).ranges for _ in range(3)]
    scans_b = [b.scan(pose).ranges for _ in range(3)]
    for ra, rb in zip(scans_a, scans_b):
        assert np.array_equal(ra, rb)
    assert not np.array_equal(scans_a[0], scans_a[1])
    other = Lidar(world, LidarConfig(range_noise_std=0.02, seed=8)).scan(pose).ranges
    assert not np.array_equal(other, scans_a[0])
    truth = a.true_ranges(pose)
    finite = np.isfinite(truth)
    err = np.concatenate([r[finite] - truth[finite] for r in scans_a])
    assert np.std(err) == pytest.approx(0.02, rel=0.1)
    assert abs(np.mean(err)) < 0.003


def test_mount_offset_moves_the_scan_origin():
    world = straight_world()
    mounted = Lidar(world, LidarConfig(range_noise_std=0.0, mount_x=0.3, mount_yaw_deg=10.0))
    plain = Lidar(world, LidarConfig(range_noise_std=0.0))
    yaw = 0.2
    base = np.array([12.0, 0.1, yaw])
    shifted = (12.0 + 0.3 * np.cos(yaw), 0.1 + 0.3 * np.sin(yaw), yaw + np.deg2rad(10.0))
    assert np.allclose(mounted.scan(base).ranges, plain.scan(shifted).ranges, atol=1e-6)


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match='range_min'):
        LidarConfig(range_min=30.0)
    with pytest.raises(ValueError, match='num_beams'):
        LidarConfig(num_beams=1)


def test_boxes_return_their_near_face():
    world = World({'corridors': [{'name': 'c', 'start': [0, 0], 'end': [30, 0], 'width': 2.4}],
                   'obstacle_areas': [{'corridor': 'c', 'along': [15, 15], 'count': [1, 1]}],
                   'obstacles': {'size_min': [0.5, 0.4], 'size_max': [0.5, 0.4],
                                 'yaw_max_deg': 0.0}})
    box = world.boxes[0]
    lidar = Lidar(world, LidarConfig(range_noise_std=0.0))
    ranges = lidar.scan((10.0, box.y, 0.0)).ranges
    assert ranges[540] == pytest.approx(box.x - 0.25 - 10.0, abs=1e-6)


def test_scan_endpoints_lie_on_the_free_space_boundary():
    # In a shipped world with boxes: just short of every return is free, just past it is not,
    # so scans agree with the occupancy grid the localiser matches against.
    from monet_ros.sim.world import load_world
    world = load_world('env1', seed=4)
    lidar = Lidar(world, LidarConfig(range_noise_std=0.0))
    for name in ('start', 'middle', 'east'):
        # Offset off the round spawn coordinates so no beam runs exactly through a corner.
        pose = world.spawn_pose(name) + np.array([0.013, 0.007, 0.001])
        scan = lidar.scan(pose)
        hit = np.isfinite(scan.ranges)
        angles = pose[2] + scan.angles[hit]
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        r = scan.ranges[hit].astype(float)[:, None]
        assert hit.sum() > 300
        assert np.all(world.is_free(pose[:2] + dirs * (r - 0.01)))
        assert not np.any(world.is_free(pose[:2] + dirs * (r + 0.01)))

"""The pose node's ROS-free helpers for issue 21: TF chains, LiDAR mounts, wheel odometry.

navigation.localisation: FrameTree composes base_link -> the scan's frame as tf2 does,
lidar_mount reduces it to the plane (upside down mirrored, tilted refused), ScanLocaliser takes
its scans from that mount, and OdometryBuffer gives the motion between two scan stamps.
"""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from monet_ros.navigation.localisation import (between, box_world_grid, box_world_scan,
                                               compose, FrameTree, l_corridor_path,
                                               l_corridor_world, lidar_mount, LidarMount,
                                               LocalisationConfig, MountError, OccupancyMap,
                                               OdometryBuffer, rpy_matrix, ScanLocaliser,
                                               wrap_angle)
from monet_ros.nodes.pose import quaternion_from_rpy, Rep105Frames


def _set(tree, parent, child, xyz, rpy):
    tree.set(parent, child, xyz, quaternion_from_rpy(*rpy))


def _matrix(xyz, rpy):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler('xyz', rpy).as_matrix()
    m[:3, 3] = xyz
    return m


def test_frame_tree_composes_as_tf2():
    """Chains, a frame beside base_link under base_footprint, leading slashes, missing links."""
    tree = FrameTree()
    _set(tree, 'base_footprint', 'base_link', (0.0, 0.0, 0.05), (0.0, 0.0, 0.0))
    _set(tree, 'base_link', 'lidar_mount', (0.15, 0.0, 0.3), (math.pi, 0.0, 0.0))
    _set(tree, '/lidar_mount', 'laser', (0.0, 0.05, 0.0), (0.0, 0.0, math.pi / 2))
    _set(tree, 'base_footprint', 'base_scan', (-0.05, 0.0, 0.18), (0.0, 0.0, math.pi))
    want = (_matrix((0.15, 0.0, 0.3), (math.pi, 0.0, 0.0))
            @ _matrix((0.0, 0.05, 0.0), (0.0, 0.0, math.pi / 2)))
    t, r = tree.lookup('base_link', 'laser')
    np.testing.assert_allclose(t, want[:3, 3], atol=1e-12)
    np.testing.assert_allclose(r, want[:3, :3], atol=1e-12)
    t, r = tree.lookup('base_link', '/base_scan')
    np.testing.assert_allclose(t, (-0.05, 0.0, 0.13), atol=1e-12)
    np.testing.assert_allclose(r, rpy_matrix(0.0, 0.0, math.pi), atol=1e-12)
    t, r = tree.lookup('base_link', 'base_link')
    np.testing.assert_allclose(t, 0.0) and np.testing.assert_allclose(r, np.eye(3))
    assert tree.lookup('base_link', 'camera') is None
    _set(tree, 'odom', 'other_tree', (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert tree.lookup('base_link', 'other_tree') is None
    assert tree.parent('laser') == 'lidar_mount' and tree.parent('base_footprint') is None
    version = tree.version
    assert not tree.set('lidar_mount', 'laser', (0.0, 0.05, 0.0),
                        quaternion_from_rpy(0.0, 0.0, math.pi / 2))
    assert tree.version == version
    with pytest.raises(ValueError, match='not a rotation'):
        tree.set('base_link', 'x', (0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ValueError, match='two different frames'):
        tree.set('a', 'a', (0, 0, 0), (0, 0, 0, 1))
    # A loop (two nodes disagreeing) must not hang a lookup.
    _set(tree, 'laser', 'base_footprint', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert tree.lookup('base_link', 'nowhere') is None
    assert tree.lookup('base_link', 'laser') is not None


def test_lidar_mount_upright_upside_down_and_tilted():
    """yaw from the scan frame's x axis; roll pi (or pitch pi) mirrors; tilts are refused."""
    m = lidar_mount((0.1, 0.2, 0.3), rpy_matrix(0.0, 0.0, math.pi / 2), 0.1)
    assert (m.x, m.y, m.yaw, m.upside_down) == (0.1, 0.2, pytest.approx(math.pi / 2), False)
    m = lidar_mount((0.0, 0.0, 0.0), rpy_matrix(math.pi, 0.0, 0.3), 0.1)
    assert m.upside_down and m.yaw == pytest.approx(0.3)
    # Pitch pi is the same mirror turned half round.
    m = lidar_mount((0.0, 0.0, 0.0), rpy_matrix(0.0, math.pi, 0.0), 0.1)
    assert m.upside_down and abs(float(wrap_angle(m.yaw - math.pi))) < 1e-9
    # A beam at +30 deg of an upside-down LiDAR facing forward points 30 deg to the right.
    assert m.beam_angles([0.5])[0] == pytest.approx(math.pi - 0.5)
    assert lidar_mount((0, 0, 0), rpy_matrix(0.05, -0.05, 0.0), 0.1).yaw == pytest.approx(
        0.0, abs=0.01)
    with pytest.raises(MountError, match='tilted 30.0 deg'):
        lidar_mount((0, 0, 0), rpy_matrix(0.0, math.radians(30), 0.0), 0.1)
    with pytest.raises(MountError):
        lidar_mount((0, 0, 0), rpy_matrix(math.pi / 2, 0.0, 0.0), 0.1)


def _scan_from(boxes, mount, pose, angles, rng):
    sensor = compose(pose, mount.pose)
    # Upside down, beam k of the LiDAR points at mount.yaw - angle in the base frame.
    world = mount.beam_angles(angles) - mount.yaw
    ranges = box_world_scan(boxes, sensor, world, 20.0) + rng.normal(0.0, 0.01, len(angles))
    return ranges


@pytest.mark.slow
@pytest.mark.parametrize('mount, angle_min, increment, beams', [
    (LidarMount(0.2, 0.1, math.pi / 2), -3 * math.pi / 4, math.radians(0.25), 1081),
    (LidarMount(0.15, -0.05, -math.pi / 2, upside_down=True), 3 * math.pi / 4,
     -math.radians(0.25), 1081),
    (LidarMount(-0.05, 0.0, math.pi), -math.pi, math.radians(0.25), 1440),
], ids=['yaw90', 'upside_down_negative_increment', 'yaw180_360deg'])
def test_localiser_takes_scans_from_the_mount(mount, angle_min, increment, beams):
    """Along the L corridor, scans from the mount with beams without an echo (inf, NaN, 0,
    past range_max) track the base within 5 cm and 1 deg; with the config's mount (0) the
    same scans do not.
    """
    boxes, bounds = l_corridor_world()
    grid, origin = box_world_grid(boxes, bounds, 0.05)
    occ = OccupancyMap(grid, origin, 0.05)
    path = l_corridor_path(0.05)[:120]
    angles = angle_min + increment * np.arange(beams)
    rng = np.random.default_rng(0)
    loc = ScanLocaliser(occ, initial_pose=path[0], mount=mount)
    assert loc.mount == mount and loc.config.lidar_yaw_rad == mount.yaw
    plain = ScanLocaliser(occ, initial_pose=path[0])
    worst, plain_worst = 0.0, 0.0
    for k, truth in enumerate(path):
        r = _scan_from(boxes, mount, truth, angles, rng)
        r[rng.random(beams) < 0.05] = rng.choice([np.inf, np.nan, 0.0, 65.533])
        motion = between(path[k - 1], truth) if k else None
        for matcher in (loc, plain):
            res = matcher.update(r, angle_min, increment, range_min=0.02, range_max=60.0,
                                 motion=motion)
            d = between(truth, res.pose)
            err = max(math.hypot(d[0], d[1]) / 0.05, abs(math.degrees(d[2])))
            if matcher is loc:
                worst = max(worst, err)
            else:
                plain_worst = max(plain_worst, err)
    assert worst < 1.0, worst
    assert plain_worst > 5.0, plain_worst


def test_default_mount_is_the_config():
    """Without a mount the config's lidar_x_m, lidar_y_m, lidar_yaw_rad place the scans."""
    boxes, bounds = l_corridor_world()
    grid, origin = box_world_grid(boxes, bounds, 0.05)
    cfg = LocalisationConfig(lidar_x_m=0.2, lidar_y_m=-0.1, lidar_yaw_rad=0.3)
    loc = ScanLocaliser(OccupancyMap(grid, origin, 0.05), config=cfg)
    assert loc.mount == LidarMount(0.2, -0.1, 0.3)
    pts = loc.scan_points([1.0, 2.0], -0.1, 0.1)
    phi = np.array([-0.1, 0.0]) + 0.3
    np.testing.assert_allclose(pts, np.stack([0.2 + np.array([1.0, 2.0]) * np.cos(phi),
                                              -0.1 + np.array([1.0, 2.0]) * np.sin(phi)], 1))
    with pytest.raises(TypeError):
        loc.set_mount((0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match='finite'):
        LidarMount(0.0, math.nan, 0.0)


def test_odometry_buffer():
    """Interpolated between poses, extrapolated a little past the newest, None elsewhere;
    out-of-order poses sorted in; time running back by more than the horizon starts afresh.
    """
    buf = OdometryBuffer(horizon_s=1.0, max_extrapolation_s=0.1)
    assert buf.pose_at(0.0) is None and buf.motion(0.0, 1.0) is None
    for k in (0, 2, 1, 3):          # 50 Hz along a circle of 1 m radius, one out of order
        a = 0.02 * k
        buf.add(10.0 + 0.02 * k, (math.sin(a), 1.0 - math.cos(a), a))
    np.testing.assert_allclose(buf.pose_at(10.03)[2], 0.03, atol=1e-12)
    np.testing.assert_allclose(buf.pose_at(10.13)[2], 0.13, atol=1e-12)  # extrapolated
    assert buf.pose_at(10.2) is None and buf.pose_at(9.99) is None
    d = buf.motion(10.01, 10.05)
    np.testing.assert_allclose(d, between((math.sin(0.01), 1 - math.cos(0.01), 0.01),
                                          (math.sin(0.05), 1 - math.cos(0.05), 0.05)),
                               atol=1e-5)
    buf.add(10.08, (0.0, 0.0, 1.0))   # a repeated stamp: the newer pose wins
    buf.add(10.08, (0.0, 0.0, 2.0))
    assert buf.pose_at(10.08)[2] == 2.0 and len(buf) == 5
    buf.add(12.0, (0.0, 0.0, 0.0))      # the older poses fall out of the horizon
    assert len(buf) == 1 and buf.newest_time == 12.0
    buf.add(3.0, (5.0, 0.0, 0.0))       # a looped replay
    assert len(buf) == 1 and buf.pose_at(3.0)[0] == 5.0
    with pytest.raises(ValueError):
        buf.add(4.0, (math.nan, 0.0, 0.0))


def test_rep105_frames_with_wheel_odometry():
    """With the odometry's pose, odom -> base_link is it and map -> odom corrects its drift."""
    frames = Rep105Frames(0.5, 0.5)
    for k in range(5):
        pose = (10.0 + 0.1 * k, 2.0, 0.5)
        odom = (0.103 * k, 0.0, 0.01 * k)          # 3 % long, a gyro drifting
        frames.update(pose, odom_pose=odom)
        np.testing.assert_allclose(frames.odom_to_base, odom)
        np.testing.assert_allclose(compose(frames.map_to_odom, frames.odom_to_base), pose,
                                   atol=1e-12)


@pytest.mark.slow
def test_odometry_prior_in_a_featureless_corridor():
    """ScanLocaliser alone: along a 2.4 m corridor with nothing else in 20 m, a car that
    brakes and stands slides on at constant velocity; the odometry's steps hold it.
    """
    walls = [(-0.2, -0.2, 120.2, 0.0), (-0.2, 2.4, 120.2, 2.6), (-0.2, -0.2, 0.0, 2.6),
             (120.0, -0.2, 120.2, 2.6), (3.0, 2.0, 3.4, 2.4), (6.0, 0.0, 6.4, 0.4)]
    grid, origin = box_world_grid(walls, (-1.0, -1.0, 121.0, 3.6), 0.05)
    occ = OccupancyMap(grid, origin, 0.05)
    dt, x, path = 0.025, 1.0, []
    for k in range(int(13.0 / dt)):
        t = k * dt
        path.append((x, 1.2, 0.0))
        x += dt * (1.0 if t < 7 else 8.0 - t if t < 8 else 0.0 if t < 11 else min(1.0, t - 11))
    angles = -3 * math.pi / 4 + math.radians(0.25) * np.arange(1081)
    rng = np.random.default_rng(0)
    slide = {}
    for odometry in (False, True):
        loc = ScanLocaliser(occ, initial_pose=path[0])
        worst = 0.0
        for k, truth in enumerate(path):
            r = box_world_scan(walls, truth, angles, 20.0) + rng.normal(0.0, 0.01, 1081)
            motion = None
            if odometry and k:
                motion = between(path[k - 1], truth) * (1.03, 1.0, 1.0)
            res = loc.update(r, angles[0], angles[1] - angles[0], range_min=0.02,
                             range_max=60.0, motion=motion, stamp=k * dt)
            worst = max(worst, abs(between(truth, res.pose)[0]))
        slide[odometry] = worst
    assert slide[False] > 3.0 and slide[True] < 0.2, slide

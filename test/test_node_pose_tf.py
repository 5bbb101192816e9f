"""Pose node frames (REP-105): /localization/odometry, /tf map -> odom -> base_link, /tf_static."""
import math
import time

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import NodeProcess, Probe
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from monet_ros.navigation.map_files import save_map_server_map
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.camera import CameraParams
from monet_ros.nodes.sim import SimParams
from monet_ros.sim.lidar import Lidar
from monet_ros.sim.world import load_world

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

POSE = '/localization/pose'
ODOM = '/localization/odometry'
# As tf2_ros's broadcasters and listeners.
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
TF_STATIC_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL,
                           history=HistoryPolicy.KEEP_LAST)


def _scan_msg(lidar, pose, stamp_ns):
    s = lidar.scan(pose)
    return conv.scan_to_msg(s.ranges, angle_min=s.angle_min, angle_increment=s.angle_increment,
                            range_min=s.range_min, range_max=s.range_max, stamp_ns=stamp_ns)


def _drive(probe, pub, lidar, poses):
    """Publish one scan per pose, each after the previous one's pose arrived (up to 5 s)."""
    for pose in poses:
        stamp = probe.node.get_clock().now().nanoseconds
        pub.publish(_scan_msg(lidar, pose, stamp))
        probe.wait_for(lambda: any(conv.stamp_to_ns(m.header.stamp) == stamp
                                   for m in probe.messages(POSE)), 5.0, poll=0.005)
        time.sleep(0.05)


def _matrix(translation, rotation):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat([rotation.x, rotation.y, rotation.z, rotation.w]).as_matrix()
    m[:3, 3] = [translation.x, translation.y, translation.z]
    return m


def _tf_matrix(t):
    return _matrix(t.transform.translation, t.transform.rotation)


def _pose_matrix(pose):
    return _matrix(pose.position, pose.orientation)


def _tf_by_stamp(probe):
    """{stamp_ns: {(parent, child): TransformStamped}} of everything on /tf."""
    out = {}
    for msg in probe.messages('/tf'):
        for t in msg.transforms:
            out.setdefault(conv.stamp_to_ns(t.header.stamp), {})[
                (t.header.frame_id, t.child_frame_id)] = t
    return out


def _complete_stamps(probe):
    """Stamps of the poses whose Odometry and whole /tf chain the probe has received."""
    odoms = {conv.stamp_to_ns(m.header.stamp) for m in probe.messages(ODOM)}
    chains = {k for k, v in _tf_by_stamp(probe).items()
              if {('map', 'odom'), ('odom', 'base_link')} <= set(v)}
    return {conv.stamp_to_ns(m.header.stamp) for m in probe.messages(POSE)} & odoms & chains


def _planar(m):
    return m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])


@pytest.fixture(scope='module')
def env1_map(tmp_path_factory):
    """env1 with the boxes of seed 0 as `monet-ros export-map env1` writes it (map_server)."""
    grid = load_world('env1', seed=0).occupancy_grid(0.05)
    return save_map_server_map(tmp_path_factory.mktemp('maps') / 'env1.yaml', grid.data,
                               resolution=grid.resolution, origin=(grid.origin_x, grid.origin_y))


def _start_params(map_file, pose):
    """The pose node on ``map_file``, starting at ``pose`` (x, y, yaw)."""
    x, y, yaw = (float(v) for v in pose)
    return {'map_file': str(map_file), 'use_initial_pose': True, 'initial_x': x,
            'initial_y': y, 'initial_yaw': yaw}


def _probe_with_inputs(probe):
    probe.subscribe(PoseStamped, POSE, qos.SENSOR)
    probe.subscribe(Odometry, ODOM, qos.SENSOR)
    probe.subscribe(TFMessage, '/tf', TF_QOS)
    return probe.publisher(LaserScan, '/scan', qos.SENSOR)


def test_odometry_and_tf_chain_compose_to_the_pose(env1_map):
    """Each pose has an Odometry (map -> base_link) and a /tf chain composing to it (1e-6)."""
    world = load_world('env1', seed=0)
    lidar = Lidar(world)
    x0, y0, _ = world.spawn_pose('start')
    params = _start_params(env1_map, world.spawn_pose('start'))
    poses = [(x0 + 0.04 * k, y0 + 0.005 * k, 0.01 * k) for k in range(15)]
    with Probe('pose_tf_probe') as probe:
        pub = _probe_with_inputs(probe)
        with NodeProcess('pose', params=params) as node:
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 20.0), node.output
            _drive(probe, pub, lidar, poses)
            assert probe.wait_for(lambda: len(_complete_stamps(probe)) >= 10, 30.0), node.output
            assert node.alive(), node.output
    # Up to the last pose whose Odometry and /tf arrived, every pose has both. A pose after it
    # may have been published as the node was stopped, before its Odometry (CI, 2026-12-24).
    done = max(_complete_stamps(probe))
    pose_msgs = [m for m in probe.messages(POSE) if conv.stamp_to_ns(m.header.stamp) <= done]
    assert len(pose_msgs) >= 10, node.output
    odoms = {conv.stamp_to_ns(m.header.stamp): m for m in probe.messages(ODOM)}
    tfs = _tf_by_stamp(probe)
    first_map_to_odom = None
    for p in pose_msgs:
        stamp = conv.stamp_to_ns(p.header.stamp)
        odom = odoms[stamp]
        assert odom.header.frame_id == 'map' and odom.child_frame_id == 'base_link'
        np.testing.assert_allclose(_pose_matrix(odom.pose.pose), _pose_matrix(p.pose),
                                   atol=1e-12)
        cov = np.array(odom.pose.covariance).reshape(6, 6)
        assert all(cov[i, i] > 0 for i in (0, 1, 5)) and np.allclose(cov, cov.T)
        chain = tfs[stamp]
        assert set(chain) == {('map', 'odom'), ('odom', 'base_link')}
        composed = _tf_matrix(chain[('map', 'odom')]) @ _tf_matrix(chain[('odom', 'base_link')])
        np.testing.assert_allclose(composed, _pose_matrix(p.pose), atol=1e-6)
        if first_map_to_odom is None:
            first_map_to_odom = _tf_matrix(chain[('map', 'odom')])
            # odom starts at the first localised pose: odom -> base_link is the identity.
            np.testing.assert_allclose(_tf_matrix(chain[('odom', 'base_link')]), np.eye(4),
                                       atol=1e-9)
    # Tracking without jumps: map -> odom stays where it started, the motion is in odom.
    last = _tf_by_stamp(probe)[conv.stamp_to_ns(pose_msgs[-1].header.stamp)]
    np.testing.assert_allclose(_tf_matrix(last[('map', 'odom')]), first_map_to_odom, atol=1e-9)
    x, y, _ = _planar(_tf_matrix(last[('odom', 'base_link')]))
    assert math.hypot(x, y) > 0.3


def test_initialpose_jump_goes_to_map_odom(env1_map):
    """A relocalisation moves map -> odom; odom -> base_link stays continuous across it."""
    world = load_world('env1', seed=0)
    lidar = Lidar(world)
    x0, y0, _ = world.spawn_pose('start')
    params = _start_params(env1_map, world.spawn_pose('start'))
    start = [(x0 + 0.04 * k, y0, 0.0) for k in range(6)]
    far = (35.0, 8.0, 0.0)
    after = [(far[0] + 0.04 * k, far[1], 0.0) for k in range(6)]
    with Probe('pose_tf_probe') as probe:
        pub = _probe_with_inputs(probe)
        init = probe.publisher(PoseWithCovarianceStamped, '/initialpose', qos.COMMAND)
        with NodeProcess('pose', params=params) as node:
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 20.0), node.output
            assert probe.wait_for(lambda: init.get_subscription_count() > 0, 20.0)
            _drive(probe, pub, lidar, start)
            before = len(probe.messages(POSE))
            est = PoseWithCovarianceStamped()
            est.header.frame_id = 'map'
            est.pose.pose.position.x, est.pose.pose.position.y = far[0] + 0.1, far[1]
            est.pose.pose.orientation.w = 1.0
            init.publish(est)
            assert probe.wait_for(lambda: 'initial pose' in node.output, 20.0), node.output
            _drive(probe, pub, lidar, after)
            probe.wait_for(lambda: len(probe.messages(POSE)) >= before + 5
                           and len(probe.messages('/tf')) >= len(probe.messages(POSE)), 20.0)
            assert node.alive(), node.output
    tfs = _tf_by_stamp(probe)
    chain = [tfs[conv.stamp_to_ns(p.header.stamp)] for p in probe.messages(POSE)]
    assert len(chain) >= before + 5 and before >= 4
    odom = [_planar(_tf_matrix(c[('odom', 'base_link')])) for c in chain]
    map_odom = [_planar(_tf_matrix(c[('map', 'odom')])) for c in chain]
    steps = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(odom, odom[1:])]
    assert max(steps) < 0.2, steps                      # continuous: scans are 4 cm apart
    moved = math.hypot(map_odom[-1][0] - map_odom[0][0], map_odom[-1][1] - map_odom[0][1])
    assert moved > 10.0                                 # the 30 m jump went into map -> odom
    last_pose = probe.messages(POSE)[-1].pose.position
    assert math.hypot(last_pose.x - after[-1][0], last_pose.y - after[-1][1]) < 0.1


def test_tf_static_latched_mounts_as_configured(env1_map):
    """A late subscriber gets base_link -> camera, and -> laser as the parameters say once the
    scans showed that no other node places the laser (before that: the camera alone).
    """
    world = load_world('env1', seed=0)
    lidar = Lidar(world)
    params = {'lidar_x_m': 0.12, 'lidar_y_m': -0.03, 'lidar_yaw_rad': 0.05, 'laser_z_m': 0.18,
              'laser_roll_rad': 0.01, 'laser_pitch_rad': -0.02,
              'camera_x_m': 0.3, 'camera_y_m': 0.02, 'camera_z_m': 0.21,
              'camera_roll_rad': 0.0, 'camera_pitch_rad': 0.15, 'camera_yaw_rad': -0.1,
              'laser_tf_wait_s': 0.3, **_start_params(env1_map, world.spawn_pose('start'))}
    # The frames must be those the scans and the images carry.
    assert SimParams().laser_frame_id == 'laser' and SimParams().camera_frame_id == 'camera'
    assert CameraParams().frame_id == 'camera'
    with Probe('pose_tf_static_probe') as probe:
        pub = _probe_with_inputs(probe)
        with NodeProcess('pose', params=params) as node:
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 20.0), node.output
            # Subscribed only after the node published: the message is latched.
            probe.subscribe(TFMessage, '/tf_static', TF_STATIC_QOS)
            first = probe.wait_for_messages('/tf_static', 1, timeout=20.0)
            assert [t.child_frame_id for t in first[0].transforms] == ['camera'], node.output

            def fallback():
                _drive(probe, pub, lidar, [world.spawn_pose('start')])
                return any(len(m.transforms) == 2 for m in probe.messages('/tf_static'))
            assert probe.wait_for(fallback, 30.0, poll=0.0), node.output
            assert node.alive(), node.output
    msgs = probe.messages('/tf_static')
    assert 'no transform base_link -> laser' in node.output
    by_child = {t.child_frame_id: t for t in msgs[-1].transforms}
    assert set(by_child) == {'laser', 'camera'}
    assert all(t.header.frame_id == 'base_link' for t in by_child.values())
    laser = _tf_matrix(by_child['laser'])
    np.testing.assert_allclose(laser[:3, 3], [0.12, -0.03, 0.18], atol=1e-12)
    np.testing.assert_allclose(
        laser[:3, :3], Rotation.from_euler('xyz', [0.01, -0.02, 0.05]).as_matrix(), atol=1e-9)
    camera = _tf_matrix(by_child['camera'])
    np.testing.assert_allclose(camera[:3, 3], [0.3, 0.02, 0.21], atol=1e-12)
    body = Rotation.from_euler('xyz', [0.0, 0.15, -0.1]).as_matrix()
    # Optical frame: x right (-y body), y down (-z body), z forward (x body).
    optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    np.testing.assert_allclose(camera[:3, :3], body @ optical, atol=1e-9)

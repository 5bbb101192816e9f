"""pose takes the LiDAR mount from the bag's /tf_static (issue 21), on bags as a car records them.

The bags are written with rosbags (an independent writer, not the project's) in the Hokuyo
urg_node's conventions: /scan in frame ``laser`` (or a URDF's ``lidar_link`` / ``base_scan``),
the UST-20LX's geometry (1081 beams over 270 deg, 0.25 deg apart, 40 Hz, range_min 0.02 m and
range_max 60 m in the message with real echoes only to about 20 m), beams without an echo as
inf, NaN, 0, 0.001 (an error code below range_min) or 65.533 (beyond range_max), and
/tf_static recorded once, reliable and transient local, as robot_state_publisher offers it.
The bag plays through the replay node on bag time (/clock), as ``monet-ros up replay`` runs it.

Before issue 21 pose ignored /tf_static and the scan's frame_id: with the LiDAR at yaw +90 deg
the heading came out 90 deg off.
"""
import math

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, NodeProcess, Probe
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from tf2_msgs.msg import TFMessage

from monet_ros.navigation.map_files import save_map_server_map
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim.world import load_world

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
POSE = '/localization/pose'
T0 = 1_700_000_000_123_456_789          # a car's clock: bag time, not the simulator's 0
SCAN_PERIOD_NS = 25_000_000             # 40 Hz
# urg_node on a UST-20LX.
UST_BEAMS, UST_INCREMENT = 1081, math.radians(0.25)
UST_RANGE_MIN, UST_RANGE_MAX, UST_REACH = 0.02, 60.0, 20.0
# As tf2's TransformListener hears /tf_static.
TF_STATIC_LISTEN = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL,
                              history=HistoryPolicy.KEEP_LAST)
_INFINITE = QosTime(9223372036, 854775807)


def bag_qos(*, reliable=True, latched=False, depth=10):
    """One offered QoS profile as ``ros2 bag record`` stores it."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


# What each driver offers: robot_state_publisher /tf_static, urg_node2 /scan (QoS(20)),
# a wheel-odometry driver (diff_drive_controller) /odom and /tf.
TF_STATIC_QOS = bag_qos(latched=True, depth=1)
SCAN_QOS = bag_qos(depth=20)
ODOM_QOS = bag_qos(depth=10)
TF_QOS = bag_qos(depth=100)


def header(stamp_ns, frame):
    """A std_msgs/Header."""
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=frame)


def quaternion(roll=0.0, pitch=0.0, yaw=0.0):
    """(x, y, z, w) of fixed-axis roll, pitch, yaw (as URDF's rpy)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def transform(stamp_ns, parent, child, xyz, rpy):
    """A geometry_msgs/TransformStamped."""
    qx, qy, qz, qw = quaternion(*rpy)
    return T['geometry_msgs/msg/TransformStamped'](
        header=header(stamp_ns, parent), child_frame_id=child,
        transform=T['geometry_msgs/msg/Transform'](
            translation=T['geometry_msgs/msg/Vector3'](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=T['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw)))


def tf_message(transforms):
    """A tf2_msgs/TFMessage."""
    return T['tf2_msgs/msg/TFMessage'](transforms=list(transforms))


def scan_message(stamp_ns, frame, angle_min, increment, ranges):
    """A UST-20LX LaserScan as urg_node fills it."""
    n = len(ranges)
    return T['sensor_msgs/msg/LaserScan'](
        header=header(stamp_ns, frame), angle_min=angle_min,
        angle_max=angle_min + increment * (n - 1), angle_increment=increment,
        time_increment=0.025 / 1440, scan_time=0.025, range_min=UST_RANGE_MIN,
        range_max=UST_RANGE_MAX, ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32))


def odometry_message(stamp_ns, pose, twist, frame='odom', child='base_link'):
    """A nav_msgs/Odometry as a wheel-odometry driver publishes it."""
    x, y, yaw = pose
    cov = np.zeros(36)
    cov[[0, 7, 35]] = 1e-3
    return T['nav_msgs/msg/Odometry'](
        header=header(stamp_ns, frame), child_frame_id=child,
        pose=T['geometry_msgs/msg/PoseWithCovariance'](
            pose=T['geometry_msgs/msg/Pose'](
                position=T['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
                orientation=T['geometry_msgs/msg/Quaternion'](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
            covariance=cov),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](
            twist=T['geometry_msgs/msg/Twist'](
                linear=T['geometry_msgs/msg/Vector3'](x=twist[0], y=0.0, z=0.0),
                angular=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=twist[1])),
            covariance=cov))


def write_bag(path, topics):
    """Write ``{topic: (msgtype, qos, [(t_ns, msg), ...])}`` as one MCAP bag, in time order."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {topic: w.add_connection(topic, msgtype, typestore=TS,
                                         offered_qos_profiles=[profile])
                 for topic, (msgtype, profile, _) in topics.items()}
        rows = sorted((t, i, topic, msg) for topic, (_, _, msgs) in topics.items()
                      for i, (t, msg) in enumerate(msgs))
        for t, _, topic, msg in rows:
            w.write(conns[topic], t, TS.serialize_cdr(msg, topics[topic][0]))
    return path


def urg_quirks(ranges, rng):
    """What a UST-20LX reports: no echo past its reach, as the drivers code it, and dropouts."""
    r = np.array(ranges, dtype=np.float64)
    r = r + rng.normal(0.0, 0.01, r.shape)
    none = ~np.isfinite(r) | (r > UST_REACH)
    codes = np.array([np.inf, np.nan, 0.0, 0.001, 65.533])
    r[none] = codes[rng.integers(0, len(codes), int(none.sum()))]
    dropout = rng.random(r.shape) < 0.02
    r[dropout] = codes[rng.integers(0, len(codes), int(dropout.sum()))]
    return r


class Mount:
    """A LiDAR on the car: where its scan frame is on base_link, and the scan's layout."""

    def __init__(self, x, y, yaw, *, upside_down=False, angle_min=-3 * math.pi / 4,
                 increment=UST_INCREMENT, beams=UST_BEAMS):
        self.x, self.y, self.yaw, self.upside_down = x, y, yaw, upside_down
        self.angle_min, self.increment, self.beams = angle_min, increment, beams

    def scan_ranges(self, world, base_pose):
        """True distances of the scan's beams from the LiDAR at ``base_pose`` (x, y, yaw)."""
        bx, by, byaw = base_pose
        c, s = math.cos(byaw), math.sin(byaw)
        origin = (bx + c * self.x - s * self.y, by + s * self.x + c * self.y)
        angles = self.angle_min + self.increment * np.arange(self.beams)
        # Upside down the beams turn clockwise seen from above.
        world_angles = byaw + self.yaw + (-angles if self.upside_down else angles)
        dirs = np.stack([np.cos(world_angles), np.sin(world_angles)], axis=1)
        return world.cast_rays(origin, dirs, max_range=UST_RANGE_MAX).distance


def drive_path(start, seconds, speed=0.6, turn_rate=0.05):
    """Base poses every scan period along a gentle arc from ``start``; {t_ns: (x, y, yaw)}."""
    x, y, yaw = start
    out = {}
    dt = SCAN_PERIOD_NS / 1e9
    for k in range(int(seconds / dt)):
        out[T0 + k * SCAN_PERIOD_NS] = (x, y, yaw)
        x, y = x + speed * dt * math.cos(yaw), y + speed * dt * math.sin(yaw)
        yaw += turn_rate * dt
    return out


@pytest.fixture(scope='module')
def env1():
    """The simulator's env1 world (seed 0)."""
    world = load_world('env1', seed=0)
    return world


@pytest.fixture(scope='module')
def env1_map(tmp_path_factory, env1):
    """env1 as a nav2 map_server map."""
    grid = env1.occupancy_grid(0.05)
    return save_map_server_map(tmp_path_factory.mktemp('maps') / 'env1.yaml', grid.data,
                               resolution=grid.resolution, origin=(grid.origin_x, grid.origin_y))


def mount_bag(path, world, mount, frame, static_edges, seconds=3.0, seed=0):
    """A bag of /scan from ``mount`` along a drive from env1's start, with ``static_edges``.

    ``static_edges`` [(parent, child, xyz, rpy)] go into one /tf_static message at the start
    (none: no /tf_static). Returns (bag path, {scan stamp: true base pose}).
    """
    rng = np.random.default_rng(seed)
    truth = drive_path(world.spawn_pose('start'), seconds)
    scans = [(t, scan_message(t, frame, mount.angle_min, mount.increment,
                              urg_quirks(mount.scan_ranges(world, pose), rng)))
             for t, pose in truth.items()]
    topics = {'/scan': ('sensor_msgs/msg/LaserScan', SCAN_QOS, scans)}
    if static_edges:
        msg = tf_message(transform(T0, *edge) for edge in static_edges)
        topics['/tf_static'] = ('tf2_msgs/msg/TFMessage', TF_STATIC_QOS, [(T0 - 10**6, msg)])
    return write_bag(path, topics), truth


def status(probe):
    """The newest /diagnostics values and message of the pose node."""
    s = diagnostic(probe, 'pose')
    return ({}, '') if s is None else (s.values, s.message)


def replay_through_pose(bag, pose_params, topics, *, extra_wait=None):
    """Play ``bag`` (``topics``) on bag time into a pose node; return (poses, probe, outputs).

    ``poses`` is [(stamp_ns, x, y, yaw)] of /localization/pose.
    """
    params = dict(pose_params, use_sim_time=True, motion_command_topic='')
    with Probe('pose_bag_probe') as probe:
        probe.subscribe(PoseStamped, POSE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        probe.subscribe(TFMessage, '/tf_static', TF_STATIC_LISTEN)
        probe.subscribe(TFMessage, '/tf', qos.TF)
        with NodeProcess('pose', params=params) as pose:
            assert probe.wait_for(lambda: probe.node.count_subscribers('/scan') > 0
                                  and probe.node.count_publishers(POSE) > 0, 30.0), pose.output
            replay_params = {'bag': str(bag), 'topics': ','.join(topics), 'publish_clock': True,
                             'wait_for_subscribers': 1, 'wait_for_topics': POSE,
                             'delay_s': 1.0}
            with NodeProcess('replay', params=replay_params) as replay:
                code = replay.wait(120.0)
            # The worker may still be on the last scans: wait until the poses stop coming.
            last = [-1]

            def settled():
                n = len(probe.messages(POSE))
                done, last[0] = n == last[0], n
                return done
            probe.wait_for(settled, 20.0, poll=1.0)
            if extra_wait is not None:
                probe.wait_for(lambda: extra_wait(probe), 20.0)
            assert pose.alive(), pose.output
    assert code == 0, replay.output
    poses = [conv.msg_to_pose(m) for m in probe.messages(POSE)]
    return [(s, x, y, yaw) for x, y, yaw, s in poses], probe, pose.output


def errors(poses, truth):
    """[(position error m, |heading error| deg)] of each pose against the truth at its stamp."""
    out = []
    for stamp, x, y, yaw in poses:
        tx, ty, tyaw = truth[stamp]
        out.append((math.hypot(x - tx, y - ty),
                    abs(math.degrees(math.remainder(yaw - tyaw, 2 * math.pi)))))
    return out


def start_params(map_file, world):
    """The pose node on ``map_file``, started at env1's start (the base's pose)."""
    x, y, yaw = world.spawn_pose('start')
    return {'map_file': str(map_file), 'use_initial_pose': True, 'initial_x': x,
            'initial_y': y, 'initial_yaw': yaw}


YAW90 = math.pi / 2
CASES = {
    # urg_node's frame, straight under base_link, turned +90 deg (a side-facing LiDAR).
    'laser_yaw90': (Mount(0.10, 0.0, YAW90), 'laser',
                    [('base_link', 'laser', (0.10, 0.0, 0.20), (0.0, 0.0, YAW90))]),
    # A URDF's chain base_link -> lidar_mount -> lidar_link, the LiDAR hung upside down
    # (roll pi) and turned +90 deg on its mount: in the plane at yaw -90 deg, mirrored; a
    # 360 deg LiDAR whose driver counts its beams clockwise (negative increment).
    'chain_upside_down_360': (
        Mount(0.15, -0.05, -YAW90, upside_down=True, angle_min=math.pi,
              increment=-math.radians(0.25), beams=1440),
        'lidar_link',
        [('base_link', 'lidar_mount', (0.15, 0.0, 0.30), (math.pi, 0.0, 0.0)),
         ('lidar_mount', 'lidar_link', (0.0, 0.05, 0.0), (0.0, 0.0, YAW90))]),
    # TurtleBot3's base_footprint -> base_link and base_footprint -> base_scan at 180 deg:
    # base_scan hangs beside base_link, not under it.
    'footprint_base_scan_180': (
        Mount(-0.05, 0.0, math.pi), 'base_scan',
        [('base_footprint', 'base_link', (0.0, 0.0, 0.01), (0.0, 0.0, 0.0)),
         ('base_footprint', 'base_scan', (-0.05, 0.0, 0.18), (0.0, 0.0, math.pi))]),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_mount_from_the_bags_tf_static(tmp_path, env1, env1_map, case):
    """The LiDAR's mount comes from the bag's /tf_static: the heading is the car's (within
    3 deg, 0.1 m), whatever the yaw, the chain, an upside-down mount, a negative increment,
    a 360 deg scan, and beams without an echo coded as inf, NaN, 0 or past range_max.

    Before issue 21, pose ignored /tf_static: ``laser_yaw90`` came out 90 deg off.
    """
    mount, frame, edges = CASES[case]
    bag, truth = mount_bag(tmp_path / 'bag', env1, mount, frame, edges)
    poses, probe, output = replay_through_pose(bag, start_params(env1_map, env1),
                                               ['/scan', '/tf_static'])
    errs = errors(poses, truth)
    assert len(errs) >= 40, output
    heading = np.median([a for _, a in errs])
    position = np.median([e for e, _ in errs])
    print(f'{case}: {len(errs)} poses, median heading error {heading:.2f} deg, '
          f'position {position:.3f} m (max {max(a for _, a in errs):.2f} deg)')
    assert max(a for _, a in errs[5:]) < 3.0, (heading, output)
    assert max(e for e, _ in errs[5:]) < 0.1, (position, output)
    values, _ = status(probe)
    assert f'base_link -> {frame} from TF' in values.get('lidar_mount', ''), values
    assert 'no transform' not in output


def test_no_tf_falls_back_to_the_parameters_with_a_warn(tmp_path, env1, env1_map):
    """A bag without /tf_static: one WARN names the scan's frame, the parameters give the mount
    (here right: +90 deg), and pose publishes base_link -> that frame on /tf_static itself.

    Before issue 21 there was no WARN, and pose published base_link -> laser whatever frame
    the scans named.
    """
    mount = Mount(0.0, 0.0, YAW90)
    bag, truth = mount_bag(tmp_path / 'bag', env1, mount, 'lidar_link', [])
    params = dict(start_params(env1_map, env1), lidar_yaw_rad=YAW90)

    def fallback_published(probe):
        return any('lidar_link' in [t.child_frame_id for t in m.transforms]
                   for m in probe.messages('/tf_static'))
    poses, probe, output = replay_through_pose(bag, params, ['/scan'],
                                               extra_wait=fallback_published)
    warns = [ln for ln in output.splitlines() if 'no transform base_link -> lidar_link' in ln]
    assert len(warns) == 1 and 'WARN' in warns[0], output
    errs = errors(poses, truth)
    assert len(errs) >= 40 and max(a for _, a in errs[5:]) < 3.0, output
    mine = [t for m in probe.messages('/tf_static') for t in m.transforms
            if t.child_frame_id == 'lidar_link']
    assert mine and mine[-1].header.frame_id == 'base_link'
    r = mine[-1].transform.rotation
    assert math.isclose(2 * math.atan2(r.z, r.w), YAW90, abs_tol=1e-9)
    values, _ = status(probe)
    assert 'base_link -> lidar_link from the parameters' in values.get('lidar_mount', '')

"""Pose node contract: simulated scans at known poses -> /localization/pose within 0.1 m.

The node reads only map files: the simulator world is given as `monet-ros export-map` writes
it (a nav2 map_server YAML + PGM), the initial pose as parameters or /initialpose.
"""
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
import numpy as np
import pytest
from ros_harness import diagnostic, diagnostic_count, diagnostic_value, NodeProcess, Probe
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

from monet_ros.navigation.localisation import box_world_grid, box_world_scan
from monet_ros.navigation.map_files import save_map_server_map, save_occupancy_map
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim.lidar import Lidar
from monet_ros.sim.world import load_world

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

POSE = '/localization/pose'


def _status(probe):
    s = diagnostic(probe, 'pose')
    return ({}, '') if s is None else (s.values, s.message)


def _scan_msg(lidar, pose, stamp_ns):
    s = lidar.scan(pose)
    return conv.scan_to_msg(s.ranges, angle_min=s.angle_min, angle_increment=s.angle_increment,
                            range_min=s.range_min, range_max=s.range_max, stamp_ns=stamp_ns)


def _drive(probe, pub, lidar, poses, period_s=0.05, lockstep=True):
    """Publish one scan per pose, stamped now; return {stamp_ns: true pose}.

    In lock-step the next scan waits for the pose of the previous one (up to 5 s), so a busy
    machine slows the test down instead of making the node drop scans (it keeps the newest).
    """
    truth = {}
    for pose in poses:
        stamp = probe.node.get_clock().now().nanoseconds
        truth[stamp] = pose
        pub.publish(_scan_msg(lidar, pose, stamp))
        if lockstep:
            probe.wait_for(lambda: any(conv.stamp_to_ns(m.header.stamp) == stamp
                                       for m in probe.messages(POSE)), 5.0, poll=0.005)
        time.sleep(period_s)
    return truth


def _errors(probe, truth):
    out = []
    for m in probe.messages(POSE):
        x, y, yaw, stamp = conv.msg_to_pose(m)
        assert m.header.frame_id == 'map'
        assert stamp in truth, 'pose stamp must be the scan stamp'
        tx, ty, tyaw = truth[stamp]
        out.append((math.hypot(x - tx, y - ty), abs(math.remainder(yaw - tyaw, 2 * math.pi))))
    return out


def _wait_subscribed(probe, pub, timeout=20.0):
    return probe.wait_for(lambda: pub.get_subscription_count() > 0, timeout)


@pytest.fixture(scope='module')
def env1_map(tmp_path_factory):
    """env1 with the boxes of seed 0 as `monet-ros export-map env1` writes it (map_server)."""
    grid = load_world('env1', seed=0).occupancy_grid(0.05)
    return save_map_server_map(tmp_path_factory.mktemp('maps') / 'env1.yaml', grid.data,
                               resolution=grid.resolution, origin=(grid.origin_x, grid.origin_y))


def start_params(map_file, pose):
    """The pose node's parameters for ``map_file``, starting at ``pose`` (x, y, yaw)."""
    x, y, yaw = (float(v) for v in pose)
    return {'map_file': str(map_file), 'use_initial_pose': True, 'initial_x': x,
            'initial_y': y, 'initial_yaw': yaw}


def test_spawn_track_within_10cm(env1_map):
    """From the world's spawn, scans along a path give poses within 0.1 m, stamped as the scans."""
    world = load_world('env1', seed=0)
    lidar = Lidar(world)
    x0, y0, _ = world.spawn_pose('start')
    poses = [(x0 + 0.04 * k, y0 + 0.005 * k, 0.01 * k) for k in range(25)]
    with Probe('pose_probe') as probe:
        probe.subscribe(PoseStamped, POSE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        pub = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        params = start_params(env1_map, world.spawn_pose('start'))
        with NodeProcess('pose', params=params) as node:
            assert _wait_subscribed(probe, pub), node.output
            truth = _drive(probe, pub, lidar, poses)
            probe.wait_for(lambda: len(probe.messages(POSE)) >= 20, 20.0)
            probe.wait_for(lambda: 'quality' in _status(probe)[0], 10.0)
            assert node.alive(), node.output
    errors = _errors(probe, truth)
    assert len(errors) >= 20, node.output
    assert max(e for e, _ in errors) < 0.1
    assert max(a for _, a in errors) < math.radians(3)
    values, _ = _status(probe)
    assert float(values['quality']) > 0.5 and values['state'] == 'localising'


def test_map_file_initialpose_and_bad_input(tmp_path):
    """A map file and /initialpose; bad and stale scans give diagnostics, the node stays up."""
    world = load_world('env1', seed=0)
    grid = world.occupancy_grid(0.05)
    map_yaml = save_occupancy_map(tmp_path / 'env1.yaml', grid.data, resolution=grid.resolution,
                                  origin=(grid.origin_x, grid.origin_y))
    lidar = Lidar(world)
    true_pose = (35.0, 8.0, 0.0)
    with Probe('pose_probe') as probe:
        probe.subscribe(PoseStamped, POSE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        pub = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        init = probe.publisher(PoseWithCovarianceStamped, '/initialpose', qos.COMMAND)
        with NodeProcess('pose', params={'map_file': str(map_yaml)}) as node:
            assert _wait_subscribed(probe, pub), node.output
            # No initial pose yet: nothing is published.
            # Scans are best effort: on a loaded machine a few may be lost, so keep sending one
            # every 0.2 s until the node reports its state (or 30 s pass). Each is kept in
            # `sent`: the node keeps the newest scan, and one still in flight when the initial
            # pose comes may be localised then, a pose stamped as that scan.
            sent = {}

            def waiting():
                sent.update(_drive(probe, pub, lidar, [true_pose], period_s=0.2, lockstep=False))
                return _status(probe)[0].get('state') == 'waiting for /initialpose'
            assert probe.wait_for(waiting, 30.0), node.output
            assert probe.messages(POSE) == []
            # Malformed and stale scans.
            bad = _scan_msg(lidar, true_pose, probe.node.get_clock().now().nanoseconds)
            bad.angle_increment = float('nan')
            stale = _scan_msg(lidar, true_pose,
                              probe.node.get_clock().now().nanoseconds - 30 * 10**9)
            # An estimate 0.25 m and 5 deg off: the correlative search must pull it in. Across
            # the corridor: here the scan sees only its side walls, so x is not observable and
            # an offset along it stayed (in about 1 of 6 noise draws).
            est = PoseWithCovarianceStamped()
            est.header.frame_id = 'map'
            est.pose.pose.position.x, est.pose.pose.position.y = 35.05, 7.75
            est.pose.pose.orientation.z = math.sin(math.radians(5) / 2)
            est.pose.pose.orientation.w = math.cos(math.radians(5) / 2)
            assert probe.wait_for(lambda: init.get_subscription_count() > 0, 10.0)
            init.publish(est)
            # Each taken in turn, as /diagnostics counts it (fixed sleeps were the wait before).
            probe.wait_for(lambda: int(_status(probe)[0].get('initial_poses', 0)) >= 1, 20.0)
            # Scans are best effort: one bad or stale scan may be lost on a loaded machine (the
            # KeyError this test once gave), so each is sent again every 0.5 s until counted.

            def counted(msg, key, restamp=False):
                def sent_and_counted():
                    if diagnostic_count(probe, 'pose', key) >= 1:
                        return True
                    if restamp:   # a resent bad scan stamped now, else it is only stale
                        msg.header.stamp = conv.ns_to_stamp(
                            probe.node.get_clock().now().nanoseconds)
                    pub.publish(msg)
                    return False
                return probe.wait_for(sent_and_counted, 30.0, poll=0.5)
            assert counted(bad, 'bad_scans', restamp=True), node.output
            assert counted(stale, 'stale_scans'), node.output
            truth = _drive(probe, pub, lidar, [true_pose] * 10)
            probe.wait_for(lambda: len(probe.messages(POSE)) >= 8, 20.0)
            probe.wait_for(lambda: int(_status(probe)[0].get('stale_scans', 0)) >= 1, 10.0)
            # The status read below is one sent after every pose came (it counts them all).
            n = len(probe.messages(POSE))
            probe.wait_for(lambda: int(_status(probe)[0].get('poses', 0)) >= n, 20.0)
            # The search count is reported with the status after the search, not with each one.
            probe.wait_for(lambda: int(_status(probe)[0].get('searches', 0)) >= 1, 20.0)
            assert node.alive(), node.output
    errors = _errors(probe, {**sent, **truth})
    assert len([m for m in probe.messages(POSE) if conv.stamp_to_ns(m.header.stamp) in truth]) >= 8
    assert max(e for e, _ in errors[-5:]) < 0.1
    values, _ = _status(probe)
    assert int(values['bad_scans']) >= 1 and int(values['stale_scans']) >= 1
    assert int(values['initial_poses']) == 1
    # The newest status that reports the search count (not every status carries it).
    assert int(diagnostic_value(probe, 'pose', 'searches', 0)) >= 1


def test_commands_give_the_motion_hint_along_a_featureless_corridor(tmp_path):
    """The car stands in a long corridor whose 4 m scans show only the two side walls, while
    full-throttle commands arrive: the commands are the motion hint, so the estimate moves on
    along the corridor (nothing in the scan contradicts it). Once the bridge reports the board
    disarmed the commands drive nothing and the estimate stops.
    """
    walls = [(-0.2, -0.2, 80.2, 0.0), (-0.2, 2.4, 80.2, 2.6), (-0.2, -0.2, 0.0, 2.6),
             (80.0, -0.2, 80.2, 2.6)]
    grid, origin = box_world_grid(walls, (-1.0, -1.0, 81.0, 3.6), 0.05)
    map_yaml = save_occupancy_map(tmp_path / 'corridor.yaml', grid, resolution=0.05,
                                  origin=origin)
    angles = np.deg2rad(-135.0) + np.arange(541) * np.deg2rad(0.5)
    true_pose = (40.0, 1.2, 0.0)
    ranges = box_world_scan(walls, true_pose, angles, 4.0)

    def scan_msg(stamp_ns):
        return conv.scan_to_msg(ranges, angle_min=float(angles[0]),
                                angle_increment=float(angles[1] - angles[0]), range_min=0.05,
                                range_max=4.0, stamp_ns=stamp_ns)

    def drive(n):
        """Send n (full-throttle command, scan) pairs in lock-step; return the poses' x."""
        xs = []
        for _ in range(n):
            now = probe.node.get_clock().now().nanoseconds
            command.publish(conv.command_to_msg(0.0, 1.0, stamp_ns=now))
            stamp = probe.node.get_clock().now().nanoseconds
            scans.publish(scan_msg(stamp))
            probe.wait_for(lambda: any(conv.stamp_to_ns(m.header.stamp) == stamp
                                       for m in probe.messages(POSE)), 5.0, poll=0.005)
            xs += [conv.msg_to_pose(m)[0] for m in probe.messages(POSE)
                   if conv.stamp_to_ns(m.header.stamp) == stamp]
            time.sleep(0.03)
        return xs

    params = dict(start_params(map_yaml, true_pose), motion_command_topic='monet/command')
    with Probe('pose_probe') as probe:
        probe.subscribe(PoseStamped, POSE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        scans = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        command = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        mode = probe.publisher(String, '/vehicle/mode', qos.LATCHED)
        with NodeProcess('pose', params=params) as node:
            assert _wait_subscribed(probe, scans), node.output
            assert _wait_subscribed(probe, command), node.output
            assert _wait_subscribed(probe, mode), node.output
            driven = drive(25)
            mode.publish(String(data='disarmed'))
            probe.wait_for(lambda: _status(probe)[0].get('vehicle_mode') == 'disarmed', 10.0)
            drive(10)
            # The modelled speed decays with the drive's 0.3 s lag: after 2 s more it is below
            # 0.2% of what it was, whatever pace a loaded host gave the scans above, and the
            # first scan after the wait takes the rest of the decay in one step.
            time.sleep(2.0)
            stopped = drive(15)   # the car stands
            probe.wait_for(lambda: int(_status(probe)[0].get('motion_commands', 0)) >= 40,
                           10.0)
            assert node.alive(), node.output
    assert len(driven) >= 20 and len(stopped) >= 10, node.output
    assert driven[-1] - driven[0] > 0.3           # the commands moved the estimate on
    assert max(stopped) - min(stopped) < 0.05     # disarmed: the commands move nothing
    values, _ = _status(probe)
    assert values['motion'] == 'commands on /monet/command'
    assert int(values['motion_commands']) >= 40


def test_missing_map_file_is_one_line(tmp_path):
    """A missing map file fails at start-up with one line naming it."""
    missing = tmp_path / 'nomap.yaml'
    with NodeProcess('pose', params={'map_file': str(missing)}) as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(missing) in lines[0]


def test_empty_map_file_is_one_line():
    """Without a map file the node does not start: one line says what to give and how."""
    with NodeProcess('pose') as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1, node.output
    assert 'pose: map_file is empty' in lines[0]
    assert 'monet-ros export-map WORLD --out DIR' in lines[0] and 'both files' in lines[0]


def _level(probe):
    """The newest /diagnostics level and message of the pose node (None before one)."""
    s = diagnostic(probe, 'pose')
    return (None, '') if s is None else (s.msg.level, s.message)


def test_scans_without_a_valid_beam_give_no_pose_and_an_error(env1_map):
    """All-NaN (or all out-of-range) scans: no pose for any of them, counted, ERROR on
    /diagnostics; the next scan with beams is localised again and clears it.

    Before, each such scan published the dead-reckoned prediction as the pose, with a WARN.
    """
    world = load_world('env1', seed=0)
    lidar = Lidar(world)
    x0, y0, yaw0 = world.spawn_pose('start')
    with Probe('pose_probe_nan') as probe:
        probe.subscribe(PoseStamped, POSE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        pub = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        with NodeProcess('pose', params=start_params(env1_map, (x0, y0, yaw0))) as node:
            assert _wait_subscribed(probe, pub), node.output
            before = _drive(probe, pub, lidar, [(x0, y0, yaw0)] * 5)
            assert probe.wait_for(lambda: len(probe.messages(POSE)) >= 3, 20.0), node.output
            empty = set()

            def blinded():
                stamp = probe.node.get_clock().now().nanoseconds
                msg = _scan_msg(lidar, (x0, y0, yaw0), stamp)
                n = len(msg.ranges)
                # NaN, or every return past range_max: no valid beam either way.
                msg.ranges = [math.nan] * n if len(empty) % 2 else [msg.range_max + 1.0] * n
                empty.add(stamp)
                pub.publish(msg)
                time.sleep(0.05)
                level, text = _level(probe)
                return level == DiagnosticStatus.ERROR and 'without a valid beam' in text
            assert probe.wait_for(blinded, 30.0, poll=0.0), (_status(probe), node.output)
            counted = int(_status(probe)[0].get('empty_scans', 0))
            after = _drive(probe, pub, lidar, [(x0, y0, yaw0)] * 5)
            assert probe.wait_for(lambda: _level(probe)[0] == DiagnosticStatus.OK, 20.0), \
                (_level(probe), node.output)
            assert node.alive(), node.output
    stamps = {conv.stamp_to_ns(m.header.stamp) for m in probe.messages(POSE)}
    assert not stamps & empty, 'a pose was published for a scan without a valid beam'
    assert counted >= 1 and stamps & set(after) and stamps & set(before)

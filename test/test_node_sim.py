"""Sim node contract: sensors at the true pose, driving, command timeouts, bridge-in-the-loop."""
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, NodeProcess, Probe
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Bool

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim.lidar import Lidar
from monet_ros.sim.world import load_world

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

TRUTH, LOC, SCAN, IMAGE = '/sim/ground_truth_pose', '/localization/pose', '/scan', \
    '/camera/image_raw'
START = (3.0, 1.0, 0.0)            # env1 spawn 'start'


def _status(probe):
    s = diagnostic(probe, 'sim')
    return {} if s is None else s.values


# Best effort as the sim offers, but deep: a probe slowed by a busy machine must not drop.
DEEP = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)


def _subscribe(probe):
    probe.subscribe(PoseStamped, TRUTH, DEEP)
    probe.subscribe(PoseStamped, LOC, DEEP)
    probe.subscribe(LaserScan, SCAN, DEEP)
    probe.subscribe(Image, IMAGE, DEEP)
    probe.subscribe(Bool, '/sim/collision', qos.LATCHED)
    probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)


def _x(probe):
    msgs = probe.messages(TRUTH)
    return conv.msg_to_pose(msgs[-1])[0] if msgs else None


def _drive(probe, pub, steering, throttle, seconds, period=0.05):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pub.publish(conv.command_to_msg(steering, throttle,
                                        stamp_ns=probe.node.get_clock().now().nanoseconds))
        time.sleep(period)


def test_sensors_match_the_true_pose_and_the_car_follows_commands():
    """Scans are the LiDAR at the published pose; images mono8 640x480; commands move the car."""
    world = load_world('env1', seed=0)
    with Probe('sim_probe') as probe:
        _subscribe(probe)
        cmd = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        with NodeProcess('sim', params={'publish_localization': True}) as node:
            assert probe.wait_for(lambda: len(probe.messages(IMAGE)) >= 3
                                  and len(probe.messages(SCAN)) >= 10, 30.0), node.output
            assert probe.wait_for(lambda: cmd.get_subscription_count() > 0, 10.0)
            still = _x(probe)
            _drive(probe, cmd, 0.0, 0.6, 1.5)
            moved = _x(probe)
            # No commands: neutral after the 0.25 s timeout; the drive's 0.3 s lag then stops it.
            time.sleep(2.0)
            stopped_a = _x(probe)
            time.sleep(0.5)
            stopped_b = _x(probe)
            probe.wait_for(lambda: 'commands' in _status(probe), 5.0)
            assert node.alive(), node.output
    # Parked at the spawn until commanded, then forward along +x, then stopped.
    assert abs(still - START[0]) < 1e-6
    assert moved > still + 0.4
    assert abs(stopped_b - stopped_a) < 0.01
    truth = {conv.stamp_to_ns(m.header.stamp): conv.msg_to_pose(m) for m in probe.messages(TRUTH)}
    # Every scan and frame has a pose with its exact stamp (best effort may lose a few).
    scans = probe.messages(SCAN)
    images = probe.messages(IMAGE)
    assert sum(conv.stamp_to_ns(s.header.stamp) in truth for s in scans) >= 0.9 * len(scans)
    assert sum(conv.stamp_to_ns(i.header.stamp) in truth for i in images) >= 0.8 * len(images)
    scans = [s for s in scans if conv.stamp_to_ns(s.header.stamp) in truth]
    # Known answer: a scan equals the noise-free LiDAR at its pose within the noise.
    lidar = Lidar(world)
    ranges, geom, stamp = conv.msg_to_scan(scans[len(scans) // 2])
    x, y, yaw, _ = truth[stamp]
    expected = lidar.true_ranges((x, y, yaw))
    finite = np.isfinite(expected) & np.isfinite(ranges)
    assert finite.sum() > 900 and np.median(np.abs(ranges[finite] - expected[finite])) < 0.02
    assert len(ranges) == 1081 and scans[0].header.frame_id == 'laser'
    img = images[-1]
    assert (img.encoding, img.height, img.width) == ('mono8', 480, 640)
    assert conv.image_to_numpy(img).std() > 5        # a rendered corridor, not a blank frame
    assert probe.messages(LOC), '/localization/pose is published when asked'
    assert probe.messages('/sim/collision')[-1].data is False
    # 40 Hz scans, from the stamps (exact multiples of the physics step).
    scan_stamps = sorted(conv.stamp_to_ns(s.header.stamp) for s in scans)
    assert np.median(np.diff(scan_stamps)) == 25_000_000


def test_trace_file_records_every_frame_due_and_published(tmp_path):
    """trace_file: each camera frame due (its stamp) and each published one, at 30 Hz stamps."""
    trace = tmp_path / 'sim.trace'
    with Probe('sim_probe_trace') as probe:
        _subscribe(probe)
        with NodeProcess('sim', params={'camera_rate_hz': 30.0,
                                        'trace_file': str(trace)}) as node:
            assert probe.wait_for(lambda: len(probe.messages(IMAGE)) >= 10, 30.0), node.output
            assert node.stop() == 0
    events = {}
    for line in trace.read_text().splitlines():
        kind, stamp, t = line.split()
        events.setdefault(kind, {})[int(stamp)] = int(t)
    received = {conv.stamp_to_ns(m.header.stamp) for m in probe.messages(IMAGE)}
    assert received <= set(events['publish']) <= set(events['due'])
    assert all(events['publish'][s] >= events['due'][s] for s in events['publish'])
    # Due every 4 physics steps of 1/120 s: 1/30 s apart by stamp.
    due = sorted(events['due'])
    assert np.median(np.diff(due)) == pytest.approx(1e9 / 30, abs=1)


def test_invalid_and_stale_commands_drive_neutral():
    """NaN or out-of-range commands and old stamps are counted; the car does not move."""
    with Probe('sim_probe') as probe:
        _subscribe(probe)
        cmd = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        with NodeProcess('sim', params={'publish_camera': False}) as node:
            assert probe.wait_for(lambda: cmd.get_subscription_count() > 0
                                  and probe.messages(TRUTH), 30.0), node.output
            _drive(probe, cmd, math.nan, 0.5, 0.5)
            _drive(probe, cmd, 0.0, 1.5, 0.5)
            old = probe.node.get_clock().now().nanoseconds - 5 * 10**9
            for _ in range(10):
                cmd.publish(conv.command_to_msg(0.0, 0.8, stamp_ns=old))
                time.sleep(0.05)
            assert probe.wait_for(lambda: {'invalid_commands', 'stale_commands'}
                                  <= set(_status(probe)), 10.0), node.output
            assert abs(_x(probe) - START[0]) < 1e-6
            assert node.alive()


def test_collision_is_published_latched():
    """Driving into the wall ahead of a spawn ends in /sim/collision true."""
    # env1 'west' (1, 12) faces -y along the west corridor; steer hard left into the wall.
    with Probe('sim_probe') as probe:
        _subscribe(probe)
        cmd = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        params = {'spawn': 'west', 'publish_camera': False}
        with NodeProcess('sim', params=params) as node:
            assert probe.wait_for(lambda: cmd.get_subscription_count() > 0, 30.0), node.output
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline and not any(
                    m.data for m in probe.messages('/sim/collision')):
                _drive(probe, cmd, 1.0, 1.0, 0.2)
            assert any(m.data for m in probe.messages('/sim/collision')), node.output
            assert node.alive()


def test_the_lidar_mount_is_latched_on_tf_static():
    """base_link -> laser, the simulated LiDAR's mount, as robot_state_publisher latches it."""
    from tf2_msgs.msg import TFMessage
    with Probe('sim_tf_probe') as probe:
        probe.subscribe(TFMessage, '/tf_static', qos.TF_STATIC)
        with NodeProcess('sim', params={'publish_camera': False}) as node:
            assert probe.wait_for(lambda: probe.messages('/tf_static'), 30.0), node.output
    (t,), = [m.transforms for m in probe.messages('/tf_static')][:1]
    assert (t.header.frame_id, t.child_frame_id) == ('base_link', 'laser')
    tr, r = t.transform.translation, t.transform.rotation
    assert (tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w) == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_bad_world_and_spawn_are_one_line():
    """An unknown world or spawn fails at start-up with one line."""
    with NodeProcess('sim', params={'world': 'atlantis'}) as node:
        assert node.wait(20.0) == 1
    assert 'atlantis' in node.output and 'Traceback' not in node.output
    with NodeProcess('sim', params={'spawn': 'nowhere'}) as node:
        assert node.wait(20.0) == 1
    assert 'nowhere' in node.output and 'Traceback' not in node.output


def test_bridge_in_the_loop(tmp_path):
    """sim hosts a virtual Arduino; serial_bridge drives it from /monet/command; the car moves."""
    port_file = tmp_path / 'port'
    with Probe('sim_probe') as probe:
        _subscribe(probe)
        cmd = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        params = {'bridge': True, 'port_file': str(port_file), 'publish_camera': False}
        with NodeProcess('sim', params=params) as sim:
            assert probe.wait_for(port_file.exists, 20.0), sim.output
            port = port_file.read_text().strip()
            assert probe.wait_for(lambda: probe.messages(TRUTH), 20.0)
            with NodeProcess('serial_bridge', params={'port': port, 'arm_on_start': True}) \
                    as bridge:
                assert probe.wait_for(lambda: cmd.get_subscription_count() > 0, 20.0), \
                    bridge.output
                still = _x(probe)
                # One sim on this domain (a fresh-clone run read x 4.26 m here, not the spawn's
                # 3.0, before any command: who else published the pose, should it happen again).
                others = [f'{i.node_namespace}/{i.node_name}'
                          for i in probe.node.get_publishers_info_by_topic(TRUTH)]
                early = [round(conv.msg_to_pose(m)[0], 3) for m in probe.messages(TRUTH)[:5]]
                deadline = time.monotonic() + 15.0
                while time.monotonic() < deadline and _x(probe) < still + 0.3:
                    _drive(probe, cmd, 0.0, 0.6, 0.3)
                moved = _x(probe)
                assert bridge.alive() and sim.alive(), bridge.output + sim.output
        assert not port_file.exists()        # removed on shutdown: no stale pty path
    assert abs(still - START[0]) < 1e-6, (still, early, others)
    assert moved > still + 0.3

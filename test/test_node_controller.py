"""Controller node contract: pose, odometry, scan and route/path -> controller/command.

The node's command equals the core's (control.controller.Controller) on the same inputs, is
stamped with the scan's stamp, and is withheld (or, with stop_when_stale, a stop) when the
route, the pose or the scan are missing or stale; /diagnostics counts each case.
"""
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from ros_harness import diagnostic, NodeProcess, Probe
from sensor_msgs.msg import LaserScan

from monet_ros.control.controller import Controller
from monet_ros.navigation.localisation import box_world_scan
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.topology_map import route_to_path_msg

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

COMMAND = '/controller/command'
ANGLES = np.deg2rad(-135.0) + np.arange(1081) * np.deg2rad(0.25)
# A 2.4 m corridor along x, the route on its centre line, a box on it, right of centre.
WALLS = [(-5.0, -0.2, 40.0, 0.0), (-5.0, 2.4, 40.0, 2.6), (6.0, 0.7, 6.5, 1.3)]
ROUTE = np.array([(0.0, 1.2), (10.0, 1.2), (30.0, 1.2)])
POSE = (2.0, 0.9, 0.0)          # 0.3 m right of the route, 3.6 m before the box


def _status(probe):
    s = diagnostic(probe, 'controller')
    return ({}, '') if s is None else (s.values, s.message)


def _scan_msg(stamp_ns, pose=POSE):
    ranges = box_world_scan(WALLS, np.asarray(pose, dtype=float), ANGLES, 20.0)
    return conv.scan_to_msg(ranges.astype(np.float32), angle_min=float(ANGLES[0]),
                            angle_increment=float(ANGLES[1] - ANGLES[0]), range_min=0.02,
                            range_max=20.0, stamp_ns=stamp_ns)


def _odometry_msg(stamp_ns, speed):
    msg = Odometry(child_frame_id='base_link')
    msg.header.stamp = conv.ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'map'
    msg.twist.twist.linear.x = float(speed)
    return msg


class Inputs:
    """The probe's publishers of the node's four inputs."""

    def __init__(self, probe):
        self.probe = probe
        probe.subscribe(TwistStamped, COMMAND, qos.COMMAND)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        self.path = probe.publisher(Path, '/route/path', qos.LATCHED)
        self.pose = probe.publisher(PoseStamped, '/localization/pose', qos.SENSOR)
        self.odometry = probe.publisher(Odometry, '/localization/odometry', qos.SENSOR)
        self.scan = probe.publisher(LaserScan, '/scan', qos.SENSOR)

    def now(self):
        return self.probe.node.get_clock().now().nanoseconds

    def subscribed(self, timeout=20.0):
        pubs = (self.pose, self.odometry, self.scan, self.path)
        return self.probe.wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs),
                                   timeout)

    def command_for(self, *, pose_age_s=0.0, speed=1.0, timeout=15.0):
        """Publish pose, odometry, then a scan (re-sent until answered); the command or None."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            stamp = self.now()
            self.pose.publish(conv.pose_to_msg(*POSE, stamp_ns=stamp - int(pose_age_s * 1e9)))
            self.odometry.publish(_odometry_msg(stamp, speed))
            time.sleep(0.05)     # pose and odometry first (best effort, so no ordering)
            self.scan.publish(_scan_msg(stamp))
            if self.probe.wait_for(lambda: any(conv.stamp_to_ns(m.header.stamp) == stamp
                                               for m in self.probe.messages(COMMAND)), 1.0):
                return next(m for m in self.probe.messages(COMMAND)
                            if conv.stamp_to_ns(m.header.stamp) == stamp), stamp
        return None, None


def test_command_is_the_cores_and_carries_the_scan_stamp():
    """A fresh pose, speed, scan and route: the core's command, stamped with the scan."""
    with Probe('controller_probe') as probe:
        io = Inputs(probe)
        # Latched: published before the node exists, the node still gets the route.
        io.path.publish(route_to_path_msg(ROUTE, stamp_ns=io.now(), frame_id='map'))
        with NodeProcess('controller') as node:
            assert io.subscribed(), node.output
            msg, stamp = io.command_for(speed=0.8)
            assert msg is not None, node.output
            steering, throttle, msg_stamp = conv.msg_to_command(msg)
            assert msg_stamp == stamp and msg.header.frame_id == 'base_link'
            core = Controller()
            scan = _scan_msg(stamp)
            ranges = np.array(scan.ranges, dtype=np.float64)
            expected = core.act(POSE, 0.8, ROUTE, ranges, ANGLES)
            assert (steering, throttle) == pytest.approx(expected, abs=1e-6)
            # A box ahead, right of the route: the car steers left round it, at avoid speed.
            assert steering > 0.0 and core.status.blocked
            assert throttle == pytest.approx(0.65 / 1.5)
            assert probe.wait_for(lambda: int(_status(probe)[0].get('commands', 0)) > 0
                                  and int(_status(probe)[0].get('avoiding', 0)) > 0, 10.0)
            assert node.alive()


def test_no_route_and_a_stale_pose_give_no_command_or_a_stop():
    """Without a route, or with a pose 2 s older than the scan: nothing, or a stop if asked."""
    with Probe('controller_probe') as probe:
        io = Inputs(probe)
        with NodeProcess('controller') as node:
            assert probe.wait_for(
                lambda: all(p.get_subscription_count() > 0
                            for p in (io.pose, io.odometry, io.scan)), 20.0), node.output
            for _ in range(10):
                stamp = io.now()
                io.pose.publish(conv.pose_to_msg(*POSE, stamp_ns=stamp))
                io.scan.publish(_scan_msg(stamp))
                time.sleep(0.1)
            assert probe.wait_for(lambda: int(_status(probe)[0].get('no_route', 0)) > 0,
                                  10.0), node.output
            io.path.publish(route_to_path_msg(ROUTE, stamp_ns=io.now(), frame_id='map'))
            assert io.command_for()[0] is not None, node.output     # fresh: a command
            count = len(probe.messages(COMMAND))
            for _ in range(10):
                stamp = io.now()
                io.pose.publish(conv.pose_to_msg(*POSE, stamp_ns=stamp - 2 * 10**9))
                io.scan.publish(_scan_msg(stamp))
                time.sleep(0.1)
            assert probe.wait_for(lambda: int(_status(probe)[0].get('stale_poses', 0)) > 0,
                                  10.0), node.output
            time.sleep(0.5)
            assert len(probe.messages(COMMAND)) == count
            assert 'pose is' in _status(probe)[1]
            assert node.alive()

    with Probe('controller_probe') as probe:
        io = Inputs(probe)
        io.path.publish(route_to_path_msg(ROUTE, stamp_ns=io.now(), frame_id='map'))
        with NodeProcess('controller', params={'stop_when_stale': True}) as node:
            assert io.subscribed(), node.output
            msg, stamp = io.command_for(pose_age_s=2.0)
            assert msg is not None, node.output
            assert conv.msg_to_command(msg) == (0.0, 0.0, stamp)
            assert probe.wait_for(lambda: int(_status(probe)[0].get('stops_published', 0)) > 0,
                                  10.0)


def test_a_stale_scan_and_a_route_in_another_frame_are_refused():
    """A scan 5 s old gives nothing; a route in frame odom is ignored with a diagnostic."""
    with Probe('controller_probe') as probe:
        io = Inputs(probe)
        io.path.publish(route_to_path_msg(ROUTE, stamp_ns=io.now(), frame_id='odom'))
        with NodeProcess('controller') as node:
            assert io.subscribed(), node.output
            for _ in range(10):
                stamp = io.now()
                io.pose.publish(conv.pose_to_msg(*POSE, stamp_ns=stamp))
                io.scan.publish(_scan_msg(stamp))
                old = stamp - 5 * 10**9
                io.scan.publish(_scan_msg(old))
                time.sleep(0.1)
            assert probe.wait_for(
                lambda: {'bad_routes', 'no_route', 'stale_scans'} <= {
                    k for k, v in _status(probe)[0].items()
                    if not k.endswith('_per_s') and v.isdigit() and int(v) > 0}, 10.0), \
                node.output
            assert probe.messages(COMMAND) == []
            assert node.alive()

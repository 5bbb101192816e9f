"""pose's LiDAR mount against a live TF tree (issue 21): its own /tf_static is not the car's.

pose publishes base_link -> the scan's frame from its parameters while no other node places
that frame. It must not hear that message back as the car's transform, and when a
robot_state_publisher comes up later with the real mount, that one wins: the estimate moves
onto it and pose withdraws its own. A LiDAR whose scan plane is tilted is refused, not matched.
"""
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TransformStamped
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, NodeProcess, Probe
from sensor_msgs.msg import LaserScan
from test_pose_tf_bags import env1, env1_map, Mount, quaternion, start_params, status  # noqa
from tf2_msgs.msg import TFMessage

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

POSE = '/localization/pose'
# robot_state_publisher's /tf_static publisher, and tf2's listener.
STATIC_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL,
                        history=HistoryPolicy.KEEP_LAST)
LISTEN_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL,
                        history=HistoryPolicy.KEEP_LAST)


def _scan(world, mount, pose, stamp_ns, rng):
    ranges = mount.scan_ranges(world, pose) + rng.normal(0.0, 0.01, mount.beams)
    ranges = np.where(ranges > 20.0, np.inf, ranges)
    return conv.scan_to_msg(ranges, angle_min=mount.angle_min, angle_increment=mount.increment,
                            range_min=0.02, range_max=60.0, stamp_ns=stamp_ns,
                            frame_id='laser')


def _rsp_message(probe, xyz, rpy):
    t = TransformStamped()
    t.header.stamp = probe.node.get_clock().now().to_msg()
    t.header.frame_id, t.child_frame_id = 'base_link', 'laser'
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = xyz
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = quaternion(*rpy)
    return TFMessage(transforms=[t])


class _Car:
    """Scans of a standing car from ``mount``, one at a time, and the poses pose gives."""

    def __init__(self, probe, world, mount, pose):
        self.probe, self.world, self.mount, self.pose = probe, world, mount, pose
        self.pub = probe.publisher(LaserScan, '/scan', qos.SENSOR)
        self.rng = np.random.default_rng(0)
        self.stamps = set()

    def scan(self, wait_pose=True):
        """Send one scan (stamped now); wait up to 5 s for its pose; return it or None."""
        stamp = self.probe.node.get_clock().now().nanoseconds
        self.stamps.add(stamp)
        self.pub.publish(_scan(self.world, self.mount, self.pose, stamp, self.rng))
        found = []

        def arrived():
            found[:] = [m for m in self.probe.messages(POSE)
                        if conv.stamp_to_ns(m.header.stamp) == stamp]
            return bool(found)
        if wait_pose:
            self.probe.wait_for(arrived, 5.0, poll=0.005)
        else:
            time.sleep(0.05)
        return conv.msg_to_pose(found[0]) if found else None

    def error(self, pose):
        x, y, yaw, _ = pose
        return (math.hypot(x - self.pose[0], y - self.pose[1]),
                abs(math.degrees(math.remainder(yaw - self.pose[2], 2 * math.pi))))


def _probe():
    probe = Probe('pose_tf_live_probe')
    probe.subscribe(PoseStamped, POSE, qos.SENSOR)
    probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
    probe.subscribe(TFMessage, '/tf_static', LISTEN_QOS)
    return probe


def _status_after(probe):
    """The pose node's diagnostics once they count every pose received so far."""
    n = len(probe.messages(POSE))
    probe.wait_for(lambda: int(status(probe)[0].get('poses', 0)) >= n, 10.0)
    return status(probe)[0]


def _own_laser_edges(probe):
    """Per /tf_static message from pose (the one with the camera), its base_link -> laser."""
    out = []
    for m in probe.messages('/tf_static'):
        children = {t.child_frame_id: t for t in m.transforms}
        if 'camera' in children:
            out.append(children.get('laser'))
    return out


def test_own_tf_static_is_not_read_back_and_a_later_rsp_wins(env1, env1_map):  # noqa: F811
    """With no other TF source pose localises with its parameters' mount (0, 0, +90 deg) and
    publishes it as base_link -> laser, scan after scan, without taking that message back as
    the car's (the diagnostics keep saying 'from the parameters'). The LiDAR really sits
    0.15 m ahead: the estimate is off by that much. A robot_state_publisher started later
    with the real mount wins: one WARN, the estimate moves onto it (within 0.05 m), and
    pose's /tf_static no longer holds base_link -> laser.
    """
    true_mount = Mount(0.15, 0.0, math.pi / 2)
    params = dict(start_params(env1_map, env1), lidar_yaw_rad=math.pi / 2, laser_tf_wait_s=0.3)
    with _probe() as probe:
        car = _Car(probe, env1, true_mount, env1.spawn_pose('start'))
        rsp = probe.publisher(TFMessage, '/tf_static', STATIC_QOS)
        with NodeProcess('pose', params=params) as node:
            assert probe.wait_for(lambda: car.pub.get_subscription_count() > 0, 20.0), \
                node.output
            assert probe.wait_for(lambda: car.scan() is not None, 30.0, poll=0.0), node.output
            before = [car.scan() for _ in range(15)]
            mount_before = _status_after(probe).get('lidar_mount', '')
            assert probe.wait_for(lambda: 'laser' in [t.child_frame_id for m in
                                                      probe.messages('/tf_static')
                                                      for t in m.transforms], 10.0)
            rsp.publish(_rsp_message(probe, (0.15, 0.0, 0.2), (0.0, 0.0, math.pi / 2)))

            def switched():
                car.scan()
                return 'from TF' in status(probe)[0].get('lidar_mount', '')
            assert probe.wait_for(switched, 30.0, poll=0.0), (status(probe), node.output)
            after = [car.scan() for _ in range(15)]
            mount_after = _status_after(probe).get('lidar_mount', '')
            probe.wait_for(lambda: _own_laser_edges(probe)[-1] is None, 10.0)
            assert node.alive(), node.output
    before = [car.error(p) for p in before if p is not None]
    after = [car.error(p) for p in after if p is not None]
    assert len(before) >= 10 and len(after) >= 10, node.output
    # The parameters' mount: the LiDAR's pose is right, the base 0.15 m behind it.
    assert all(0.1 < e < 0.2 and a < 2.0 for e, a in before), before
    assert 'base_link -> laser from the parameters' in mount_before, mount_before
    assert all(e < 0.05 and a < 2.0 for e, a in after[3:]), after
    own = _own_laser_edges(probe)
    assert own[0] is None             # at start: the camera only
    assert any(t is not None and t.transform.translation.x == 0.0 for t in own), own
    assert own[-1] is None            # withdrawn once robot_state_publisher places the laser
    lines = node.output.splitlines()
    assert sum('no transform base_link -> laser' in ln for ln in lines) == 1, node.output
    assert sum('now comes from TF' in ln for ln in lines) == 1, node.output
    assert 'base_link -> laser from TF: x 0.150 m' in mount_after, mount_after


def test_tilted_lidar_is_refused(env1, env1_map):  # noqa: F811
    """A LiDAR pitched 30 deg (its plane cuts the floor) is refused: no pose for its scans,
    ERROR on /diagnostics naming the frame. Before issue 21 its scans were matched as level.
    """
    with _probe() as probe:
        car = _Car(probe, env1, Mount(0.0, 0.0, 0.0), env1.spawn_pose('start'))
        rsp = probe.publisher(TFMessage, '/tf_static', STATIC_QOS)
        rsp.publish(_rsp_message(probe, (0.0, 0.0, 0.2), (0.0, math.radians(30), 0.0)))
        with NodeProcess('pose', params=start_params(env1_map, env1)) as node:
            assert probe.wait_for(lambda: car.pub.get_subscription_count() > 0, 20.0), \
                node.output

            def refused():
                car.scan(wait_pose=False)
                s = diagnostic(probe, 'pose')
                return s is not None and s.msg.level == DiagnosticStatus.ERROR \
                    and 'tilted' in s.message
            assert probe.wait_for(refused, 30.0, poll=0.0), (status(probe), node.output)
            for _ in range(5):
                car.scan(wait_pose=False)
            time.sleep(1.0)   # no pose for these either (any would have arrived by now)
            # The refusals counted on /diagnostics (polled: a loaded host reports late).
            probe.wait_for(lambda: int(status(probe)[0].get('tilted_scans', 0)) >= 5, 20.0)
            assert node.alive(), node.output
    assert probe.messages(POSE) == []
    _, message = status(probe)
    assert "LiDAR frame 'laser'" in message and 'tilted 30.0 deg' in message, message
    assert int(status(probe)[0]['tilted_scans']) >= 5

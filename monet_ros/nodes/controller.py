"""Controller node: pose, wheel speed, /scan and the planned route -> controller/command.

Thin glue over control.controller.Controller (docs/control.md): pure pursuit along the route
the topology_map node plans (route/path, nav_msgs/Path, latched) with the corridor rule around
what the scan sees. One command per scan, computed in the scan callback (about a millisecond)
from the newest pose (localization/pose) and speed (localization/odometry, twist.linear.x), and
stamped with the scan's stamp: geometry_msgs/TwistStamped, ``twist.angular.z`` = normalised
steering (+ = left), ``twist.linear.x`` = normalised throttle, as /monet/command.

Nothing is published for a scan whose stamp is further than ``max_scan_age_s`` from the node
clock, while there is no route, no pose, or a pose further than ``max_pose_age_s`` from the
scan, or the car is farther than ``max_route_distance_m`` from the route; with
``stop_when_stale`` such scans give a stop (0, 0) instead. A missing or stale odometry only
shortens the look-ahead (speed 0). /diagnostics counts commands, stale and missing inputs and
obstacle stops. When the node clock jumps back (/clock of a looped replay) the last pose and
speed are dropped, with one WARN line (nodes/clock_jump.py).

Inputs are watched (nodes/input_watch.py): the scan (``scan``) and the pose (``pose``) absent
for 5 s, published as another type, or refused for 5 s (``scan_refused_stale`` /
``_malformed``, ``pose_refused_frame`` / ``_not_finite``) are one ERROR line and an ERROR on
/diagnostics; the route (``route``, latched) is absent only until the first one comes;
odometry (``odometry``, optional) is watched for its type and refusals only.
"""
from dataclasses import dataclass, field
import math
import sys
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import LaserScan

from monet_ros import topics
from monet_ros.control.controller import Controller, ControllerConfig
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

NODE_NAME = 'controller'
POSE_TOPIC = topics.POSE
ODOMETRY_TOPIC = topics.ODOMETRY
SCAN_TOPIC = topics.SCAN
PATH_TOPIC = topics.PATH
COMMAND_TOPIC = topics.CONTROLLER_COMMAND

# Every key is registered at start-up, so /diagnostics shows zeros rather than nothing.
_COUNTERS = ('scans', 'commands', 'stops_published', 'obstacle_stops', 'avoiding',
             'stale_scans', 'bad_scans', 'no_pose', 'stale_poses', 'no_route', 'off_route',
             'stale_odometry', 'routes', 'bad_routes', 'bad_poses', 'controller_errors',
             'errors')


@dataclass
class ControllerParams:
    """Frames, input age limits and what to publish without fresh inputs."""

    map_frame: str = field(default='map', metadata=param(
        'Frame of poses and the route (an empty frame_id is taken as this one)'))
    frame_id: str = field(default='base_link', metadata=param(
        'frame_id of the published command'))
    max_scan_age_s: float = field(default=0.5, metadata=param(
        'Scans whose stamp is further than this from the node clock give no command (0: no '
        'check)', range=(0.0, 3600.0)))
    max_pose_age_s: float = field(default=0.5, metadata=param(
        'A pose whose stamp is further than this from the scan stamp is stale',
        range=(0.001, 3600.0)))
    max_odometry_age_s: float = field(default=0.5, metadata=param(
        'An odometry further than this from the scan stamp is stale: speed 0 (short look-ahead)',
        range=(0.001, 3600.0)))
    max_route_distance_m: float = field(default=2.0, metadata=param(
        'Farther than this from the route (a route for another place): no command, m',
        range=(0.01, 1000.0)))
    stop_when_stale: bool = field(default=False, metadata=param(
        'Publish a stop (0, 0) for a scan that gives no command (default: publish nothing, '
        "the bridge's and the arbiter's timeouts take over)"))


PARAMS = (ControllerParams, ControllerConfig)


def path_points(msg):
    """Return the (M, 2) positions of a nav_msgs/Path's poses."""
    return np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses],
                    dtype=np.float64).reshape(-1, 2)


class ControllerNode(Node):
    """Runs the controller once per scan on the newest pose, speed and route."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = declare_params(self, ControllerParams)
            config = declare_params(self, ControllerConfig)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'controller: parameter: {exc}') from None
        self._controller = Controller(config)
        self._pose = None        # (stamp_ns, (x, y, yaw))
        self._speed = None       # (stamp_ns, m/s)
        self._route = None       # (M, 2) points
        self._diag = Diagnostics(self)
        for key in _COUNTERS:
            self._diag.count(key, 0)
        for key in ('offset_m', 'free_distance_m', 'speed_limit', 'route_m',
                    'anchor_distance_m', 'compute_ms'):
            self._diag.set(key, '')
        self._clock_jumps = ClockJumpWatch(self, self._on_clock_jump, diagnostics=self._diag)
        self._pub = self.create_publisher(TwistStamped, COMMAND_TOPIC, qos.COMMAND)
        inputs = self._inputs = InputWatch(self, self._diag)
        inputs.subscribe('pose', PoseStamped, POSE_TOPIC, self._on_pose, qos.SENSOR)
        # Optional: without it the look-ahead is only shorter.
        inputs.subscribe('odometry', Odometry, ODOMETRY_TOPIC, self._on_odometry, qos.SENSOR,
                         absent_s=None)
        # Published once per (re)plan: silence after the first route is normal.
        inputs.subscribe('route', Path, PATH_TOPIC, self._on_path, qos.LATCHED, latched=True)
        self._scan_sub = inputs.subscribe('scan', LaserScan, SCAN_TOPIC, self._on_scan,
                                          qos.SENSOR)
        self._pose_in, self._odometry_in, self._route_in, self._scan_in = (
            inputs[name] for name in ('pose', 'odometry', 'route', 'scan'))
        self.get_logger().info(
            f'waiting for {self.resolve_topic_name(PATH_TOPIC)}, poses on '
            f'{self.resolve_topic_name(POSE_TOPIC)} and scans on '
            f'{self.resolve_topic_name(SCAN_TOPIC)}')

    # ------------------------------------------------------------ inputs

    def _frame_ok(self, frame, what, watched):
        if frame not in ('', self.params.map_frame):
            text = f'{what} in frame {frame!r}, expected {self.params.map_frame!r}; ignored'
            watched.refused('frame', text)
            # The watch logs the first refusal and a lasting episode, not every message.
            self._diag.problem(text, log=False)
            return False
        return True

    def _on_clock_jump(self):
        # Their stamps belong to the timeline before the jump; the route is no time of its own.
        self._pose = self._speed = None
        return 'dropped the last pose and speed (no command until the next pose)'

    def _on_pose(self, msg):
        if not self._frame_ok(msg.header.frame_id, 'pose', self._pose_in):
            self._diag.count('bad_poses')
            return
        x, y, yaw, stamp_ns = conv.msg_to_pose(msg)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            self._diag.count('bad_poses')
            self._pose_in.refused('not_finite', 'pose is not finite')
            self._diag.problem('pose is not finite; ignored', log=False)
            return
        self._pose_in.accepted()
        self._pose = (stamp_ns, (x, y, yaw))

    def _on_odometry(self, msg):
        speed = float(msg.twist.twist.linear.x)
        if not math.isfinite(speed):
            self._odometry_in.refused('not_finite', 'odometry speed is not finite')
            self._diag.problem('odometry speed is not finite; ignored', log=False)
            return
        self._odometry_in.accepted()
        self._speed = (conv.stamp_to_ns(msg.header.stamp), speed)

    def _on_path(self, msg):
        if not self._frame_ok(msg.header.frame_id, 'route', self._route_in):
            self._diag.count('bad_routes')
            return
        points = path_points(msg)
        if points.shape[0] == 0:
            self._route = None
            self._diag.set('route_m', 'none')
            self.get_logger().info('empty route: no commands until the next one')
            self._route_in.accepted()
            return
        step = np.hypot(*np.diff(points, axis=0).T)
        if not np.all(np.isfinite(points)) or not np.any(step > 1e-9):
            self._diag.count('bad_routes')
            text = f'route of {points.shape[0]} poses has no length or is not finite'
            self._route_in.refused('malformed', text)
            self._diag.problem(text + '; keeping the previous one', log=False)
            return
        self._route_in.accepted()
        self._route = points
        self._diag.count('routes')
        self._diag.set('route_m', f'{float(step.sum()):.2f}')

    # ------------------------------------------------------------ one command per scan

    def _on_scan(self, msg):
        d = self._diag
        d.count('scans')
        ranges, geom, stamp_ns = conv.msg_to_scan(msg)
        p = self.params
        age = abs(self.get_clock().now().nanoseconds - stamp_ns) / 1e9
        if p.max_scan_age_s > 0 and age > p.max_scan_age_s:
            return self._no_command('stale_scans', stamp_ns,
                                    f'scan stamp is {age:.2f} s from the node clock (limit '
                                    f'{p.max_scan_age_s:g} s)', refused='stale')
        if not (ranges.size and math.isfinite(geom['angle_min'])
                and math.isfinite(geom['angle_increment']) and geom['angle_increment'] != 0.0):
            return self._no_command('bad_scans', stamp_ns,
                                    f'malformed scan: {ranges.size} ranges, angle_increment '
                                    f'{geom["angle_increment"]}', refused='malformed')
        # The scan itself is good; what follows is about the other inputs.
        self._scan_in.accepted()
        if self._route is None:
            return self._no_command('no_route', stamp_ns,
                                    f'no route on {self.resolve_topic_name(PATH_TOPIC)} yet')
        if self._pose is None:
            return self._no_command('no_pose', stamp_ns,
                                    f'no pose on {self.resolve_topic_name(POSE_TOPIC)} yet')
        pose_stamp, pose = self._pose
        pose_age = abs(stamp_ns - pose_stamp) / 1e9
        if pose_age > p.max_pose_age_s:
            return self._no_command('stale_poses', stamp_ns,
                                    f'pose is {pose_age:.2f} s from the scan (limit '
                                    f'{p.max_pose_age_s:g} s)')
        speed = 0.0
        if self._speed is not None and abs(stamp_ns - self._speed[0]) / 1e9 \
                <= p.max_odometry_age_s:
            speed = self._speed[1]
        else:
            d.count('stale_odometry')
        angles = geom['angle_min'] + geom['angle_increment'] * np.arange(ranges.size)
        rng = ranges.astype(np.float64)
        # REP-117: returns outside [range_min, range_max] are no returns.
        with np.errstate(invalid='ignore'):
            rng[~((rng >= geom['range_min']) & (rng <= geom['range_max']))] = np.inf
        t0 = time.perf_counter()
        try:
            steering, throttle = self._controller.act(pose, speed, self._route, rng, angles)
        except ValueError as exc:
            return self._no_command('controller_errors', stamp_ns, f'controller: {exc}')
        status = self._controller.status
        if status.route_distance_m > p.max_route_distance_m:
            return self._no_command('off_route', stamp_ns,
                                    f'the car is {status.route_distance_m:.2f} m from the route '
                                    f'(limit {p.max_route_distance_m:g} m)')
        if not conv.command_is_valid(steering, throttle):
            return self._no_command('controller_errors', stamp_ns,
                                    f'invalid command ({steering}, {throttle})')
        self._pub.publish(conv.command_to_msg(steering, throttle, stamp_ns=stamp_ns,
                                              frame_id=p.frame_id))
        d.count('commands')
        if status.obstacle_stop:
            d.count('obstacle_stops')
        if status.blocked or status.offset_m != 0.0:
            d.count('avoiding')
        d.set('offset_m', f'{status.offset_m:.2f}')
        d.set('free_distance_m', f'{status.free_distance_m:.2f}')
        d.set('speed_limit', status.limit)
        d.set('anchor_distance_m', f'{status.route_distance_m:.2f}')
        d.set('compute_ms', f'{(time.perf_counter() - t0) * 1e3:.1f}')
        d.clear()

    def _no_command(self, counter, stamp_ns, message, refused=None):
        self._diag.count(counter)
        if refused is not None:
            self._scan_in.refused(refused, message)
        # A refused scan is logged by the watch (the first, a lasting episode), not per scan.
        self._diag.problem(f'{message}; ' + ('stop' if self.params.stop_when_stale
                                             else 'no command'), log=refused is None)
        if self.params.stop_when_stale:
            self._pub.publish(conv.command_to_msg(0.0, 0.0, stamp_ns=stamp_ns,
                                                  frame_id=self.params.frame_id))
            self._diag.count('stops_published')


def main(args=None):
    """Entry point: ``ros2 run monet_ros controller``."""
    sys.exit(spin_node(ControllerNode, args))


if __name__ == '__main__':
    main()

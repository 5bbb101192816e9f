"""The arbiter node: drive MoNet's command or the controller's, as MoNet's decision says.

Thin glue over ``monet_ros.control.arbiter.Arbiter`` (the rules: docs/hybrid.md). Inputs are
/monet/command and /controller/command (TwistStamped), /monet/decision/probabilities and
/monet/decision/entropy, and /scan, from which the time to collision of MoNet's commanded
path is computed on every scan (``command_ttc``: the arc of MoNet's steering, at the larger of
its commanded speed and the measured speed, /localization/odometry twist.linear.x while that
is fresh and ``use_odometry`` is set). The output /hybrid/command is the chosen source's
command as it arrived (its header stamp kept, so the serial bridge's stamp rules still apply),
published as each command of the active source arrives and at a switch; with no usable source
one neutral command (stamped now) is published at the switch and then nothing, so the bridge's
own stale-command rule keeps the car neutral. /hybrid/source (latched) names the source and why.

Times of arrival are steady (a wall-clock step never makes a command look fresh); a timer at
``check_rate_hz`` looks for stale inputs between arrivals and publishes only when it switches.
``monet-ros up sim|robot --hybrid`` starts this node and remaps the serial bridge's
monet/command to hybrid/command; the bridge's override, arming and stale rules stay above it.

Inputs are watched (nodes/input_watch.py): both commands (``monet``, ``controller``), the
decision (``probabilities``, ``entropy``) and the scan (``scan``) absent for 5 s, published as
another type, or refused for 5 s (``monet_refused_invalid``, ``probabilities_refused_labels``,
``scan_refused_malformed``) are one ERROR line and an ERROR on /diagnostics, beside the
switch the arbiter makes; odometry (``odometry``, optional) is watched for its type only.
"""
from dataclasses import dataclass, field
import math
import sys

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros import topics
from monet_ros.control.arbiter import (Arbiter, ArbiterConfig, Command, command_ttc, NONE,
                                       REASONS, SOURCES, Timed, TtcConfig)
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

NODE_NAME = 'arbiter'
MONET_TOPIC = topics.COMMAND
CONTROLLER_TOPIC = topics.CONTROLLER_COMMAND
PROBABILITIES_TOPIC = topics.PROBABILITIES
ENTROPY_TOPIC = topics.ENTROPY
SCAN_TOPIC = topics.SCAN
ODOMETRY_TOPIC = topics.ODOMETRY
COMMAND_TOPIC = topics.HYBRID_COMMAND
SOURCE_TOPIC = topics.HYBRID_SOURCE


@dataclass
class ArbiterParams:
    """Parameters of the arbiter node itself (the rules are ArbiterConfig, the TTC TtcConfig)."""

    check_rate_hz: float = field(default=20.0, metadata=param(
        'How often stale inputs are looked for between arrivals; a check publishes only when '
        'it switches (commands are passed on as they arrive)', range=(1.0, 1000.0)))
    use_odometry: bool = field(default=True, metadata=param(
        'Time to collision at the larger of the commanded speed and the measured one '
        '(localization/odometry twist.linear.x); false: the commanded speed only'))
    odometry_timeout_s: float = field(default=0.5, metadata=param(
        'An odometry older than this is ignored (the commanded speed alone counts), s',
        range=(0.01, 10.0)))
    frame_id: str = field(default='base_link', metadata=param(
        "frame_id of /hybrid/command (the header stamp is the source command's)"))


PARAMS = (ArbiterParams, ArbiterConfig, TtcConfig)


class ArbiterNode(Node):
    """Feeds the Arbiter from ROS and publishes the chosen command and its source."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = declare_params(self, ArbiterParams)
            config = declare_params(self, ArbiterConfig)
            self._ttc_cfg = declare_params(self, TtcConfig)
        except (ParameterException, ValueError) as exc:
            self.destroy_node()
            raise StartupError(f'arbiter: parameter: {exc}') from None
        self.arbiter = Arbiter(config)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._monet = self._controller = self._probabilities = self._entropy = None
        self._ttc = self._speed = None
        self._warned_classes = None

        self.diag = Diagnostics(self)
        for key in ('monet_commands', 'controller_commands', 'invalid_commands', 'decisions',
                    'scans', 'published', 'switches'):
            self.diag.count(key, 0)
        for reason in REASONS:
            self.diag.count(f'switches_{reason}', 0)
        self._update_values()
        # Arbitration runs on steady arrival times, so a jump of the node clock (/clock of a
        # looped replay) leaves nothing to clear; it is logged like every node's.
        self._clock_jumps = ClockJumpWatch(
            self, lambda: 'nothing to clear (inputs are timed by steady arrival)',
            diagnostics=self.diag)

        self.command_pub = self.create_publisher(TwistStamped, COMMAND_TOPIC, qos.COMMAND)
        self.source_pub = self.create_publisher(String, SOURCE_TOPIC, qos.LATCHED)
        self.source_pub.publish(String(data=self.arbiter.text))
        inputs = self._inputs = InputWatch(self, self.diag)
        self._monet_sub = inputs.subscribe(
            'monet', TwistStamped, MONET_TOPIC, lambda msg: self._on_command(msg, 'monet'),
            qos.COMMAND)
        self._controller_sub = inputs.subscribe(
            'controller', TwistStamped, CONTROLLER_TOPIC,
            lambda msg: self._on_command(msg, 'controller'), qos.COMMAND)
        self._probabilities_sub = inputs.subscribe(
            'probabilities', Float32MultiArray, PROBABILITIES_TOPIC, self._on_probabilities,
            qos.DECISION)
        inputs.subscribe('entropy', Float32, ENTROPY_TOPIC, self._on_entropy, qos.DECISION)
        inputs.subscribe('scan', LaserScan, SCAN_TOPIC, self._on_scan, qos.SENSOR)
        if self.params.use_odometry:
            # Optional: without it the commanded speed alone counts.
            inputs.subscribe('odometry', Odometry, ODOMETRY_TOPIC, self._on_odometry,
                             qos.SENSOR, absent_s=None)
        self.create_timer(1.0 / self.params.check_rate_hz, self._check, clock=self._steady)
        c = config
        self.get_logger().info(
            f'hand over at entropy > {c.entropy_high:g} nats for {c.entropy_high_frames} '
            f'decisions, {c.collision_class} with TTC < {c.collision_ttc_s:g} s, or stale MoNet; '
            f'hand back at entropy < {c.entropy_low:g} for {c.entropy_low_frames}, TTC >= '
            f'{c.ttc_clear_s:g} s, after {c.min_hold_s:g} s; publishing {COMMAND_TOPIC}')

    def _now(self):
        return self._steady.now().nanoseconds * 1e-9

    # ------------------------------------------------------------ inputs

    def _on_command(self, msg, source):
        steering, throttle, stamp_ns = conv.msg_to_command(msg)
        self.diag.count(f'{source}_commands')
        if not conv.command_is_valid(steering, throttle):
            # Kept as it is: the arbiter does not drive it (the source counts as unusable).
            self.diag.count('invalid_commands')
            text = f'invalid command (steering {steering}, throttle {throttle}): not driven'
            self._inputs[source].refused('invalid', text)
            # The watch logs the first refusal and a lasting episode, not every command.
            self.diag.problem(f'{source}: {text}', log=False)
        else:
            self._inputs[source].accepted()
        timed = Timed(Command(steering, throttle, stamp_ns), self._now())
        if source == 'monet':
            self._monet = timed
        else:
            self._controller = timed
        result = self._arbitrate()
        if not result.switched and result.source == source:
            self._publish(result.command)

    def _on_probabilities(self, msg):
        values, labels = conv.float_array_values(msg)
        if labels is None or len(labels) != len(values):
            text = f'{len(values)} values but class names {labels}: ignored'
            self._inputs['probabilities'].refused('labels', text)
            self.diag.problem(f'{self._probabilities_sub.topic_name}: {text}', log=False)
            return
        self._inputs['probabilities'].accepted()
        names = tuple(labels)
        wanted = self.arbiter.config.collision_class
        if wanted not in names and self._warned_classes != names:
            self._warned_classes = names
            self.diag.problem(f'{self._probabilities_sub.topic_name}: no class {wanted!r} in '
                              f'{",".join(names)}: the collision rule cannot fire')
        self._probabilities = Timed(dict(zip(names, (float(v) for v in values))), self._now())
        self._arbitrate()

    def _on_entropy(self, msg):
        self.diag.count('decisions')
        self._entropy = Timed(float(msg.data), self._now())
        self._arbitrate()

    def _on_odometry(self, msg):
        self._speed = Timed(float(msg.twist.twist.linear.x), self._now())

    def _on_scan(self, msg):
        self.diag.count('scans')
        ranges, geometry, _ = conv.msg_to_scan(msg)
        angles = geometry['angle_min'] + geometry['angle_increment'] * np.arange(len(ranges))
        now = self._now()
        steering, throttle = ((self._monet.value.steering, self._monet.value.throttle)
                              if self._monet is not None else (0.0, 0.0))
        if not (math.isfinite(steering) and math.isfinite(throttle)):
            steering, throttle = 0.0, 0.0
        measured = None
        if (self._speed is not None
                and now - self._speed.received_s <= self.params.odometry_timeout_s):
            measured = self._speed.value
        try:
            ttc = command_ttc(ranges, angles, steering=steering, throttle=throttle,
                              config=self._ttc_cfg, measured_speed_mps=measured,
                              range_min=geometry['range_min'], range_max=geometry['range_max'])
        except ValueError as exc:
            self._inputs['scan'].refused('malformed', str(exc))
            self.diag.problem(f'scan: {exc}; no time to collision', log=False)
            return
        self._inputs['scan'].accepted()
        self._ttc = Timed(ttc, now)
        self._arbitrate()

    def _check(self):
        self._arbitrate()
        self._update_values()

    # ------------------------------------------------------------ arbitration

    def _arbitrate(self):
        """Run the arbiter on the latest inputs; publish and report a switch."""
        result = self.arbiter.update(self._now(), monet=self._monet,
                                     probabilities=self._probabilities, entropy=self._entropy,
                                     controller=self._controller, ttc=self._ttc)
        if result.switched:
            self.diag.count('switches')
            self.diag.count(f'switches_{result.reason}')
            self.source_pub.publish(String(data=result.text))
            if result.source == NONE:
                self.get_logger().warning(f'switch to {result.text}')
                self.diag.problem(f'no source can drive: {result.text}')
            else:
                self.get_logger().info(f'switch to {result.text}')
                self.diag.clear()
            self._publish(result.command)
            self._update_values()
        return result

    def _publish(self, command):
        stamp_ns = command.stamp_ns
        if stamp_ns is None:     # the neutral command: stamped now, on the node clock
            stamp_ns = self.get_clock().now().nanoseconds
        self.command_pub.publish(conv.command_to_msg(command.steering, command.throttle,
                                                     stamp_ns=stamp_ns,
                                                     frame_id=self.params.frame_id))
        self.diag.count('published')

    def _update_values(self):
        a = self.arbiter
        self.diag.set('source', a.source)
        self.diag.set('reason', a.text)
        self.diag.set('entropy_high_streak', a.high_streak)
        self.diag.set('entropy_low_streak', a.low_streak)
        for source in SOURCES:
            self.diag.set(f'time_on_{source}_s', f'{a.time_on[source]:.1f}')
        ttc = self._ttc.value if self._ttc is not None else None
        self.diag.set('ttc_s', 'unknown' if ttc is None else f'{ttc:.2f}')
        self.diag.set('entropy', 'none' if self._entropy is None
                      else f'{self._entropy.value:.3f}')


def main(args=None):
    """Run the arbiter node (``ros2 run monet_ros arbiter``)."""
    sys.exit(spin_node(ArbiterNode, args))


if __name__ == '__main__':
    main()

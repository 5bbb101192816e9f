"""The serial bridge node: /monet/command (and a human override) -> frames to the Arduino.

Thin glue over ``monet_ros.vehicle.bridge_core.BridgeCore``: callbacks feed it, a fixed-rate
timer ticks it, SerialLink reads the port in its own thread; the board's STATUS comes back as
/rc/command and /vehicle/mode. In dry-run (replay) there is no port at all.

Which port: ``port``, or, with ``port_topic`` set (``monet-ros up sim`` sets /sim/serial_port),
the path the simulator announces there (latched), opened once it arrives. With ``require_pty``
(also set by ``up sim``) any port that is not a pseudo-terminal is refused before it is opened,
at start-up and at every reconnect, so the simulator's stack never drives a real board.

Nothing drives before the bridge is armed (``arm_on_start``, or true on /vehicle/arm): neither
/monet/command nor /teleop/command, which wins over the model while armed. Either drives only
while it is fresh by arrival (``command_timeout_s``, ``override_timeout_s``) and by its header
stamp: stamped more than ``max_command_age_s`` in the past or the future of the node clock (sim
time under use_sim_time) it drives neutral and is counted as ``stale_commands`` /
``future_commands`` (``stale_overrides`` / ``future_overrides``) in /diagnostics. Only the RC
transmitter, which the board switches to by itself, needs no arming.

One board per bridge: the first HELLO pins the board's ``board_id`` (or the ``board_id``
parameter does); another board on the port (a pty that another simulator took, a swapped cable)
is sent only DISARM and heartbeats, with one log line and an ERROR, until true on /vehicle/arm
arrives after it appeared. One stack per domain: every GRAPH_CHECK_PERIOD_S the bridge looks at
the ROS graph; a second publisher of its command topic, or a second bridge (a node of its name
in its namespace, or one subscribed to its command topic), keeps the board disarmed, with one
log line and an ERROR, until it is gone. Bridges in other namespaces (other cars) are listed in
``other_bridges`` only; subscribers such as ``ros2 topic echo`` do not count.

With ``send_on_command`` (the default) a new command is written as it arrives
(``BridgeCore.send_now``: the tick's own checks, a model COMMAND only) instead of waiting up to
one tick period; the fixed-rate ticks go on as before. With ``trace_file`` the node records
each command's arrival and every frame that carried it (nodes/trace.py, for monet-ros bench).
With ``realtime_priority`` every thread of the node, the link's included, runs on SCHED_FIFO
(nodes/priority.py; ``up robot`` sets it); refused, the node runs on with one WARN.
"""
from dataclasses import dataclass, field, replace
import sys
import time

from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_msgs.msg import Bool, String

from monet_ros import topics
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.priority import realtime_priority_field, take_realtime_priority
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.trace import Trace
from monet_ros.vehicle.bridge_core import BridgeConfig, BridgeCore
from monet_ros.vehicle.link import LinkConfig, LinkError
from monet_ros.vehicle.protocol import Mode

COMMAND_TOPIC = topics.COMMAND
OVERRIDE_TOPIC = topics.TELEOP_COMMAND
ARM_TOPIC = topics.ARM
RC_TOPIC = topics.RC_COMMAND
MODE_TOPIC = topics.VEHICLE_MODE
# The board sends STATUS at 20 Hz; /rc/command and /vehicle/mode are checked as often.
STATUS_PERIOD_S = 0.05
# On a stop request, how long the bridge keeps ticking DISARM for the board to report it.
FINISH_TIMEOUT_S = 2.0
# How often the bridge looks at the ROS graph for a second publisher or a second bridge, s (on
# a steady clock: a paused /clock must not stop it). A look costs well under a millisecond.
GRAPH_CHECK_PERIOD_S = 1.0
# The name a bridge goes by on the graph (besides this node's own, if it was renamed).
BRIDGE_NODE = 'serial_bridge'
# Tick reasons that mean "neutral because something upstream is wrong".
_UPSTREAM_FAULTS = ('stale', 'stale_stamp', 'future_stamp', 'non_finite', 'out_of_range',
                    'override_stale_stamp', 'override_future_stamp', 'override_non_finite',
                    'override_out_of_range')


@dataclass
class SerialBridgeParams:
    """Parameters of the serial_bridge node itself (read once at start-up).

    The bridge's rates, timeouts and arming are BridgeConfig's fields, the port and the link's
    timeouts LinkConfig's: the node declares those dataclasses as they are (one home, one
    default each); only what the cores know nothing of is here.
    """

    port_topic: str = field(default='', metadata=param(
        'Take the port from this latched std_msgs/String topic instead of port (up sim: '
        "/sim/serial_port, the virtual Arduino; relative: in the node's namespace); empty: "
        'open port'))
    frame_id: str = field(default='base_link', metadata=param(
        'frame_id of the published /rc/command'))
    trace_file: str = field(default='', metadata=param(
        "Append each command's arrival and each frame that carried it to this file "
        '(monet-ros bench; empty: off)'))
    realtime_priority: int = realtime_priority_field()


PARAMS = (SerialBridgeParams, BridgeConfig, LinkConfig)


class SerialBridgeNode(Node):
    """Feeds BridgeCore from ROS, ticks it at the fixed rate, publishes what the board says."""

    def __init__(self):
        super().__init__('serial_bridge')
        try:
            self.params = p = declare_params(self, SerialBridgeParams)
            bridge, link = declare_params(self, BridgeConfig), declare_params(self, LinkConfig)
        except ParameterException as exc:  # out of range, wrong type: one line, no traceback
            self._fail(f'serial_bridge: {exc}')
        except ValueError as exc:  # the cores' own checks (BridgeConfig, LinkConfig)
            self._fail(str(exc))
        # The one BridgeConfig: the core drives by it, the node judges stamps on arrival by it.
        self.bridge_cfg = cfg = replace(bridge, link=link)
        try:
            self._trace = Trace.open(p.trace_file, 'serial_bridge')
        except StartupError as exc:
            self._fail(str(exc))
        sim_time = self.get_parameter('use_sim_time').value
        if sim_time and not cfg.dry_run:
            # Timeouts that follow /clock would stop, or stretch, when the clock pauses.
            self._fail('serial_bridge: use_sim_time is only allowed with dry_run (the timeouts '
                       'next to the motors must run on a clock that never stops)')
        # A steady clock next to the motors: a wall-clock step back must never make a stale
        # command look fresh. With sim time (dry-run replay) the node clock follows /clock.
        self.core_clock = self.get_clock() if sim_time else Clock(
            clock_type=ClockType.STEADY_TIME)
        self.core = None
        self._port = None
        self._arm_request = None  # an arm request that came before the port was known
        self._port_refused = False
        # No arming before the first look at the graph: a second stack must not drive its
        # board for the first second (as far as discovery allows).
        self._conflict = 'graph_pending'
        self._conflict_message = ''
        self._mismatches_logged = 0
        self._pinned_logged = None
        self._blocked_reported = False
        if cfg.dry_run or not p.port_topic:
            error = self._start_core(None)
            if error is not None:
                self._fail(error)

        self._mode = None
        self._rc_stamp = None
        self.diag = Diagnostics(self)
        for key in ('commands_in', 'invalid_commands', 'stale_commands', 'future_commands',
                    'overrides_in', 'invalid_overrides', 'stale_overrides', 'future_overrides',
                    'arm_requests', 'rc_published', 'errors'):
            self.diag.count(key, 0)
        self.diag.set('port', 'none (dry-run)' if cfg.dry_run else
                      (self._port or f'waiting for {p.port_topic}'))
        self._update_diagnostics()

        self.rc_pub = self.create_publisher(TwistStamped, RC_TOPIC, qos.COMMAND)
        self.mode_pub = self.create_publisher(String, MODE_TOPIC, qos.LATCHED)
        # Type only (nodes/input_watch.py): silence is normal while disarmed, but a Twist (a
        # cmd_vel habit) on the command topic would never drive and must say so.
        self._inputs = InputWatch(self, self.diag)
        self._command_sub = self._inputs.subscribe('command', TwistStamped, COMMAND_TOPIC,
                                                   self._on_command, qos.COMMAND, absent_s=None)
        self._override_sub = self._inputs.subscribe('teleop', TwistStamped, OVERRIDE_TOPIC,
                                                    self._on_override, qos.COMMAND,
                                                    absent_s=None)
        self._inputs.subscribe('arm', Bool, ARM_TOPIC, self._on_arm, qos.COMMAND, absent_s=None)
        if self.core is None:
            self.create_subscription(String, p.port_topic, self._on_port, qos.LATCHED)
        self.create_timer(1.0 / cfg.rate_hz, self._tick, clock=self.core_clock)
        self.create_timer(STATUS_PERIOD_S, self._publish_status, clock=self.core_clock)
        self.create_timer(0.5, self._update_diagnostics, clock=self.core_clock)
        self._graph_clock = (self.core_clock if not sim_time
                             else Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(GRAPH_CHECK_PERIOD_S, self._check_graph, clock=self._graph_clock)
        self._publish_status()
        # The link's reader thread, started later with the port, inherits it.
        take_realtime_priority(self, self.diag, p.realtime_priority)
        if self.core is None:
            self.get_logger().info(f'waiting for the port on {p.port_topic}'
                                   + (' (pseudo-terminals only)' if cfg.link.require_pty
                                      else ''))

    def _start_core(self, port):
        """Build the core and open it: on ``port`` (announced), else on the ``port`` parameter.

        In dry-run no port is opened. An error is fatal at start-up.
        """
        cfg = self.bridge_cfg
        if port:
            cfg = replace(cfg, link=replace(cfg.link, port=port))
        port = None if cfg.dry_run else cfg.link.port
        try:
            self.core = BridgeCore.from_config(cfg, clock=self._seconds)
            self.core.set_conflict(self._conflict)
            if self._arm_request is not None:
                (self.core.arm if self._arm_request else self.core.disarm)()
            self.core.start()
        except (ValueError, LinkError) as exc:
            self.core = None
            return str(exc)
        self._port = port
        self.get_logger().info(
            'dry-run: no port is opened' if cfg.dry_run else
            f'{port} at {cfg.link.baudrate} baud, {cfg.rate_hz:g} Hz, '
            f'{"armed" if self.core.armed else "disarmed until /vehicle/arm"}'
            + (' (pseudo-terminals only)' if cfg.link.require_pty else '')
            + (f', board 0x{cfg.board_id:08x} only' if cfg.board_id else ''))
        return None

    def _on_port(self, msg):
        port = msg.data.strip()
        if self.core is not None or not port:
            if port and port != self._port:
                self.diag.problem(f'{self.params.port_topic}: ignoring a new port {port} (the '
                                  f'bridge keeps {self._port})', ERROR)
            return
        error = self._start_core(port)
        if error is not None:
            self._port_refused = True
            self.diag.problem(f'{self.params.port_topic}: {error}', ERROR)
            self.get_logger().error(error)
            return
        self.diag.set('port', port)

    def _fail(self, message):
        self.destroy_node()
        raise StartupError(message) from None

    def _seconds(self):
        return self.core_clock.now().nanoseconds * 1e-9

    # ------------------------------------------------------------ inputs

    def _on_command(self, msg):
        trace = self._trace
        t_ns = time.monotonic_ns() if trace is not None else None
        steering, throttle, stamp_ns = conv.msg_to_command(msg)
        self.diag.count('commands_in')
        # The stamp is the camera frame's; the node clock is sim time under use_sim_time.
        stamp_age_s = self._judge_stamp(self._command_sub, stamp_ns, 'commands')
        if not conv.command_is_valid(steering, throttle):
            # Passed on as it is: the core sends neutral for it (never a clipped value).
            self.diag.count('invalid_commands')
            self.diag.problem(f'{self._command_sub.topic_name}: invalid command (steering '
                              f'{steering}, throttle {throttle}): neutral')
        if trace is not None:
            trace.event('receive', stamp_ns, t_ns)
        if self.core is not None:   # before the port is known, nothing could drive anyway
            self.core.set_command(steering, throttle, stamp_age_s=stamp_age_s, tag=stamp_ns)
            self._traced(self.core.send_now())

    def _judge_stamp(self, sub, stamp_ns, what):
        """Return the age of a stamp on the node clock, s; count and report one out of limits.

        ``what`` is 'commands' or 'overrides' (the counters stale_/future_<what>). The verdict
        is BridgeConfig's stamp rule, the one the core drives by at every tick.
        """
        stamp_age_s = (self.get_clock().now().nanoseconds - stamp_ns) * 1e-9
        verdict = self.bridge_cfg.stamp_verdict(stamp_age_s)
        if verdict != 'ok':
            key, how = ((f'stale_{what}', 'old') if verdict == 'stale_stamp'
                        else (f'future_{what}', 'in the future'))
            self.diag.count(key)
            self.diag.problem(f'{sub.topic_name}: stamp is {abs(stamp_age_s):.3f} s {how} '
                              f'(limit {self.bridge_cfg.max_command_age_s:g} s): neutral')
        return stamp_age_s

    def _on_override(self, msg):
        steering, throttle, stamp_ns = conv.msg_to_command(msg)
        self.diag.count('overrides_in')
        stamp_age_s = self._judge_stamp(self._override_sub, stamp_ns, 'overrides')
        if not conv.command_is_valid(steering, throttle):
            self.diag.count('invalid_overrides')
            self.diag.problem(f'{self._override_sub.topic_name}: invalid override (steering '
                              f'{steering}, throttle {throttle}): neutral')
        if self.core is not None:
            self.core.set_override(steering, throttle, stamp_age_s=stamp_age_s)

    def _on_arm(self, msg):
        self.diag.count('arm_requests')
        accepted = None
        if self.core is None:
            self._arm_request = bool(msg.data)   # applied once the port is known
        elif msg.data:
            pinned = self.core.pinned_board_id
            accepted = self.core.arm()
        else:
            self.core.disarm()
        if accepted is not None:
            self.get_logger().warning(
                f'armed for board 0x{accepted:08x}: from now on this bridge drives this board '
                f'(not 0x{pinned:08x})')
        elif msg.data and self._conflict not in (None, 'graph_pending'):
            self.get_logger().warning(f'armed, but not arming the board while there is a '
                                      f'{self._conflict_message}')
        else:
            self.get_logger().info('armed: /monet/command and /teleop/command may drive'
                                   if msg.data else 'disarmed')

    # ------------------------------------------------------------ timers

    def _tick(self):
        if self.core is not None:
            self._traced(self.core.tick())

    def _check_graph(self):
        """Look for a second publisher of the command topic or a second bridge (the timer)."""
        topic = self._command_sub.topic_name
        me = (self.get_name(), self.get_namespace())
        bridge_names = {BRIDGE_NODE, me[0]}
        publishers = sorted(_full_name(i.node_namespace, i.node_name)
                            for i in self.get_publishers_info_by_topic(topic))
        subscribers = self.get_subscriptions_info_by_topic(topic)
        # This bridge is one subscriber of its topic, and one node of its name; any more is
        # another bridge: in this namespace, or elsewhere but remapped onto this topic.
        on_topic = [i for i in subscribers if i.node_name in bridge_names]
        bridges = [(name, ns) for name, ns in self.get_node_names_and_namespaces()
                   if name in bridge_names]
        twins = sum(1 for b in bridges if b == me)
        others = sorted({_full_name(ns, name) for name, ns in bridges if (name, ns) != me})
        self.diag.set('command_publishers', len(publishers))
        self.diag.set('command_subscribers', len(subscribers))
        self.diag.set('other_bridges', ', '.join(others))
        if twins > 1 or len(on_topic) > 1:
            me_full = self.get_fully_qualified_name()
            names = sorted({_full_name(i.node_namespace, i.node_name) for i in on_topic})
            conflict = 'second_bridge'
            message = (f'second bridge on {topic}: '
                       + (f'two nodes named {me_full}' if twins > 1 else ', '.join(names)))
        elif len(publishers) > 1:
            conflict = 'second_publisher'
            message = f'second publisher of {topic}: {", ".join(publishers)}'
        else:
            conflict, message = None, ''
        self._set_conflict(conflict, message)

    def _set_conflict(self, conflict, message):
        before = self._conflict
        self._conflict, self._conflict_message = conflict, message
        if self.core is not None:
            self.core.set_conflict(conflict)
        if conflict == before:
            return
        if conflict is not None:
            self.get_logger().error(f'not arming: {message} (one stack per ROS domain: '
                                    'another stack, a replay, a second bridge?); the board '
                                    'stays disarmed until it is gone')
        elif before != 'graph_pending':
            self.get_logger().info(f'{before.replace("_", " ")} gone: the bridge may arm the '
                                   'board again')

    def _block_message(self, snapshot):
        """Return the ERROR that keeps the board disarmed (another board, a conflict), or None."""
        foreign = snapshot.get('foreign_board_id')
        if foreign:
            how = ('its board_id parameter' if self.bridge_cfg.board_id
                   else 'learned from the first HELLO')
            return (f'not arming board {foreign} on {self._port}: this bridge drives board '
                    f'{snapshot["pinned_board_id"]} ({how}); publish true on /vehicle/arm to '
                    'drive this board')
        if self._conflict not in (None, 'graph_pending'):
            return f'not arming: {self._conflict_message}'
        return None

    def _log_board(self, snapshot):
        """One log line when the board is pinned and one for each other board seen."""
        pinned = snapshot.get('pinned_board_id')
        if pinned != 'learning' and self._pinned_logged is None:
            self._pinned_logged = pinned
            self.get_logger().info(f'board {pinned}: the only board this bridge arms')
        mismatches = snapshot.get('board_mismatches', 0)
        if mismatches > self._mismatches_logged:
            self._mismatches_logged = mismatches
            message = self._block_message(snapshot)
            if message is not None and snapshot.get('foreign_board_id'):
                self.get_logger().error(message)

    def _traced(self, decision):
        """Record a sent frame that carried a model command (trace_file only)."""
        if (self._trace is not None and decision is not None and decision.sent
                and decision.tag is not None):
            self._trace.event('write', decision.tag)

    def _publish_status(self):
        mode = 'disconnected' if self.core is None else self.core.vehicle_mode()
        if mode != self._mode:
            self._mode = mode
            self.mode_pub.publish(String(data=mode))
        if self.core is None:
            return
        reading = self.core.rc_reading()
        if reading is None or reading.stamp == self._rc_stamp:
            return
        self._rc_stamp = reading.stamp
        if reading.steering is None or reading.throttle is None:
            return  # the receiver has no signal: nothing to report
        # The reading's time on the core clock, moved onto the node clock for the stamp.
        age_ns = int((self._seconds() - reading.stamp) * 1e9)
        stamp_ns = self.get_clock().now().nanoseconds - max(age_ns, 0)
        self.rc_pub.publish(conv.command_to_msg(reading.steering, reading.throttle,
                                                stamp_ns=stamp_ns,
                                                frame_id=self.params.frame_id))
        self.diag.count('rc_published')

    def _update_diagnostics(self):
        if self.core is None:
            self.diag.set('vehicle_mode', 'disconnected')
            self.diag.set('conflict', self._conflict or '')
            if self._report_block(self._block_message({})):
                return
            if not self._port_refused:
                self.diag.problem(f'waiting for the port on {self.params.port_topic}')
            return
        snapshot = self.core.snapshot()
        for key, value in snapshot.items():
            self.diag.set(key, value)
        self._log_board(snapshot)
        decision = self.core.last_decision
        reason = decision.reason if decision is not None else 'no_tick_yet'
        self.diag.set('last_reason', reason)
        if self._report_block(self._block_message(snapshot)):
            return
        if snapshot['vehicle_mode'] == 'disconnected':
            error = snapshot.get('link_last_error') or 'waiting for the board'
            self.diag.problem(f'link {snapshot.get("link_state", "?")}: {error}')
        elif reason in _UPSTREAM_FAULTS:
            self.diag.problem(f'sending neutral: {reason}')
        else:
            self.diag.clear()

    def _report_block(self, message):
        """Report ``message`` as the ERROR while it is not None; return whether it was."""
        if message is not None:
            # Logged once, where it began (_set_conflict, _log_board), not at every update.
            self.diag.problem(message, ERROR, log=False)
            self._blocked_reported = True
            return True
        if self._blocked_reported:
            # problem() keeps the highest level until clear(): the ERROR is over.
            self._blocked_reported = False
            self.diag.clear()
        return False

    def finish(self, executor, timeout_s=FINISH_TIMEOUT_S):
        """On a stop request: disarm, and keep ticking until the board reports DISARMED.

        The ticks go on at their rate (DISARM until the board says it is disarmed), so a busy
        host or a board that went to failsafe meanwhile is still disarmed rather than left to
        its watchdog; gives up after ``timeout_s`` (no board, a lost port).
        """
        core = self.core
        if core is None:
            return
        core.disarm()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and core.board_mode() is not Mode.DISARMED:
            executor.spin_once(timeout_sec=0.02)

    def destroy_node(self):
        """Disarm the board with a last frame, then close the port."""
        core = getattr(self, 'core', None)
        if core is not None:
            core.disarm()
            try:
                core.tick()  # DISARM now instead of waiting out the board's watchdog
            except Exception as exc:  # noqa: BLE001 - shutting down, the port may be gone
                self.get_logger().warning(f'last frame not sent: {exc}')
            core.stop()
            self.core = None
        trace = getattr(self, '_trace', None)
        if trace is not None:
            trace.close()
            self._trace = None
        return super().destroy_node()


def _full_name(namespace, name):
    return namespace.rstrip('/') + '/' + name


def main(args=None):
    """Run the serial_bridge node (``ros2 run monet_ros serial_bridge``)."""
    sys.exit(spin_node(SerialBridgeNode, args))


if __name__ == '__main__':
    main()

"""The serial bridge node: /monet/command (and a human override) -> frames to the Arduino.

Thin glue over ``monet_ros.vehicle.bridge_core.BridgeCore``: callbacks feed it, a fixed-rate
timer ticks it, SerialLink reads the port in its own thread; the board's STATUS comes back as
/rc/command and /vehicle/mode. In dry-run (replay) there is no port at all.

Which port: ``port``, or, with ``port_topic`` set (``monet-ros up sim`` sets /sim/serial_port),
the path the simulator announces there (latched), opened once it arrives. With ``require_pty``
(also set by ``up sim``) any port that is not a pseudo-terminal is refused before it is opened,
at start-up and at every reconnect, so the simulator's stack never drives a real board.

A command drives only while it is fresh by arrival (``command_timeout_s``) and by its header
stamp (the camera frame's): stamped more than ``max_command_age_s`` in the past or the future
of the node clock (sim time under use_sim_time) it drives neutral and is counted as
``stale_commands`` / ``future_commands`` in /diagnostics.

With ``send_on_command`` (the default) a new command is written as it arrives
(``BridgeCore.send_now``: the tick's own checks, a model COMMAND only) instead of waiting up to
one tick period; the fixed-rate ticks go on as before. With ``trace_file`` the node records
each command's arrival and every frame that carried it (nodes/trace.py, for monet-ros bench).
"""
from dataclasses import dataclass, field
import sys
import time

from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_msgs.msg import Bool, String

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.trace import Trace
from monet_ros.vehicle.bridge_core import BridgeConfig, BridgeCore, stamp_verdict
from monet_ros.vehicle.link import LinkConfig, LinkError
from monet_ros.vehicle.protocol import Mode

COMMAND_TOPIC = 'monet/command'
OVERRIDE_TOPIC = 'teleop/command'
ARM_TOPIC = 'vehicle/arm'
RC_TOPIC = 'rc/command'
MODE_TOPIC = 'vehicle/mode'
# The board sends STATUS at 20 Hz; /rc/command and /vehicle/mode are checked as often.
STATUS_PERIOD_S = 0.05
# On a stop request, how long the bridge keeps ticking DISARM for the board to report it.
FINISH_TIMEOUT_S = 2.0
# Tick reasons that mean "neutral because something upstream is wrong".
_UPSTREAM_FAULTS = ('stale', 'stale_stamp', 'future_stamp', 'non_finite', 'out_of_range',
                    'override_non_finite', 'override_out_of_range')


@dataclass
class SerialBridgeParams:
    """Parameters of the serial_bridge node (read once at start-up)."""

    port: str = field(default='/dev/ttyACM0', metadata=param(
        'Serial device of the Arduino (a /dev/serial/by-id/... path survives re-enumeration)'))
    port_topic: str = field(default='', metadata=param(
        'Take the port from this latched std_msgs/String topic instead of port (up sim: '
        "/sim/serial_port, the virtual Arduino; relative: in the node's namespace); empty: "
        'open port'))
    require_pty: bool = field(default=False, metadata=param(
        'Refuse any port that is not a pseudo-terminal (up sim sets it: only the virtual '
        'Arduino, never a real board)'))
    baudrate: int = field(default=115200, metadata=param(
        'Serial baud rate', range=(1200, 2000000)))
    dry_run: bool = field(default=False, metadata=param(
        'Never open a port: decisions are computed and counted, zero bytes written (replay)'))
    arm_on_start: bool = field(default=False, metadata=param(
        'Let model commands drive from the start (else publish true on /vehicle/arm)'))
    rate_hz: float = field(default=50.0, metadata=param(
        'Frames per second sent to the board, whether or not the command changed',
        range=(1.0, 500.0)))
    send_on_command: bool = field(default=True, metadata=param(
        'Also write each new /monet/command at once, through the checks of a tick, instead of '
        'at the next tick (up to 1/rate_hz later); the fixed-rate ticks go on'))
    command_timeout_s: float = field(default=0.2, metadata=param(
        'A /monet/command older than this is stale: neutral is sent', range=(0.01, 5.0)))
    max_command_age_s: float = field(default=0.5, metadata=param(
        'A /monet/command whose header stamp is further than this from the node clock (sim '
        'time with use_sim_time), in the past or the future, drives neutral (the monet node '
        'refuses frames older than its max_frame_age_s, 0.5 s)', range=(0.01, 10.0)))
    override_timeout_s: float = field(default=0.2, metadata=param(
        'A /teleop/command newer than this wins over everything', range=(0.01, 5.0)))
    status_timeout_s: float = field(default=0.5, metadata=param(
        'A board STATUS older than this leaves the board mode unknown', range=(0.05, 10.0)))
    hello_timeout_s: float = field(default=3.0, metadata=param(
        'Reopen the port (resetting the board) when no HELLO comes within this',
        range=(0.1, 60.0)))
    silence_timeout_s: float = field(default=1.0, metadata=param(
        'Reopen the port when the board sends no valid frame for this long',
        range=(0.05, 60.0)))
    backoff_initial_s: float = field(default=0.1, metadata=param(
        'First retry delay after an open failure or unplug (doubles up to backoff_max_s)',
        range=(0.001, 60.0)))
    backoff_max_s: float = field(default=5.0, metadata=param(
        'Longest retry delay', range=(0.001, 600.0)))
    fail_if_absent: bool = field(default=False, metadata=param(
        'Exit at start-up when the port does not exist (else retry in the background)'))
    frame_id: str = field(default='base_link', metadata=param(
        'frame_id of the published /rc/command'))
    trace_file: str = field(default='', metadata=param(
        "Append each command's arrival and each frame that carried it to this file "
        '(monet-ros bench; empty: off)'))


PARAMS = SerialBridgeParams


def bridge_config(p, port=None):
    """Return the BridgeConfig (with its LinkConfig) that a SerialBridgeParams describes.

    ``port`` replaces ``p.port`` (the path announced on ``p.port_topic``).
    """
    return BridgeConfig(
        rate_hz=p.rate_hz, command_timeout_s=p.command_timeout_s,
        max_command_age_s=p.max_command_age_s, override_timeout_s=p.override_timeout_s,
        status_timeout_s=p.status_timeout_s, arm_on_start=p.arm_on_start, dry_run=p.dry_run,
        send_on_command=p.send_on_command,
        link=LinkConfig(port=port or p.port, baudrate=p.baudrate,
                        hello_timeout_s=p.hello_timeout_s,
                        silence_timeout_s=p.silence_timeout_s,
                        backoff_initial_s=p.backoff_initial_s, backoff_max_s=p.backoff_max_s,
                        fail_if_absent=p.fail_if_absent, require_pty=p.require_pty))


class SerialBridgeNode(Node):
    """Feeds BridgeCore from ROS, ticks it at the fixed rate, publishes what the board says."""

    def __init__(self):
        super().__init__('serial_bridge')
        try:
            self.params = p = declare_params(self, SerialBridgeParams)
        except ParameterException as exc:  # out of range, wrong type: one line, no traceback
            self._fail(f'serial_bridge: {exc}')
        try:
            self._trace = Trace.open(p.trace_file, 'serial_bridge')
        except StartupError as exc:
            self._fail(str(exc))
        sim_time = self.get_parameter('use_sim_time').value
        if sim_time and not p.dry_run:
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
        if p.dry_run or not p.port_topic:
            error = self._start_core(None if p.dry_run else p.port)
            if error is not None:
                self._fail(error)

        self._mode = None
        self._rc_stamp = None
        self.diag = Diagnostics(self)
        for key in ('commands_in', 'invalid_commands', 'stale_commands', 'future_commands',
                    'overrides_in', 'invalid_overrides', 'arm_requests', 'rc_published',
                    'errors'):
            self.diag.count(key, 0)
        self.diag.set('port', 'none (dry-run)' if p.dry_run else
                      (self._port or f'waiting for {p.port_topic}'))
        self._update_diagnostics()

        self.rc_pub = self.create_publisher(TwistStamped, RC_TOPIC, qos.COMMAND)
        self.mode_pub = self.create_publisher(String, MODE_TOPIC, qos.LATCHED)
        self._command_sub = self.create_subscription(TwistStamped, COMMAND_TOPIC, self._on_command,
                                                     qos.COMMAND)
        self._override_sub = self.create_subscription(TwistStamped, OVERRIDE_TOPIC,
                                                      self._on_override, qos.COMMAND)
        self.create_subscription(Bool, ARM_TOPIC, self._on_arm, qos.COMMAND)
        if self.core is None:
            self.create_subscription(String, p.port_topic, self._on_port, qos.LATCHED)
        self.create_timer(1.0 / p.rate_hz, self._tick, clock=self.core_clock)
        self.create_timer(STATUS_PERIOD_S, self._publish_status, clock=self.core_clock)
        self.create_timer(0.5, self._update_diagnostics, clock=self.core_clock)
        self._publish_status()
        if self.core is None:
            self.get_logger().info(f'waiting for the port on {p.port_topic}'
                                   + (' (pseudo-terminals only)' if p.require_pty else ''))

    def _start_core(self, port):
        """Build the core on ``port`` (None in dry-run) and open it; fatal at start-up."""
        p = self.params
        try:
            self.core = BridgeCore.from_config(bridge_config(p, port), clock=self._seconds)
            if self._arm_request is not None:
                (self.core.arm if self._arm_request else self.core.disarm)()
            self.core.start()
        except (ValueError, LinkError) as exc:
            self.core = None
            return str(exc)
        self._port = port
        self.get_logger().info(
            'dry-run: no port is opened' if p.dry_run else
            f'{port} at {p.baudrate} baud, {p.rate_hz:g} Hz, '
            f'{"armed" if self.core.armed else "disarmed until /vehicle/arm"}'
            + (' (pseudo-terminals only)' if p.require_pty else ''))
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
        stamp_age_s = (self.get_clock().now().nanoseconds - stamp_ns) * 1e-9
        verdict = stamp_verdict(stamp_age_s, self.params.max_command_age_s)
        if verdict != 'ok':
            key, what = (('stale_commands', 'old') if verdict == 'stale_stamp'
                         else ('future_commands', 'in the future'))
            self.diag.count(key)
            self.diag.problem(f'{self._command_sub.topic_name}: stamp is '
                              f'{abs(stamp_age_s):.3f} s {what} '
                              f'(limit {self.params.max_command_age_s:g} s): neutral')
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

    def _on_override(self, msg):
        steering, throttle, _ = conv.msg_to_command(msg)
        self.diag.count('overrides_in')
        if not conv.command_is_valid(steering, throttle):
            self.diag.count('invalid_overrides')
            self.diag.problem(f'{self._override_sub.topic_name}: invalid override (steering '
                              f'{steering}, throttle {throttle}): neutral')
        if self.core is not None:
            self.core.set_override(steering, throttle)

    def _on_arm(self, msg):
        self.diag.count('arm_requests')
        if self.core is None:
            self._arm_request = bool(msg.data)   # applied once the port is known
        elif msg.data:
            self.core.arm()
        else:
            self.core.disarm()
        self.get_logger().info('armed: model commands may drive' if msg.data else 'disarmed')

    # ------------------------------------------------------------ timers

    def _tick(self):
        if self.core is not None:
            self._traced(self.core.tick())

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
            if not self._port_refused:
                self.diag.problem(f'waiting for the port on {self.params.port_topic}')
            return
        snapshot = self.core.snapshot()
        for key, value in snapshot.items():
            self.diag.set(key, value)
        decision = self.core.last_decision
        reason = decision.reason if decision is not None else 'no_tick_yet'
        self.diag.set('last_reason', reason)
        if snapshot['vehicle_mode'] == 'disconnected':
            error = snapshot.get('link_last_error') or 'waiting for the board'
            self.diag.problem(f'link {snapshot.get("link_state", "?")}: {error}')
        elif reason in _UPSTREAM_FAULTS:
            self.diag.problem(f'sending neutral: {reason}')
        else:
            self.diag.clear()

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


def main(args=None):
    """Run the serial_bridge node (``ros2 run monet_ros serial_bridge``)."""
    sys.exit(spin_node(SerialBridgeNode, args))


if __name__ == '__main__':
    main()

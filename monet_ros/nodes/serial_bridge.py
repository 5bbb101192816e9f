"""The serial bridge node: /monet/command (and a human override) -> frames to the Arduino.

Thin glue over ``monet_ros.vehicle.bridge_core.BridgeCore``: callbacks feed it, a fixed-rate
timer ticks it, SerialLink reads the port in its own thread; the board's STATUS comes back as
/rc/command and /vehicle/mode. In dry-run (replay) there is no port at all.
"""
import sys
from dataclasses import dataclass, field

from geometry_msgs.msg import TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_msgs.msg import Bool, String

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.vehicle.bridge_core import BridgeConfig, BridgeCore
from monet_ros.vehicle.link import LinkConfig, LinkError

COMMAND_TOPIC = '/monet/command'
OVERRIDE_TOPIC = '/teleop/command'
ARM_TOPIC = '/vehicle/arm'
RC_TOPIC = '/rc/command'
MODE_TOPIC = '/vehicle/mode'
# The board sends STATUS at 20 Hz; /rc/command and /vehicle/mode are checked as often.
STATUS_PERIOD_S = 0.05
# Tick reasons that mean "neutral because something upstream is wrong".
_UPSTREAM_FAULTS = ('stale', 'non_finite', 'out_of_range', 'override_non_finite',
                    'override_out_of_range')


@dataclass
class SerialBridgeParams:
    """Parameters of the serial_bridge node (read once at start-up)."""

    port: str = field(default='/dev/ttyACM0', metadata=param(
        'Serial device of the Arduino (a /dev/serial/by-id/... path survives re-enumeration)'))
    baudrate: int = field(default=115200, metadata=param(
        'Serial baud rate', range=(1200, 2000000)))
    dry_run: bool = field(default=False, metadata=param(
        'Never open a port: decisions are computed and counted, zero bytes written (replay)'))
    arm_on_start: bool = field(default=False, metadata=param(
        'Let model commands drive from the start (else publish true on /vehicle/arm)'))
    rate_hz: float = field(default=50.0, metadata=param(
        'Frames per second sent to the board, whether or not the command changed',
        range=(1.0, 500.0)))
    command_timeout_s: float = field(default=0.2, metadata=param(
        'A /monet/command older than this is stale: neutral is sent', range=(0.01, 5.0)))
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


PARAMS = SerialBridgeParams


def bridge_config(p):
    """Return the BridgeConfig (with its LinkConfig) that a SerialBridgeParams describes."""
    return BridgeConfig(
        rate_hz=p.rate_hz, command_timeout_s=p.command_timeout_s,
        override_timeout_s=p.override_timeout_s, status_timeout_s=p.status_timeout_s,
        arm_on_start=p.arm_on_start, dry_run=p.dry_run,
        link=LinkConfig(port=p.port, baudrate=p.baudrate, hello_timeout_s=p.hello_timeout_s,
                        silence_timeout_s=p.silence_timeout_s,
                        backoff_initial_s=p.backoff_initial_s, backoff_max_s=p.backoff_max_s,
                        fail_if_absent=p.fail_if_absent))


class SerialBridgeNode(Node):
    """Feeds BridgeCore from ROS, ticks it at the fixed rate, publishes what the board says."""

    def __init__(self):
        super().__init__('serial_bridge')
        try:
            self.params = p = declare_params(self, SerialBridgeParams)
        except ParameterException as exc:  # out of range, wrong type: one line, no traceback
            self._fail(f'serial_bridge: {exc}')
        sim_time = self.get_parameter('use_sim_time').value
        if sim_time and not p.dry_run:
            # Timeouts that follow /clock would stop, or stretch, when the clock pauses.
            self._fail('serial_bridge: use_sim_time is only allowed with dry_run (the timeouts '
                       'next to the motors must run on a clock that never stops)')
        # A steady clock next to the motors: a wall-clock step back must never make a stale
        # command look fresh. With sim time (dry-run replay) the node clock follows /clock.
        self.core_clock = self.get_clock() if sim_time else Clock(
            clock_type=ClockType.STEADY_TIME)
        try:
            cfg = bridge_config(p)
            self.core = BridgeCore.from_config(cfg, clock=self._seconds)
            self.core.start()
        except (ValueError, LinkError) as exc:
            self._fail(str(exc))

        self._mode = None
        self._rc_stamp = None
        self.diag = Diagnostics(self)
        for key in ('commands_in', 'invalid_commands', 'overrides_in', 'invalid_overrides',
                    'arm_requests', 'rc_published', 'errors'):
            self.diag.count(key, 0)
        self.diag.set('port', 'none (dry-run)' if p.dry_run else p.port)
        self._update_diagnostics()

        self.rc_pub = self.create_publisher(TwistStamped, RC_TOPIC, qos.COMMAND)
        self.mode_pub = self.create_publisher(String, MODE_TOPIC, qos.LATCHED)
        self.create_subscription(TwistStamped, COMMAND_TOPIC, self._on_command, qos.COMMAND)
        self.create_subscription(TwistStamped, OVERRIDE_TOPIC, self._on_override, qos.COMMAND)
        self.create_subscription(Bool, ARM_TOPIC, self._on_arm, qos.COMMAND)
        self.create_timer(1.0 / p.rate_hz, self._tick, clock=self.core_clock)
        self.create_timer(STATUS_PERIOD_S, self._publish_status, clock=self.core_clock)
        self.create_timer(0.5, self._update_diagnostics, clock=self.core_clock)
        self._publish_status()
        self.get_logger().info(
            'dry-run: no port is opened' if p.dry_run else
            f'{p.port} at {p.baudrate} baud, {p.rate_hz:g} Hz, '
            f'{"armed" if p.arm_on_start else "disarmed until /vehicle/arm"}')

    def _fail(self, message):
        self.destroy_node()
        raise StartupError(message) from None

    def _seconds(self):
        return self.core_clock.now().nanoseconds * 1e-9

    # ------------------------------------------------------------ inputs

    def _on_command(self, msg):
        steering, throttle, _ = conv.msg_to_command(msg)
        self.diag.count('commands_in')
        if not conv.command_is_valid(steering, throttle):
            # Passed on as it is: the core sends neutral for it (never a clipped value).
            self.diag.count('invalid_commands')
            self.diag.problem(f'{COMMAND_TOPIC}: invalid command (steering {steering}, '
                              f'throttle {throttle}): neutral')
        self.core.set_command(steering, throttle)

    def _on_override(self, msg):
        steering, throttle, _ = conv.msg_to_command(msg)
        self.diag.count('overrides_in')
        if not conv.command_is_valid(steering, throttle):
            self.diag.count('invalid_overrides')
            self.diag.problem(f'{OVERRIDE_TOPIC}: invalid override (steering {steering}, '
                              f'throttle {throttle}): neutral')
        self.core.set_override(steering, throttle)

    def _on_arm(self, msg):
        self.diag.count('arm_requests')
        if msg.data:
            self.core.arm()
        else:
            self.core.disarm()
        self.get_logger().info('armed: model commands may drive' if msg.data else 'disarmed')

    # ------------------------------------------------------------ timers

    def _tick(self):
        self.core.tick()

    def _publish_status(self):
        mode = self.core.vehicle_mode()
        if mode != self._mode:
            self._mode = mode
            self.mode_pub.publish(String(data=mode))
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
        return super().destroy_node()


def main(args=None):
    """Run the serial_bridge node (``ros2 run monet_ros serial_bridge``)."""
    sys.exit(spin_node(SerialBridgeNode, args))


if __name__ == '__main__':
    main()

"""Flight recorder node: the stack's last seconds in memory, a snapshot around each trigger.

Thin glue over bags/flight_recorder.py (docs/flight_recorder.md). Each stack topic of
``topics`` is subscribed raw, with the QoS kind monet_ros/topics.py gives it (the camera and
scan best effort, so the recorder never holds up their publishers), once a publisher shows its
type; every message goes to the core with its receive time on the node clock (sim time under
use_sim_time). The core's rules fire on the entropy, a hand-over (/hybrid/source leaving
MoNet), the controller's obstacle stop (its /diagnostics ``obstacle_stops``), /sim/collision,
the board entering RC override (/vehicle/mode), /vehicle/arm dropping, and ``~/snapshot``
(std_srvs/Trigger, by hand); each closed window is written as a snapshot into ``output_dir`` by
the core's writer thread, never in a callback. /diagnostics: ``buffered_bytes``, ``snapshots``,
``dropped``, ``triggers_<kind>`` and more. ``monet-ros up sim --flight-recorder DIR`` starts it.
"""
from dataclasses import dataclass, field
import sys

from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_srvs.srv import Trigger as TriggerSrv

from monet_ros import topics
from monet_ros.bags import snapshots as fmt
from monet_ros.bags.flight_recorder import FlightRecorder, FlightRecorderConfig
from monet_ros.bags.messages import typestore
from monet_ros.nodes import qos
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.conversions import message_class
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError, STOP_GRACE_S

NODE_NAME = 'flight_recorder'
SNAPSHOT_SERVICE = '~/snapshot'
CONTROLLER_NODE = 'controller'   # whose /diagnostics obstacle_stops the ttc_stop rule reads


@dataclass
class FlightRecorderParams:
    """How topics are found and how often open windows are checked (the rest: the core's)."""

    discovery_period_s: float = field(default=1.0, metadata=param(
        'How often the graph is checked for publishers of the topics not yet subscribed',
        range=(0.05, 60.0)))
    check_period_s: float = field(default=0.1, metadata=param(
        'How often an open window is checked for its end while no message arrives, and the '
        'diagnostics refreshed', range=(0.01, 10.0)))
    queue_depth: int = field(default=50, metadata=param(
        'Depth of each reliable subscription (a burst of decisions or sources is kept)',
        range=(1, 10000)))
    close_timeout_s: float = field(default=30.0, metadata=param(
        'At shutdown, wait this long for the snapshots still being written', range=(0.0, 600.0)))


PARAMS = (FlightRecorderParams, FlightRecorderConfig)


def _profile(kind, depth):
    """Return the subscription profile of a QoS kind: the stack's, reliable ones deeper."""
    if kind == 'sensor':
        return qos.SENSOR
    return qos.matching_profile(reliable=True, latched=kind in ('latched', 'tf_static'),
                                depth=depth)


class FlightRecorderNode(Node):
    """Subscribes the stack's topics raw and hands them to the flight recorder core."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = declare_params(self, FlightRecorderParams)
            config = declare_params(self, FlightRecorderConfig)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'flight_recorder: parameter: {exc}') from None
        if not config.output_dir:
            raise StartupError('flight_recorder: parameter output_dir is empty: name the folder '
                               'the snapshots go into (monet-ros up sim --flight-recorder DIR)')
        unknown = [t for t in config.topic_list if t not in topics.QOS]
        if unknown:
            raise StartupError(f'flight_recorder: parameter topics: {unknown} are not stack '
                               'topics (monet_ros/topics.py)')
        self._diag = Diagnostics(self)
        # Its orderly stop waits up to close_timeout_s for the snapshots being written: the
        # runner's stop watchdog (runner.STOP_GRACE_S) must not cut that short.
        self.stop_grace_s = self.params.close_timeout_s + STOP_GRACE_S
        namespace = self.get_namespace().rstrip('/')
        try:
            self.core = FlightRecorder(config, qos_kinds=topics.QOS,
                                       controller_id=f'{namespace}/{CONTROLLER_NODE}',
                                       on_error=lambda text: self._diag.problem(text, ERROR))
        except OSError as exc:
            raise StartupError(f'flight_recorder: output_dir {config.output_dir}: {exc}') \
                from None
        self._pending = {name: self.resolve_topic_name(name) for name in config.topic_list}
        self._subs = {}
        self._reported = 0
        self._clock_jumps = ClockJumpWatch(self, self.core.clear, diagnostics=self._diag)
        self.create_service(TriggerSrv, SNAPSHOT_SERVICE, self._on_snapshot)
        self.create_timer(self.params.discovery_period_s, self._discover)
        self.create_timer(self.params.check_period_s, self._check)
        self._check()
        self._discover()
        enabled = ', '.join(t for t in fmt.TRIGGERS if t in config.trigger_set) or 'none'
        self.get_logger().info(
            f'keeping the last {config.before_s:g} s (at most {config.max_buffer_mb:g} MiB) of '
            f'{len(config.topic_list)} topics; a snapshot of {config.before_s:g} s before to '
            f'{config.after_s:g} s after each trigger ({enabled}) goes into {config.output_dir}')

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _discover(self):
        if not self._pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for name, resolved in list(self._pending.items()):
            types = graph.get(resolved)
            if not types:
                continue
            if len(types) != 1 or types[0] not in typestore().types:
                self._pending.pop(name)
                self._diag.problem(f'not keeping {resolved}: types {types}')
                continue
            msgtype = types[0]
            try:
                cls = message_class(msgtype)
            except ValueError as exc:
                self._pending.pop(name)
                self._diag.problem(f'not keeping {resolved}: {exc}')
                continue
            self._pending.pop(name)
            self._subs[name] = self.create_subscription(
                cls, resolved, self._callback(name, msgtype),
                _profile(topics.QOS[name], self.params.queue_depth), raw=True)
        self._diag.set('topics', len(self._subs))

    def _callback(self, name, msgtype):
        on_message, now_ns = self.core.on_message, self._now_ns

        def callback(data):
            for trigger in on_message(name, msgtype, data, now_ns()):
                self._log_trigger(trigger)
        return callback

    def _log_trigger(self, trigger):
        self.get_logger().info(f'trigger {trigger.kind}: {trigger.detail}')

    def _on_snapshot(self, request, response):
        trigger = self.core.trigger('manual', self._now_ns(), f'{SNAPSHOT_SERVICE} called')
        response.success = trigger is not None
        if trigger is None:
            response.message = 'the manual trigger is off (parameter triggers)'
        else:
            self._log_trigger(trigger)
            response.message = (f'snapshot window around {trigger.t_ns} ns opened (or '
                                'extended)')
        return response

    def _check(self):
        self.core.tick(self._now_ns())
        for key, value in self.core.stats().items():
            self._diag.set(key, value)
        written = list(self.core.writer.written)
        for path in written[self._reported:]:
            self.get_logger().info(f'wrote snapshot {path}')
        self._reported = len(written)

    def destroy_node(self):
        """Close the open window, wait for the writer, then destroy the node."""
        core = getattr(self, 'core', None)
        if core is not None:
            if not core.close(self._now_ns(), timeout=self.params.close_timeout_s):
                print(f'[ERROR] flight_recorder: snapshots still being written after '
                      f'{self.params.close_timeout_s:g} s', file=sys.stderr, flush=True)
            for path in core.writer.written[self._reported:]:
                print(f'[INFO] flight_recorder: wrote snapshot {path}', flush=True)
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros flight_recorder --ros-args -p output_dir:=DIR``."""
    sys.exit(spin_node(FlightRecorderNode, args))


if __name__ == '__main__':
    main()

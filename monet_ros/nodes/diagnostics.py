"""A small /diagnostics publisher: counters, rates and the latest error of one node."""
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration

from monet_ros import topics
from monet_ros.nodes import qos

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


class Diagnostics:
    """Counts events and publishes them once per period as one DiagnosticStatus."""

    def __init__(self, node, *, name=None, period_s=1.0):
        self._node = node
        self._name = name or node.get_name()
        # Absolute in every namespace, as ROS has it (one /diagnostics for the aggregator);
        # hardware_id, the node's fully qualified name, tells two cars' nodes apart.
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        self._counts = {}
        self._values = {}
        self._level = OK
        self._message = 'ok'
        self._held = {}
        self._last_count = {}
        self._last_time = time.monotonic()
        self._timer = node.create_timer(period_s, self.publish)

    def count(self, key, n=1):
        """Add ``n`` to counter ``key`` (rates are derived per publish period)."""
        self._counts[key] = self._counts.get(key, 0) + n

    def set(self, key, value):
        """Report a value as it is (a latency, a mode, a file name)."""
        self._values[key] = value

    def problem(self, message, level=WARN, *, log=True):
        """Record a problem, reported until ``clear()``; logged now unless ``log`` is false."""
        self._level = max(self._level, level)
        self._message = message
        self.count('errors')
        if log:
            self._node.get_logger().warning(message, throttle_duration_sec=1.0)

    def clear(self):
        """Return to OK once the problem is gone."""
        self._level = OK
        self._message = 'ok'

    def hold(self, key, message, level=ERROR):
        """Report a standing condition under ``key`` (an input absent) until ``release(key)``.

        ``clear()`` leaves it, so one input's good message does not hide another's fault
        (nodes/input_watch.py); not logged here. The status shows the worst level of the
        node's problem and every held condition, and their messages joined.
        """
        self._held[key] = (level, message)

    def release(self, key):
        """End the condition held under ``key`` (no-op if none)."""
        self._held.pop(key, None)

    @property
    def level(self):
        """The level the next publish reports."""
        return self._status()[0]

    def _status(self):
        level, messages = self._level, []
        # Worst first; levels are bytes in rclpy and compare as such.
        for held_level, message in sorted(self._held.values(), key=lambda lm: lm[0],
                                          reverse=True):
            level = max(level, held_level)
            messages.append(message)
        if self._level != OK or not messages:
            messages.append(self._message)
        return level, '; '.join(messages)

    @property
    def publisher(self):
        """Return the /diagnostics publisher, to wait for its acknowledgements at exit."""
        return self._pub

    def counter(self, key):
        """Return the value of counter ``key`` (0 if never counted)."""
        return self._counts.get(key, 0)

    def publish_final(self):
        """Stop the timer and publish the last status.

        For a node about to shut its context down itself (the sim's exit_when_done, replay at
        its bag's end), whose timer would otherwise publish into the context as it goes (a
        FATAL line in the log; test_up_sim's hybrid run on a loaded machine).
        """
        self._timer.cancel()
        self.publish()

    def publish_last(self, ack_timeout_s=1.0):
        """At a node's stop: publish its last status and wait for the listeners' acknowledgement.

        For a node stopped by a signal whose threads counted past its last timer tick: on bag
        time the timer stops with /clock at the replay's end, while a loaded host's worker may
        still decide the last frames, and ``up``'s summary (each node's last status) would miss
        them. Call it once those threads have stopped. Return whether every listener
        acknowledged; a context already shut down publishes nothing (False).
        """
        if not self._node.context.ok():
            return False
        self.publish_final()
        return self._pub.wait_for_all_acked(Duration(seconds=ack_timeout_s))

    def publish(self):
        """Publish the status now (also runs on the timer)."""
        now = time.monotonic()
        dt = max(now - self._last_time, 1e-9)
        values = []
        for key, n in sorted(self._counts.items()):
            values.append(KeyValue(key=key, value=str(n)))
            rate = (n - self._last_count.get(key, 0)) / dt
            values.append(KeyValue(key=f'{key}_per_s', value=f'{rate:.2f}'))
        for key, v in sorted(self._values.items()):
            values.append(KeyValue(key=key, value=str(v)))
        self._last_count = dict(self._counts)
        self._last_time = now
        level, message = self._status()
        status = DiagnosticStatus(level=level, name=self._name, message=message,
                                  hardware_id=self._node.get_fully_qualified_name(),
                                  values=values)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)

"""Test harness for node contract tests: real node processes over real DDS on loopback.

``NodeProcess`` starts ``python -m monet_ros.nodes.<name>`` in its own process group and always
stops it (SIGINT, then SIGKILL) when the ``with`` block ends, also on failure. ``Probe`` is an
in-process rclpy node in a private context that publishes inputs and collects outputs;
``probe.subscribe_diagnostics()`` and ``diagnostic`` / ``diagnostic_value`` / ``diagnostics``
read the nodes' /diagnostics (monet_ros/nodes/diagnostics.py: one DiagnosticStatus a message,
named after its node, counters cumulative). The environment (ROS_DOMAIN_ID,
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) comes from conftest, a domain per xdist worker.
"""
import os
import resource
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.executors import SingleThreadedExecutor

from monet_ros.nodes import qos

DIAGNOSTICS = '/diagnostics'


class NodeProcess:
    """A node started as its own process; ``with NodeProcess('camera', params={...}) as p:``.

    ``ros_args`` go right after ``--ros-args``, e.g. ``('-r', '__ns:=/car1')`` for a namespace.
    """

    def __init__(self, name, *, params=None, params_file=None, args=(), env=None, cmd=None,
                 ros_args=()):
        self.name = name
        if cmd is None:
            cmd = [sys.executable, '-m', f'monet_ros.nodes.{name}', *args, '--ros-args',
                   *ros_args]
            if params_file:
                cmd += ['--params-file', str(params_file)]
            for key, value in (params or {}).items():
                cmd += ['-p', f'{key}:={_param_text(value)}']
        self.cmd = list(cmd)
        self.env = dict(os.environ, PYTHONUNBUFFERED='1', **(env or {}))
        self.proc = None
        self._output = []
        self._reader = None

    def __enter__(self):
        if os.environ.get('MONET_TEST_SLOW') == '0':
            raise RuntimeError(f'{self.name}: a test that starts a node process is marked '
                               '@pytest.mark.slow (make test-fast leaves those out)')
        self.proc = subprocess.Popen(self.cmd, env=self.env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        return self

    def _drain(self):
        for line in self.proc.stdout:
            self._output.append(line)

    @property
    def output(self):
        """Everything the process printed so far."""
        return ''.join(self._output)

    def alive(self):
        """Whether the process is still running."""
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout):
        """Wait for the process to exit by itself; return its exit code (None on timeout)."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout=10.0):
        """SIGINT the process group, then SIGKILL it if it does not exit; return the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=timeout)
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        return self.proc.returncode

    def __exit__(self, *exc):
        self.stop()
        return False


def fifo_permitted(priority):
    """Whether a process started here may take SCHED_FIFO ``priority`` (root, or an rtprio
    limit that allows it): the node tests of ``realtime_priority`` check the refusal otherwise.
    """
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or soft >= priority


def _param_text(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_param_text(v) for v in value) + ']'
    if value == '':
        return "''"
    return str(value)


class Probe:
    """An in-process test node in its own rclpy context, spun on a background thread."""

    def __init__(self, name='probe'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received = {}
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(self, msg_type, topic, qos):
        """Collect every message on ``topic`` into ``self.received[topic]``."""
        self.received.setdefault(topic, [])

        def callback(msg):
            with self._lock:
                self.received[topic].append(msg)
        return self.node.create_subscription(msg_type, topic, callback, qos)

    def publisher(self, msg_type, topic, qos):
        """Return a publisher on ``topic``."""
        return self.node.create_publisher(msg_type, topic, qos)

    def subscribe_diagnostics(self, topic=DIAGNOSTICS):
        """Collect /diagnostics (as the nodes publish it) for ``diagnostic`` and the others."""
        return self.subscribe(DiagnosticArray, topic, qos.DIAGNOSTICS)

    def messages(self, topic):
        """A snapshot of what arrived on ``topic``."""
        with self._lock:
            return list(self.received.get(topic, []))

    def wait_for(self, predicate, timeout, poll=0.05):
        """Wait until ``predicate()`` is true; return whether it became true in time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll)
        return bool(predicate())

    def wait_quiet(self, topic, quiet_s=1.0, timeout=30.0):
        """Wait until nothing new came on ``topic`` for ``quiet_s`` (what was in flight landed).

        At least ``quiet_s``, as the fixed sleep it replaces; longer while messages still come
        (a loaded host spins the probe late), up to ``timeout``. Return whether it went quiet.
        """
        deadline = time.monotonic() + timeout
        count, since = len(self.messages(topic)), time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            now = len(self.messages(topic))
            if now != count:
                count, since = now, time.monotonic()
            elif time.monotonic() - since >= quiet_s:
                return True
        return False

    def wait_for_messages(self, topic, count=1, timeout=20.0):
        """Wait for ``count`` messages on ``topic``; return them (possibly fewer on timeout)."""
        self.wait_for(lambda: len(self.messages(topic)) >= count, timeout)
        return self.messages(topic)

    def close(self):
        """Stop spinning and shut the private context down."""
        self._running = False
        self._thread.join(timeout=2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class Status:
    """One DiagnosticStatus of a node: ``level`` an int (rclpy gives a byte), ``values`` a dict."""

    def __init__(self, status):
        self.msg = status   # the DiagnosticStatus itself (its level a byte, as rclpy has it)
        level = status.level
        self.level = ord(level) if isinstance(level, bytes) else int(level)
        self.name, self.message, self.hardware_id = status.name, status.message, status.hardware_id
        self.values = {kv.key: kv.value for kv in status.values}

    def __repr__(self):
        return (f'Status({self.name!r}, level={self.level}, message={self.message!r}, '
                f'values={self.values!r})')


def diagnostics(probe, name, topic=DIAGNOSTICS):
    """Every status of node ``name`` that ``probe`` received on ``topic``, oldest first."""
    return [Status(s) for msg in probe.messages(topic) for s in msg.status if s.name == name]


def diagnostic(probe, name, topic=DIAGNOSTICS):
    """The newest status of node ``name`` (a ``Status``), or None before the first."""
    for msg in reversed(probe.messages(topic)):
        for s in msg.status:
            if s.name == name:
                return Status(s)
    return None


def diagnostic_value(probe, name, key, default=None, topic=DIAGNOSTICS):
    """The value (text) of ``key`` in the newest status of ``name`` that has it, or ``default``."""
    for msg in reversed(probe.messages(topic)):
        for s in msg.status:
            if s.name == name:
                for kv in s.values:
                    if kv.key == key:
                        return kv.value
    return default


def diagnostic_count(probe, name, key, topic=DIAGNOSTICS):
    """Counter ``key`` of node ``name`` as an int (its newest value; 0 before any)."""
    return int(diagnostic_value(probe, name, key, 0, topic))

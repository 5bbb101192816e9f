"""Test harness for node contract tests: real node processes over real DDS on loopback.

``NodeProcess`` starts ``python -m monet_ros.nodes.<name>`` in its own process group and always
stops it (SIGINT, then SIGKILL) when the ``with`` block ends, also on failure. ``Probe`` is an
in-process rclpy node in a private context that publishes inputs and collects outputs.
The environment (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) comes from conftest.
"""
import os
import signal
import subprocess
import sys
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor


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

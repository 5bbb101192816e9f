"""Per-message timestamps for ``monet-ros bench`` (its stack section); off unless asked for.

A node given a ``trace_file`` appends one line per event: ``<event> <stamp_ns> <t_ns>``, where
``stamp_ns`` is the camera frame's header stamp (the key that follows a frame from the camera
to the serial write) and ``t_ns`` is ``time.monotonic_ns()``, CLOCK_MONOTONIC: one clock for
every process on the machine. monet_ros/bench/stack.py (``read_trace``) reads the files back.
Events: sim/camera ``due``, ``publish``; monet ``receive``, ``command`` and the refusals
(``stale``, ``no_map``, ``rejected``, ``invalid``); serial_bridge ``receive``, ``write``.

Off (no file), a node keeps ``None`` in place of a Trace and pays one ``is not None`` test.
"""
import threading
import time

from monet_ros.nodes.runner import StartupError

# Buffered lines go to the file at least this often, so a reader sees a live run's progress.
FLUSH_PERIOD_S = 0.5


class Trace:
    """An append-only event file shared by the node's threads (writes are serialised)."""

    def __init__(self, path):
        # Line per event; the file is opened once and kept (a 30 Hz stack writes ~100 lines/s).
        self.path = str(path)
        self._file = open(self.path, 'a', encoding='ascii')
        self._lock = threading.Lock()
        self._next_flush = time.monotonic() + FLUSH_PERIOD_S
        self.events = 0

    @classmethod
    def open(cls, path, node_name):
        """Return a Trace on ``path``, or None when ``path`` is empty (tracing off).

        An unwritable path is a StartupError naming the node and the file.
        """
        if not path:
            return None
        try:
            return cls(path)
        except OSError as exc:
            raise StartupError(f'{node_name}: cannot open trace_file {path}: '
                               f'{exc.strerror or exc}') from None

    def event(self, kind, stamp_ns, t_ns=None):
        """Record ``kind`` for the frame stamped ``stamp_ns`` at ``t_ns`` (default: now)."""
        t_ns = time.monotonic_ns() if t_ns is None else t_ns
        with self._lock:
            if self._file is None:
                return
            self._file.write(f'{kind} {int(stamp_ns)} {int(t_ns)}\n')
            self.events += 1
            now = time.monotonic()
            if now >= self._next_flush:
                self._file.flush()
                self._next_flush = now + FLUSH_PERIOD_S

    def close(self):
        """Flush and close the file; later events are ignored."""
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

"""Drop-oldest hand-off between threads: a one-item slot and a worker that processes the newest.

ROS-free, shared by the capture core and the nodes: a callback or a capture thread puts the
newest input, and an older one nobody took yet is dropped and counted (camera_calibration's
``BufferQueue`` with size 1). Callbacks therefore never block on the work.
"""
import threading
import time


class LatestSlot:
    """Holds at most one item: ``put`` replaces it, ``get`` takes it (the newest)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item = None
        self._full = False
        self._closed = False
        self.dropped = 0
        self.taken = 0

    def put(self, item):
        """Store ``item``; return True if it replaced one that was never taken (a drop).

        Does nothing (returns False) once the slot is closed.
        """
        with self._cond:
            if self._closed:
                return False
            dropped = self._full
            if dropped:
                self.dropped += 1
            self._item = item
            self._full = True
            self._cond.notify_all()
            return dropped

    def wait_empty(self, timeout=None):
        """Wait until the item was taken (a source that can wait, such as a file, loses none).

        Returns True when the slot is empty and open, False on timeout or when closed.
        """
        with self._cond:
            self._cond.wait_for(lambda: not self._full or self._closed, timeout)
            return not self._full and not self._closed

    def get(self, timeout=0.0):
        """Take the newest item, waiting up to ``timeout`` s (None: forever); None if none."""
        with self._cond:
            if timeout is None or timeout > 0:
                self._cond.wait_for(lambda: self._full or self._closed, timeout)
            if not self._full:
                return None
            item, self._item, self._full = self._item, None, False
            self.taken += 1
            self._cond.notify_all()
            return item

    @property
    def closed(self):
        """Whether close() was called."""
        return self._closed

    def close(self):
        """Wake every waiter; later puts are refused and gets return what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class LatestWorker:
    """One thread running ``process(item)`` on the newest submitted item.

    ``submit`` never blocks. An exception from ``process`` is passed to ``on_error(exc, item)``
    (the node turns it into a diagnostic) and the worker goes on with the next item.
    """

    def __init__(self, process, *, name='worker', on_error=None):
        self._process = process
        self._on_error = on_error
        self._slot = LatestSlot()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.processed = 0
        self.errors = 0
        self.busy_s = 0.0       # total time spent in process()
        self.last_duration_s = 0.0

    @property
    def dropped(self):
        """Items replaced by a newer one before the worker took them."""
        return self._slot.dropped

    def start(self):
        """Start the thread; returns self."""
        self._thread.start()
        return self

    def submit(self, item):
        """Hand ``item`` over; return True if an older, unprocessed item was dropped."""
        return self._slot.put(item)

    def _run(self):
        while not self._stop.is_set():
            item = self._slot.get(timeout=0.1)
            if item is None:
                if self._slot.closed:
                    return
                continue
            t0 = time.perf_counter()
            try:
                self._process(item)
            except Exception as exc:  # noqa: BLE001 - reported, the worker must survive
                self.errors += 1
                if self._on_error is not None:
                    self._on_error(exc, item)
            self.last_duration_s = time.perf_counter() - t0
            self.busy_s += self.last_duration_s
            self.processed += 1

    def stop(self, timeout=2.0):
        """Stop after the item in progress; pending items are discarded."""
        self._stop.set()
        self._slot.close()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)

"""The flight recorder's core: the last seconds of the stack in memory, a snapshot per trigger.

ROS-free (docs/flight_recorder.md). ``FlightRecorder.on_message`` takes every message the node
receives (topic as the stack names it, type, raw CDR, receive time on the node clock) into a
``RingBuffer`` bounded in bytes and seconds (oldest dropped first), feeds the few trigger topics
to ``TriggerRules`` (pure rules over the stream), and opens a ``Window`` of
[t - before_s, t + after_s] around each trigger (starting no earlier than the last snapshot
ended, so no message is in two). A trigger while a window is open extends it
(at most ``max_window_s`` after its first trigger) instead of starting a second snapshot. A
window that has closed goes to a writer thread of its own (``SnapshotWriter``, through
bags.writer.BagWriter, MCAP), so the caller never waits on the disk; when the writer falls
behind by ``max_pending`` snapshots the next one is dropped and counted.

The snapshot format (name, custom_data keys) is bags/snapshots.py's.
"""
import collections
from dataclasses import dataclass, field
import math
import pathlib
import threading
import typing

from monet_ros import topics
from monet_ros.bags import snapshots as fmt
from monet_ros.bags.messages import BagError, deserialize
from monet_ros.bags.writer import BagWriter, QOS_PROFILES, WriterConfig
from monet_ros.configio import field_param as _param

MB = 1024 * 1024
# The stack's topics the recorder keeps by default: sensors, pose, map and route, every command,
# the decisions and their entropy, the arbiter's source, arming, the board's mode, the model's
# hash, the sim's collisions and /diagnostics (the controller's obstacle stops).
DEFAULT_TOPICS = (
    topics.CAMERA, topics.CAMERA_INFO, topics.SCAN, topics.POSE, topics.ODOMETRY,
    topics.TF_STATIC, topics.MAP, topics.GOAL, topics.PATH, topics.COMMAND, topics.LATENT,
    topics.MODEL_SHA256, topics.PROBABILITIES, topics.ENTROPY, topics.LABEL, topics.CLASSES,
    topics.CONTROLLER_COMMAND, topics.HYBRID_COMMAND, topics.HYBRID_SOURCE,
    topics.TELEOP_COMMAND, topics.ARM, topics.RC_COMMAND, topics.VEHICLE_MODE,
    topics.SIM_COLLISION, topics.DIAGNOSTICS)
# The topics each rule reads, and the type it decodes them as.
TRIGGER_TOPICS = {
    topics.ENTROPY: 'std_msgs/msg/Float32',
    topics.HYBRID_SOURCE: 'std_msgs/msg/String',
    topics.VEHICLE_MODE: 'std_msgs/msg/String',
    topics.ARM: 'std_msgs/msg/Bool',
    topics.SIM_COLLISION: 'std_msgs/msg/Bool',
    topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    topics.MODEL_SHA256: 'std_msgs/msg/String',
}
# The trigger each topic is decoded for (the model hash always: every snapshot carries it).
TRIGGER_OF = {topics.ENTROPY: 'entropy', topics.HYBRID_SOURCE: 'handover',
              topics.VEHICLE_MODE: 'rc_override', topics.ARM: 'disarm',
              topics.SIM_COLLISION: 'collision', topics.DIAGNOSTICS: 'ttc_stop'}
RC_OVERRIDE_MODE = 'rc_override'   # /vehicle/mode while the RC switch has the car
MONET_SOURCE = 'monet'             # /hybrid/source '<source>: <why>' while MoNet drives
OBSTACLE_STOPS = 'obstacle_stops'  # the controller's /diagnostics counter (docs/control.md)
DETAIL_MAX = 200                   # characters of a trigger's one-line detail


@dataclass
class FlightRecorderConfig:
    """What is kept, the window around a trigger, the bounds, and which triggers fire."""

    output_dir: str = field(default='', metadata=_param(
        'Folder the snapshots are written into (created if missing; required)'))
    topics: str = field(default=','.join(DEFAULT_TOPICS), metadata=_param(
        "Comma-separated stack topics kept in memory (relative: in the node's namespace)"))
    triggers: str = field(default=','.join(fmt.TRIGGERS), metadata=_param(
        'Comma-separated triggers that write a snapshot: ' + ', '.join(fmt.TRIGGERS)))
    before_s: float = field(default=10.0, metadata=_param(
        'A snapshot starts this long before its trigger (the memory window), s', (0.0, 600.0)))
    after_s: float = field(default=5.0, metadata=_param(
        'A snapshot ends this long after its (last merged) trigger, s', (0.0, 600.0)))
    max_window_s: float = field(default=60.0, metadata=_param(
        'A window is never extended past this long after its first trigger, s '
        '(>= after_s)', (0.0, 3600.0)))
    max_buffer_mb: float = field(default=256.0, metadata=_param(
        'Memory for the last before_s seconds, MiB (the oldest messages go first)',
        (1.0, 65536.0)))
    max_snapshot_mb: float = field(default=512.0, metadata=_param(
        'Memory one snapshot may hold while open and queued, MiB (later messages are dropped '
        'and counted)', (1.0, 65536.0)))
    max_pending: int = field(default=3, metadata=_param(
        'Closed snapshots that may wait for the disk; a further one is dropped and counted',
        (1, 100)))
    entropy_threshold: float = field(default=1.2, metadata=_param(
        'entropy trigger: decision entropy (nats) above this ...', (0.0, 10.0)))
    entropy_hold_s: float = field(default=0.5, metadata=_param(
        '... for at least this long, s (one trigger per excursion above the threshold)',
        (0.0, 600.0)))
    fsync: bool = field(default=True, metadata=_param(
        'A closed snapshot also survives power loss (fsync; the writer thread waits, not the '
        'callbacks)'))

    def __post_init__(self):
        unknown = [t for t in self.trigger_set if t not in fmt.TRIGGERS]
        if unknown:
            raise ValueError(f'flight_recorder: unknown trigger(s) {unknown}; known: '
                             f'{", ".join(fmt.TRIGGERS)}')
        if self.max_window_s < self.after_s:
            raise ValueError(f'flight_recorder: max_window_s ({self.max_window_s}) must be at '
                             f'least after_s ({self.after_s})')
        for name in ('before_s', 'after_s', 'entropy_hold_s', 'max_buffer_mb',
                     'max_snapshot_mb'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'flight_recorder: {name} must be finite and >= 0, got {value}')

    @property
    def trigger_set(self):
        """The enabled triggers, a frozenset of names."""
        return frozenset(t.strip() for t in self.triggers.split(',') if t.strip())

    @property
    def topic_list(self):
        """The kept topics, in order, without repeats."""
        return tuple(dict.fromkeys(t.strip() for t in self.topics.split(',') if t.strip()))


class Entry(typing.NamedTuple):
    """One received message: the stack's topic name, its type, receive time (ns), CDR bytes."""

    topic: str
    msgtype: str
    t_ns: int
    raw: bytes


class RingBuffer:
    """The newest messages, at most ``max_bytes`` of CDR and ``keep_ns`` older than the newest."""

    def __init__(self, max_bytes, keep_ns):
        self.max_bytes = int(max_bytes)
        self.keep_ns = int(keep_ns)
        self._entries = collections.deque()
        self.bytes = 0
        self.evicted = 0

    def __len__(self):
        return len(self._entries)

    def append(self, entry):
        """Add ``entry`` (the newest) and drop the oldest past either bound."""
        self._entries.append(entry)
        self.bytes += len(entry.raw)
        oldest_kept = entry.t_ns - self.keep_ns
        while self._entries and (self.bytes > self.max_bytes
                                 or self._entries[0].t_ns < oldest_kept):
            gone = self._entries.popleft()
            self.bytes -= len(gone.raw)
            self.evicted += 1

    def since(self, start_ns):
        """Return the entries received at or after ``start_ns``, oldest first."""
        return [e for e in self._entries if e.t_ns >= start_ns]

    def clear(self):
        """Forget everything (a clock that jumped back)."""
        self._entries.clear()
        self.bytes = 0


class Trigger(typing.NamedTuple):
    """A rule that fired: its name, time (ns, the stream's clock) and one line on why."""

    kind: str
    t_ns: int
    detail: str


def _one_line(text):
    text = ' '.join(str(text).split())
    return text if len(text) <= DETAIL_MAX else text[:DETAIL_MAX - 3] + '...'


class EntropyRule:
    """Fires once when the entropy has stayed above ``threshold`` for ``hold_s``.

    A non-finite entropy counts as above (the arbiter counts it as uncertain). The rule re-arms
    when a value at or below the threshold arrives.
    """

    def __init__(self, threshold, hold_s):
        self.threshold = float(threshold)
        self.hold_ns = int(round(hold_s * 1e9))
        self._since = None
        self._fired = False

    def update(self, value, t_ns):
        """Take one entropy value; return a Trigger or None."""
        value = float(value)
        if math.isfinite(value) and value <= self.threshold:
            self._since, self._fired = None, False
            return None
        if self._since is None:
            self._since = t_ns
        held = t_ns - self._since
        if self._fired or held < self.hold_ns:
            return None
        self._fired = True
        return Trigger('entropy', t_ns, f'entropy {value:.2f} above {self.threshold:.2f} for '
                                        f'{held / 1e9:.2f} s')

    def reset(self):
        """Forget the current excursion."""
        self._since, self._fired = None, False


def source_of(text):
    """Return the source of a /hybrid/source text '<source>: <why>'."""
    return str(text).split(':', 1)[0].strip()


def handover(previous_text, text, t_ns):
    """Return a hand-over Trigger when /hybrid/source leaves MoNet (for the controller or none)."""
    if previous_text is None or source_of(previous_text) != MONET_SOURCE:
        return None
    if source_of(text) == MONET_SOURCE:
        return None
    return Trigger('handover', t_ns, _one_line(f'{MONET_SOURCE} -> {text}'))


def rc_override(previous_mode, mode, t_ns):
    """Return a Trigger when the board enters RC override (/vehicle/mode)."""
    if mode != RC_OVERRIDE_MODE or previous_mode == RC_OVERRIDE_MODE:
        return None
    return Trigger('rc_override', t_ns, f'vehicle mode {previous_mode or "unknown"} -> {mode}')


def disarm(previous_arm, arm, t_ns):
    """Return a Trigger when /vehicle/arm drops from true to false."""
    if previous_arm is True and arm is False:
        return Trigger('disarm', t_ns, '/vehicle/arm true -> false')
    return None


def collision(previous, value, t_ns):
    """Return a Trigger when the sim's /sim/collision turns true."""
    if value is True and previous is not True:
        return Trigger('collision', t_ns, 'sim reported a collision')
    return None


def ttc_stop(previous_count, count, t_ns):
    """Return a Trigger when the controller's obstacle_stops rises (its obstacle stop rule)."""
    if previous_count is None or count <= previous_count:
        return None
    return Trigger('ttc_stop', t_ns, f'controller obstacle stops {previous_count} -> {count}')


class TriggerRules:
    """The rules over the decoded trigger topics; ``update`` returns the Triggers that fired.

    ``controller_id`` is the controller's fully qualified node name (its /diagnostics
    hardware_id), so another car's controller on the same domain does not count.
    """

    def __init__(self, config, *, controller_id='/controller'):
        self.enabled = config.trigger_set
        self.controller_id = controller_id
        self.entropy = EntropyRule(config.entropy_threshold, config.entropy_hold_s)
        self.model_sha256 = ''
        self._last = {}

    def _swap(self, key, value):
        previous = self._last.get(key)
        self._last[key] = value
        return previous

    def update(self, topic, msg, t_ns):
        """Take one decoded message of a trigger topic; return a list of Triggers."""
        fired = []
        if topic == topics.ENTROPY:
            fired.append(self.entropy.update(msg.data, t_ns))
        elif topic == topics.HYBRID_SOURCE:
            fired.append(handover(self._swap('source', msg.data), msg.data, t_ns))
        elif topic == topics.VEHICLE_MODE:
            fired.append(rc_override(self._swap('mode', msg.data), msg.data, t_ns))
        elif topic == topics.ARM:
            fired.append(disarm(self._swap('arm', bool(msg.data)), bool(msg.data), t_ns))
        elif topic == topics.SIM_COLLISION:
            fired.append(collision(self._swap('collision', bool(msg.data)), bool(msg.data),
                                   t_ns))
        elif topic == topics.MODEL_SHA256:
            self.model_sha256 = str(msg.data)
        elif topic == topics.DIAGNOSTICS:
            for status in msg.status:
                if status.hardware_id != self.controller_id:
                    continue
                for kv in status.values:
                    if kv.key == OBSTACLE_STOPS:
                        try:
                            count = int(kv.value)
                        except ValueError:
                            continue
                        fired.append(ttc_stop(self._swap('stops', count), count, t_ns))
        return [t for t in fired if t is not None and t.kind in self.enabled]

    @property
    def overriding(self):
        """Whether the last /vehicle/mode said rc_override (a person has the car)."""
        return 'rc_override' in self.enabled and self._last.get('mode') == RC_OVERRIDE_MODE

    def reset(self):
        """Forget what was seen (a clock that jumped back); the model hash is kept."""
        self._last.clear()
        self.entropy.reset()


@dataclass
class Window:
    """An open snapshot: its triggers, its span and the messages in it so far."""

    seq: int
    triggers: list
    start_ns: int
    end_ns: int
    limit_ns: int
    entries: list
    bytes: int = 0
    dropped: int = 0
    model_sha256: str = ''
    before_s: float = 0.0

    @property
    def first(self):
        """The trigger that opened it."""
        return self.triggers[0]


class SnapshotWriter:
    """Writes closed Windows as snapshot bags on its own thread; ``submit`` never waits.

    The folder is created at once (an OSError here, not at the first trigger).
    """

    def __init__(self, folder, *, max_pending, fsync=True, qos_kinds=None, on_error=None):
        self.folder = pathlib.Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.max_pending = int(max_pending)
        self.fsync = fsync
        self.qos_kinds = dict(qos_kinds or {})
        self._on_error = on_error
        self._queue = collections.deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._busy = False
        self.written = []       # paths of the snapshots written, in order
        self.failed = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name='flight-recorder-writer',
                                        daemon=True)
        self._thread.start()

    @property
    def pending(self):
        """Snapshots queued or being written."""
        with self._cond:
            return len(self._queue) + int(self._busy)

    def submit(self, window):
        """Queue ``window``; return False (and count it) when ``max_pending`` already wait."""
        with self._cond:
            if self._stopping or len(self._queue) + int(self._busy) >= self.max_pending:
                self.dropped += 1
                return False
            self._queue.append(window)
            self._cond.notify_all()
            return True

    def _run(self):
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._stopping)
                if not self._queue:
                    return
                window = self._queue.popleft()
                self._busy = True
            try:
                path = self.write(window)
                with self._cond:
                    self.written.append(path)
            except (BagError, OSError) as exc:
                self.failed += 1
                if self._on_error is not None:
                    self._on_error(f'snapshot {window.first.kind} #{window.seq}: {exc}')
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def path_for(self, window):
        """Return the snapshot's directory: the first free ``<UTC>_<trigger>_<seq>`` there."""
        seq = window.seq
        while True:
            path = self.folder / fmt.snapshot_name(window.first.t_ns, window.first.kind, seq)
            if not path.exists():
                return path
            seq += 1

    def write(self, window):
        """Write ``window`` as a closed snapshot bag now (calling thread); return its path."""
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.path_for(window)
        first = window.first
        config = WriterConfig(storage='mcap', fsync=self.fsync, flush_period_s=3600.0)
        with BagWriter(path, config=config) as bag:
            for entry in window.entries:
                name = topics.absolute(entry.topic)
                if name not in bag.topics:
                    kind = self.qos_kinds.get(entry.topic)
                    bag.add_topic(name, entry.msgtype, kind if kind in QOS_PROFILES else None)
                bag.write(name, entry.t_ns, entry.raw)
            after_s = (window.end_ns - first.t_ns) / 1e9
            custom = {fmt.TRIGGER: first.kind, fmt.TRIGGER_TIME_NS: str(first.t_ns),
                      fmt.BEFORE_S: f'{window.before_s:g}', fmt.AFTER_S: f'{after_s:g}',
                      fmt.MODEL_SHA256: window.model_sha256, fmt.DETAIL: first.detail,
                      fmt.TRIGGERS_KEY: ','.join(t.kind for t in window.triggers)}
            for key, value in custom.items():
                bag.set_custom_data(key, value)
        return path

    def close(self, timeout=None):
        """Write what is queued, then stop the thread; return whether it finished in time."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()


class FlightRecorder:
    """The ring buffer, the rules and the windows; thread-safe, and never waits on the disk.

    ``qos_kinds`` maps a stack topic to its QoS kind (topics.QOS): the latched ones' last
    message before a window is written at the window's start, so a snapshot holds the model
    hash, route, source and board mode it began with. ``writer`` defaults to a SnapshotWriter
    into ``config.output_dir``.
    """

    def __init__(self, config, *, qos_kinds=None, controller_id='/controller', writer=None,
                 on_error=None):
        self.config = config
        self.qos_kinds = dict(topics.QOS if qos_kinds is None else qos_kinds)
        self._latched = {t for t, k in self.qos_kinds.items() if k in ('latched', 'tf_static')}
        self._lock = threading.Lock()
        self.buffer = RingBuffer(config.max_buffer_mb * MB, config.before_s * 1e9)
        self.rules = TriggerRules(config, controller_id=controller_id)
        # Per latched topic: its messages of the last before_s, and the last one before them.
        self._latched_history = {}
        self._keep_ns = int(config.before_s * 1e9)
        self._window = None
        # The last written window's end: the next starts after it, so no message is in two
        # snapshots (a trigger soon after a window closed gets a shorter 'before').
        self._last_end_ns = None
        self._seq = 0
        self._max_window_bytes = int(config.max_snapshot_mb * MB)
        # Decoded only for an enabled rule; /diagnostics (1 ms to decode a status of 30 values
        # here) only when it may hold the controller's obstacle stops.
        self._decoded = {t for t in TRIGGER_TOPICS
                         if TRIGGER_OF.get(t) in config.trigger_set or t == topics.MODEL_SHA256}
        self._diagnostics_marks = (controller_id.encode(), OBSTACLE_STOPS.encode())
        self.triggers = dict.fromkeys(fmt.TRIGGERS, 0)
        self.dropped_messages = 0
        self.decode_errors = 0
        self.received = 0
        self.writer = writer or SnapshotWriter(config.output_dir, max_pending=config.max_pending,
                                               fsync=config.fsync, qos_kinds=self.qos_kinds,
                                               on_error=on_error)

    # ----- the stream -------------------------------------------------------------------------
    def on_message(self, topic, msgtype, raw, t_ns):
        """Take one received message (``topic`` as the stack names it); return fired Triggers."""
        entry = Entry(topic, msgtype, int(t_ns), bytes(raw))
        msg, decode = None, topic in self._decoded and msgtype == TRIGGER_TOPICS[topic]
        if decode and topic == topics.DIAGNOSTICS:
            decode = all(mark in entry.raw for mark in self._diagnostics_marks)
        if decode:
            try:
                msg = deserialize(entry.raw, msgtype)
            except BagError:
                msg = None
        with self._lock:
            self.received += 1
            if decode and msg is None:
                self.decode_errors += 1
            self._close_due(entry.t_ns)
            self.buffer.append(entry)
            if topic in self._latched:
                history = self._latched_history.setdefault(topic, collections.deque())
                history.append(entry)
                while len(history) >= 2 and history[1].t_ns <= entry.t_ns - self._keep_ns:
                    history.popleft()
            if self._window is not None:
                self._add(self._window, entry)
            fired = self.rules.update(topic, msg, entry.t_ns) if msg is not None else []
            for trigger in fired:
                self._fire(trigger)
            if self._window is not None and self.rules.overriding:
                # An RC override's window lasts as long as the person has the car, and
                # after_s more (up to max_window_s): the whole intervention is in it.
                window = self._window
                window.end_ns = min(max(window.end_ns,
                                        entry.t_ns + int(self.config.after_s * 1e9)),
                                    window.limit_ns)
            return fired

    def trigger(self, kind, t_ns, detail):
        """Fire ``kind`` (e.g. 'manual') at ``t_ns``; return the Trigger, or None if disabled."""
        if kind not in fmt.TRIGGERS:
            raise ValueError(f'unknown trigger {kind!r}')
        if kind not in self.config.trigger_set:
            return None
        trigger = Trigger(kind, int(t_ns), _one_line(detail))
        with self._lock:
            self._close_due(trigger.t_ns)
            self._fire(trigger)
        return trigger

    def tick(self, now_ns):
        """Close a window whose end has passed (call it from a timer when messages stop)."""
        with self._lock:
            self._close_due(int(now_ns))

    def flush(self, now_ns):
        """Close the open window at ``now_ns`` (shutdown: it ends early) and queue it."""
        with self._lock:
            if self._window is not None:
                self._window.end_ns = max(self._window.first.t_ns,
                                          min(self._window.end_ns, int(now_ns)))
                self._submit()

    def close(self, now_ns, timeout=None):
        """Flush, then let the writer finish what is queued; return whether it did in time."""
        self.flush(now_ns)
        return self.writer.close(timeout)

    def clear(self):
        """Forget the buffer and the rules' state (the clock jumped back); return what it did."""
        with self._lock:
            n = len(self.buffer)
            self.buffer.clear()
            self._latched_history.clear()
            self._last_end_ns = None     # a new timeline
            self.rules.reset()
            if self._window is not None:
                self._submit()
        return f'cleared {n} buffered messages'

    # ----- windows ----------------------------------------------------------------------------
    def _fire(self, trigger):
        self.triggers[trigger.kind] += 1
        cfg = self.config
        window = self._window
        if window is not None and trigger.t_ns <= window.end_ns:
            window.triggers.append(trigger)
            window.end_ns = min(max(window.end_ns, trigger.t_ns + int(cfg.after_s * 1e9)),
                                window.limit_ns)
            return
        self._seq += 1
        start = trigger.t_ns - int(cfg.before_s * 1e9)
        if self._last_end_ns is not None and start <= self._last_end_ns:
            start = self._last_end_ns + 1
        window = Window(seq=self._seq, triggers=[trigger], start_ns=start,
                        end_ns=trigger.t_ns + int(cfg.after_s * 1e9),
                        limit_ns=trigger.t_ns + int(cfg.max_window_s * 1e9), entries=[],
                        model_sha256=self.rules.model_sha256,
                        before_s=(trigger.t_ns - start) / 1e9)
        buffered = self.buffer.since(start)
        # The state the window starts in: each latched topic's last message from before it
        # (the board mode before an RC override, say, whose own message is in the window).
        for history in self._latched_history.values():
            before = [e for e in history if e.t_ns < start]
            if before:
                self._add(window, before[-1]._replace(t_ns=max(start, 0)))
        for entry in buffered:
            self._add(window, entry)
        self._window = window

    def _add(self, window, entry):
        if window.bytes + len(entry.raw) > self._max_window_bytes:
            window.dropped += 1
            self.dropped_messages += 1
            return
        window.entries.append(entry)
        window.bytes += len(entry.raw)

    def _close_due(self, now_ns):
        if self._window is not None and now_ns > self._window.end_ns:
            self._submit()

    def _submit(self):
        window, self._window = self._window, None
        self._last_end_ns = window.end_ns
        window.entries = [e for e in window.entries if e.t_ns <= window.end_ns]
        window.entries.sort(key=lambda e: e.t_ns)
        if window.model_sha256 == '':
            window.model_sha256 = self.rules.model_sha256
        self.writer.submit(window)

    # ----- what the node reports --------------------------------------------------------------
    def stats(self):
        """Return the counters for /diagnostics."""
        with self._lock:
            out = {'buffered_bytes': self.buffer.bytes, 'buffered_messages': len(self.buffer),
                   'received': self.received, 'open_window': int(self._window is not None),
                   'dropped_messages': self.dropped_messages,
                   'decode_errors': self.decode_errors}
            out.update({f'triggers_{k}': n for k, n in self.triggers.items()})
        out.update({'snapshots': len(self.writer.written), 'pending': self.writer.pending,
                    'dropped': self.writer.dropped + out['dropped_messages'],
                    'dropped_snapshots': self.writer.dropped, 'failed': self.writer.failed})
        return out

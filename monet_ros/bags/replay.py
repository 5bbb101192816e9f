"""Replay pacing and the recording queue, ROS-free: the replay and record nodes wire them to rclpy.

Pacer turns recorded messages into (topic, type, bytes, stamp, wall deadline) at a rate factor,
with looping, topic selection and remapping; Recorder buffers raw messages from subscription
callbacks and writes them to a BagWriter from one thread.
"""
import collections
import dataclasses
import math
import threading
import time
from typing import NamedTuple, Optional

from monet_ros.bags.messages import BagError

_NS = 1e9


def parse_rate(value):
    """Return the rate factor for ``value``: a positive number, or 0 / 'max' for no pacing."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ('max', 'inf', 'fast'):
            return 0.0
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f'replay rate {value!r}: expected a number or "max"') from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'replay rate {value!r}: expected a number or "max"')
    value = float(value)
    if math.isinf(value) and value > 0:
        return 0.0
    if not math.isfinite(value) or value < 0:
        raise ValueError(f'replay rate {value!r}: must be >= 0 (0 = as fast as possible)')
    return value


def parse_remaps(items):
    """Return {old: new} from 'old:=new' strings (as ``ros2 bag play --remap`` takes them)."""
    out = {}
    for item in items:
        old, sep, new = str(item).partition(':=')
        old, new = old.strip(), new.strip()
        if not sep or not old.startswith('/') or not new.startswith('/') or ':=' in new:
            raise ValueError(f'remap {item!r}: expected /old/topic:=/new/topic')
        if old in out and out[old] != new:
            raise ValueError(f'remap {item!r}: {old} is already remapped to {out[old]}')
        out[old] = new
    return out


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    """How a bag is replayed (the replay node reads these from its parameters)."""

    rate: float = 1.0          # 1.0 = recorded pace, 2.0 = twice as fast, 0 = as fast as possible
    loop: bool = False
    max_loops: int = 0         # with loop: stop after this many passes (0 = forever)
    topics: tuple = ()         # recorded names to replay; empty = all
    remap: tuple = ()          # 'old:=new', applied after selection
    loop_gap_s: Optional[float] = None  # pause between passes; None = the mean message interval


class ReplayItem(NamedTuple):
    """One message to publish: where, what, and the wall-clock time it was due."""

    topic: str                 # after remapping
    msgtype: str
    data: bytes                # raw CDR, as recorded
    stamp_ns: int              # replay timeline: recorded stamp plus the loop offset (monotonic)
    wall_deadline: float       # clock() time at which it was due
    recorded_stamp_ns: int     # the stamp in the bag
    loop: int                  # pass number, from 0


class Pacer:
    """Iterate a message source paced by its stamps; ``stop()`` ends the iteration promptly.

    ``source`` is a zero-argument callable returning an iterable of (topic, msgtype, stamp_ns,
    data) in stamp order (``bag.messages`` fits), or a re-iterable such as a list. ``clock``
    returns seconds; ``sleep(seconds)`` waits (the default wakes up early on ``stop()``).
    """

    def __init__(self, source, *, config=None, clock=time.monotonic, sleep=None):
        self.config = cfg = config or ReplayConfig()
        self.rate = parse_rate(cfg.rate)
        self.remap = parse_remaps(cfg.remap)
        self.topics = frozenset(cfg.topics)
        if cfg.max_loops < 0:
            raise ValueError(f'max_loops must be >= 0, got {cfg.max_loops}')
        if cfg.loop_gap_s is not None and not cfg.loop_gap_s >= 0:
            raise ValueError(f'loop_gap_s must be >= 0, got {cfg.loop_gap_s}')
        if callable(source):
            self._factory = source
        elif cfg.loop and iter(source) is source:
            raise ValueError('looping needs a re-iterable source (a list or a callable), not an '
                             'iterator')
        else:
            self._factory = lambda: source
        self._clock = clock
        self._stopped = threading.Event()
        self._sleep = sleep or self._stopped.wait
        self.published = 0
        self.late = 0            # messages handed out after their deadline had passed
        self.max_lag_s = 0.0     # worst lateness (the consumer or the source was too slow)
        self.loops = 0

    def stop(self):
        """End the iteration at the next message (interrupts the default sleep)."""
        self._stopped.set()

    def __iter__(self):
        cfg = self.config
        offset = 0               # ns added to recorded stamps so the timeline never goes back
        first_t = wall_start = None
        loop = 0
        while not self._stopped.is_set():
            lo = hi = None
            count = 0
            for topic, msgtype, stamp, data in self._factory():
                if self._stopped.is_set():
                    return
                if self.topics and topic not in self.topics:
                    continue
                t = stamp + offset
                if first_t is None:
                    first_t, wall_start = t, self._clock()
                deadline = self._wait(wall_start, t - first_t)
                if self._stopped.is_set():
                    return
                yield ReplayItem(self.remap.get(topic, topic), msgtype, data, t, deadline,
                                 stamp, loop)
                self.published += 1
                count += 1
                lo = stamp if lo is None else min(lo, stamp)
                hi = stamp if hi is None else max(hi, stamp)
            self.loops = loop + 1
            if not count or not cfg.loop or (cfg.max_loops and loop + 1 >= cfg.max_loops):
                return
            if cfg.loop_gap_s is not None:
                gap = int(round(cfg.loop_gap_s * _NS))
            else:
                gap = (hi - lo) // (count - 1) if count > 1 else int(_NS)
            # The next pass starts one gap after this one's last message: continuous time.
            offset += hi - lo + gap
            loop += 1

    def _wait(self, wall_start, elapsed_ns):
        if self.rate == 0.0:
            return self._clock()
        deadline = wall_start + elapsed_ns / _NS / self.rate
        now = self._clock()
        if deadline > now:
            self._sleep(deadline - now)
        elif now > deadline:
            self.late += 1
            self.max_lag_s = max(self.max_lag_s, now - deadline)
        return deadline


# Topics that move the car. Replay publishes one only where a parameter names it (in
# ``topics`` or as the source of a ``remap``): a bag played "as is" never drives anything.
COMMAND_TOPICS = ('/monet/command', '/teleop/command', '/vehicle/arm', '/rc/command')


def is_service_event(name, msgtype):
    """Return True for a rosbag2 service event (``.../_service_event``, ``pkg/srv/X_Event``)."""
    parts = msgtype.split('/')
    return name.endswith('/_service_event') or (
        len(parts) == 3 and parts[1] == 'srv' and parts[2].endswith('_Event'))


class ReplayPlan(NamedTuple):
    """What a replay publishes and what it leaves out, decided before the first message."""

    topics: dict               # published name -> (msgtype, recorded QoS)
    sources: dict              # recorded name -> published name
    skipped: tuple             # (recorded name, why) of topics not replayed, one line each


def replay_topics(bag, config=None, *, type_known=None):
    """Return the ReplayPlan of what ``config`` replays from ``bag``.

    Like ``ros2 bag play``, a topic whose type ``type_known(msgtype)`` says is not installed, a
    service-event topic or a topic not serialized as CDR is skipped with a reason, and the rest
    plays; so is a command topic (COMMAND_TOPICS) that no parameter names. A named topic that
    the bag lacks, or a remap onto a topic of another type, is an error. The replay node creates
    its publishers from the plan before the first message.
    """
    cfg = config or ReplayConfig()
    remap = parse_remaps(cfg.remap)
    names = list(cfg.topics) or list(bag.topics)
    missing = sorted(set(names) - set(bag.topics))
    if missing:
        raise BagError(f'{bag.path}: no topic(s) {missing} to replay; it has '
                       f'{sorted(bag.topics)}')
    named = set(cfg.topics) | set(remap)
    out, sources, skipped = {}, {}, []
    for name in names:
        info = bag.topics[name]
        why = None
        if is_service_event(name, info.msgtype):
            why = f'service-event topic ({info.msgtype}) is not replayed'
        elif info.serialization_format != 'cdr':
            why = f'serialization format {info.serialization_format!r} is not cdr'
        elif name in COMMAND_TOPICS and name not in named:
            why = 'a command topic: name it in topics (or remap it) to replay it'
        elif type_known is not None and not type_known(info.msgtype):
            why = f'message type {info.msgtype} is not installed'
        if why is not None:
            skipped.append((name, why))
            continue
        target = remap.get(name, name)
        if target in out and out[target][0] != info.msgtype:
            raise BagError(f'{bag.path}: {name} remapped onto {target}, which already carries '
                           f'{out[target][0]}')
        out[target] = (info.msgtype, info.qos)
        sources[name] = target
    return ReplayPlan(out, sources, tuple(skipped))


def replay_bag(bag, config=None, *, plan=None, clock=time.monotonic, sleep=None):
    """Return a Pacer over ``bag`` (an open reader.Bag) that plays ``plan``'s topics.

    ``plan`` defaults to ``replay_topics(bag, config)``; only its topics are read.
    """
    cfg = config or ReplayConfig()
    plan = plan or replay_topics(bag, cfg)  # fail on unknown topics or remap clashes first
    selected = sorted(plan.sources)
    cfg = dataclasses.replace(cfg, topics=tuple(selected))
    return Pacer(lambda: bag.messages(topics=selected), config=cfg, clock=clock, sleep=sleep)


class Recorder:
    """Queue raw messages from subscription callbacks; ``drain()`` writes them to a BagWriter.

    ``on_message`` never blocks on disk (callbacks must not); when the queue is over its limits
    the new message is dropped and counted. A topic is added to the bag on its first message,
    with the QoS named for it in ``qos`` or ``default_qos``.
    """

    def __init__(self, writer, *, qos=None, default_qos='sensor', max_queue=10000,
                 max_queue_bytes=256 * 2**20):
        if max_queue < 1 or max_queue_bytes < 1:
            raise ValueError('max_queue and max_queue_bytes must be >= 1')
        self.writer = writer
        self._qos = dict(qos or {})
        self._default_qos = default_qos
        self._max_queue = max_queue
        self._max_bytes = max_queue_bytes
        self._queue = collections.deque()
        self._queued_bytes = 0
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self.received = 0
        self.dropped = 0
        self.written = 0

    def on_message(self, topic, msgtype, data, stamp_ns):
        """Queue one message (raw CDR bytes) with its receive stamp; False if it was dropped."""
        size = len(data)
        with self._lock:
            self.received += 1
            if (len(self._queue) >= self._max_queue
                    or self._queued_bytes + size > self._max_bytes):
                self.dropped += 1
                return False
            self._queue.append((topic, msgtype, data, stamp_ns))
            self._queued_bytes += size
        return True

    @property
    def queued(self):
        """Messages waiting to be written."""
        return len(self._queue)

    @property
    def flushed(self):
        """Messages safe on disk (survive a crash of this process)."""
        return self.writer.flushed_count

    def drain(self, max_items=None):
        """Write queued messages (all, or at most ``max_items``), then flush if one is due."""
        n = 0
        with self._write_lock:
            while max_items is None or n < max_items:
                with self._lock:
                    if not self._queue:
                        break
                    topic, msgtype, data, stamp_ns = self._queue.popleft()
                    self._queued_bytes -= len(data)
                if topic not in self.writer.topics:
                    self.writer.add_topic(topic, msgtype,
                                          self._qos.get(topic, self._default_qos))
                elif self.writer.topics[topic].msgtype != msgtype:
                    raise BagError(f'{self.writer.path}: {topic} is recorded as '
                                   f'{self.writer.topics[topic].msgtype}, got {msgtype}')
                self.writer.write(topic, stamp_ns, data)
                self.written += 1
                n += 1
            self.writer.maybe_flush()
        return n

    def stats(self):
        """Return the counters for diagnostics."""
        return {'received': self.received, 'written': self.written, 'dropped': self.dropped,
                'queued': self.queued, 'flushed': self.flushed}

    def close(self):
        """Write everything queued and close the bag (it is complete afterwards)."""
        self.drain()
        self.writer.close()

"""Record node: raw subscriptions on chosen (or all discovered) topics -> one rosbag2 bag (MCAP).

Messages are queued by bags.replay.Recorder and written by one drain thread through
bags.writer.BagWriter, which flushes periodically (a killed recorder keeps every flushed
message); SIGINT closes the bag cleanly. Each topic is subscribed once a publisher is seen, with
QoS adapted to the publishers (reliable / transient-local only if all offer it) and their offered
QoS written to the bag's metadata.

While the disk stalls the drain thread waits in a write, the queue fills to ``max_queue`` (or
256 MiB) and every further message is dropped: the node says so in a WARN with the count, at
most once per DROP_WARN_PERIOD_S, and counts them in /diagnostics (``dropped``, with
``dropped_per_s``). A recording killed with SIGKILL is made readable and closed by
``monet-ros recover-bag BAG`` (monet_ros/bags/cli_recover.py).
"""
from collections import deque
from dataclasses import dataclass, field
import pathlib
import sys
import threading
import time

from rclpy.exceptions import ParameterException
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)

from monet_ros import topics
from monet_ros.bags.messages import typestore
from monet_ros.bags.reader import BagError
from monet_ros.bags.replay import Recorder
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.nodes import qos
from monet_ros.nodes.conversions import message_class
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import rcl_message, spin_node, StartupError

NODE_NAME = 'record'
_UNSPECIFIED = QosTime(0, 0)   # rmw's "unspecified" duration
# At most one WARN about dropped messages per this many seconds: a stalled disk drops hundreds
# a second, and a line each would bury the log (each WARN says how many since the last).
DROP_WARN_PERIOD_S = 2.0
# Never recorded when discovering every topic (the ``exclude`` default): rcl's own topics.
DEFAULT_EXCLUDE = ','.join(topics.RCL_TOPICS)


@dataclass
class RecordParams:
    """What to record, where, and how often the bag is flushed.

    Lists are comma-separated strings: an empty list cannot be declared as a typed parameter.
    """

    output: str = field(default='', metadata=param(
        'Bag directory to create (must not exist); empty: rosbag2_<date>-<time> here'))
    topics: str = field(default='', metadata=param(
        'Comma-separated topics, each name or name:pkg/msg/Type; a relative name is in the '
        "node's namespace, /name is absolute (empty: every topic seen)"))
    exclude: str = field(default=DEFAULT_EXCLUDE, metadata=param(
        'Comma-separated topics never recorded when discovering all (relative: in the '
        "node's namespace)"))
    discovery_period_s: float = field(default=0.5, metadata=param(
        'How often the graph is checked for new topics and publishers', range=(0.01, 60.0)))
    storage: str = field(default='mcap', metadata=param('Storage: mcap or sqlite3'))
    compression: str = field(default='none', metadata=param(
        'MCAP chunk compression: none or zstd'))
    # 0.25 s, not 1 s: a SIGKILL lost 0.34 s mean / 1.02 s max of 50 Hz commands at 1 s and
    # 0.20 / 0.27 s at 0.25 s, for 25 % more time in flush + fsync (0.29 s against 0.23 s per
    # 20 s of 30 Hz 640x480 images; measured with the record node and BagWriter, issue 20).
    flush_period_s: float = field(default=0.25, metadata=param(
        'Flush at least this often while messages arrive (the acknowledgement point: a killed '
        'recorder loses at most this much)', range=(0.01, 3600.0)))
    flush_every: int = field(default=0, metadata=param(
        'Also flush after this many messages (0: by time only)', range=(0, 10000000)))
    fsync: bool = field(default=True, metadata=param(
        'Flushed data also survives power loss, not only a killed process'))
    drain_period_s: float = field(default=0.02, metadata=param(
        'How often the drain thread writes queued messages', range=(0.001, 10.0)))
    queue_depth: int = field(default=100, metadata=param(
        'Depth of each raw subscription', range=(1, 100000)))
    max_queue: int = field(default=10000, metadata=param(
        'Messages waiting for the disk beyond this are dropped and counted', range=(1, 10000000)))


PARAMS = RecordParams


def _split(text):
    return [s.strip() for s in text.split(',') if s.strip()]


def parse_topics(text, namespace='/'):
    """Return {topic: msgtype or None} from 'a,/b:pkg/msg/T' (None: type from the graph).

    A relative name is taken in ``namespace`` (the record node's), as the node's own topics
    are: in the root namespace 'camera/image_raw' is /camera/image_raw. The keys are absolute,
    as the graph and the bag name topics.
    """
    out = {}
    for item in _split(text):
        name, _, msgtype = item.partition(':')
        name, msgtype = name.strip(), msgtype.strip() or None
        if not name or name.startswith('~'):
            raise ValueError(f'topic {item!r}: expected name[:pkg/msg/Type] (relative or '
                             'absolute, not private)')
        try:
            full = expand_topic_name(name, NODE_NAME, namespace)
        except ValueError as exc:
            raise ValueError(f'topic {item!r}: {rcl_message(exc)}') from None
        out[full] = msgtype
    return out


def offered_qos(endpoint_profile):
    """Return the rosbags Qos recorded for one publisher's rclpy QoSProfile."""
    p = endpoint_profile
    return Qos(QosHistory(int(p.history)), int(p.depth), QosReliability(int(p.reliability)),
               QosDurability(int(p.durability)), _UNSPECIFIED, _UNSPECIFIED,
               QosLiveliness(int(p.liveliness)) if int(p.liveliness) in (0, 1, 2, 3)
               else QosLiveliness.SYSTEM_DEFAULT, _UNSPECIFIED, False)


def subscription_profile(endpoint_profiles, depth):
    """Return a subscription QoS every publisher matches, as strong as all of them offer."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in endpoint_profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in endpoint_profiles)
    return qos.matching_profile(reliable=reliable, latched=latched, depth=depth)


class RecordNode(Node):
    """Discovers topics, subscribes raw, and writes everything through one drain thread."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, RecordParams)
            self._wanted = parse_topics(p.topics, self.get_namespace())
            self._exclude = set(parse_topics(p.exclude, self.get_namespace()))
            cfg = WriterConfig(storage=p.storage, compression=p.compression,
                               flush_period_s=p.flush_period_s, flush_every=p.flush_every,
                               fsync=p.fsync)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'record: parameter: {exc}') from None
        output = p.output or time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        self._path = pathlib.Path(output)
        try:
            self._writer = BagWriter(self._path, config=cfg).open()
        except BagError as exc:
            raise StartupError(f'record: {exc}') from None
        self._recorder = Recorder(self._writer, max_queue=p.max_queue)
        self._diag = Diagnostics(self)
        self._diag.set('bag', str(self._path))
        self._known = set()          # topics handed to the drain thread (or refused)
        self._to_add = deque()       # (topic, msgtype, offered QoS, subscription QoS): drain adds
        self._ready = deque()        # added to the bag: the executor subscribes
        self._subs = {}
        self._diag.count('dropped', 0)
        self._drops_reported = 0
        self._drops_warned_at = None  # monotonic time of the last WARN about drops
        self._stop = threading.Event()
        self._failed = False
        self._thread = threading.Thread(target=self._drain_loop, name='record-drain',
                                        daemon=True)
        self._thread.start()
        self.create_timer(p.discovery_period_s, self._discover)
        self.create_timer(0.02, self._subscribe_ready)
        # Reports drops the callbacks could not (throttled) once they stop, e.g. a stall's end.
        self.create_timer(DROP_WARN_PERIOD_S, self._warn_drops)
        self._discover()
        what = ', '.join(self._wanted) if self._wanted else 'every topic'
        self.get_logger().info(f'recording {what} to {self._path} ({p.storage})')

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _discover(self):
        graph = dict(self.get_topic_names_and_types())
        names = self._wanted if self._wanted else {n: None for n in graph}
        for topic, msgtype in names.items():
            if topic in self._known or (not self._wanted and topic in self._exclude):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue              # subscribe once a publisher shows its QoS
            types = graph.get(topic, [])
            if msgtype is None:
                if len(types) != 1:
                    self._refuse(topic, f'{topic} has types {types}; give one as topic:type')
                    continue
                msgtype = types[0]
            if msgtype not in typestore().types:
                self._refuse(topic, f'{topic}: type {msgtype} is not in the bag typestore')
                continue
            try:
                message_class(msgtype)
            except ValueError as exc:
                self._refuse(topic, f'{topic}: {exc}')
                continue
            profiles = [i.qos_profile for i in pubs]
            self._known.add(topic)
            self._to_add.append((topic, msgtype, [offered_qos(q) for q in profiles],
                                 subscription_profile(profiles, self.params.queue_depth)))

    def _refuse(self, topic, reason):
        self._known.add(topic)
        self._diag.count('refused_topics')
        self._diag.problem(f'not recording {reason}')

    def _subscribe_ready(self):
        while self._ready:
            topic, msgtype, profile = self._ready.popleft()
            self._subs[topic] = self.create_subscription(
                message_class(msgtype), topic, self._callback(topic, msgtype), profile, raw=True)
            self._diag.set('topics', len(self._subs))
            self.get_logger().info(f'recording {topic} ({msgtype})')

    def _callback(self, topic, msgtype):
        on_message = self._recorder.on_message

        def callback(data):
            # Bag time is the receive time, as rosbag2 records it.
            if not on_message(topic, msgtype, bytes(data), self._now_ns()):
                self._diag.count('dropped')
                self._warn_drops()
        return callback

    def _warn_drops(self, *, final=False):
        """WARN how many messages were dropped since the last WARN, at most once a period."""
        total = self._recorder.dropped
        new = total - self._drops_reported
        now = time.monotonic()
        if not new or (not final and self._drops_warned_at is not None
                       and now - self._drops_warned_at < DROP_WARN_PERIOD_S):
            return
        since = ('' if self._drops_warned_at is None
                 else f' in the last {now - self._drops_warned_at:.1f} s')
        self._drops_reported = total
        self._drops_warned_at = now
        self.get_logger().warning(
            f'dropped {new} message(s){since}: the disk is not keeping up, '
            f'{self._recorder.queued} wait to be written (max_queue {self.params.max_queue}); '
            f'{total} dropped in all')

    def _drain_loop(self):
        period = self.params.drain_period_s
        while not self._stop.is_set():
            try:
                self._drain_once()
            except BagError as exc:
                self._failed = True
                self._diag.problem(f'recording stopped: {exc}', ERROR)
                return
            self._stop.wait(period)

    def _drain_once(self):
        # Topics are added here, by the only thread that touches the writer, before anything
        # can be queued for them (the executor subscribes only after this).
        while self._to_add:
            topic, msgtype, offered, profile = self._to_add.popleft()
            self._writer.add_topic(topic, msgtype, offered)
            self._ready.append((topic, msgtype, profile))
        self._recorder.drain()
        stats = self._recorder.stats()
        # 'dropped' is the callbacks' counter (it moves while this thread waits on the disk).
        for key in ('received', 'written', 'flushed', 'queued'):
            self._diag.set(key, stats[key])

    def destroy_node(self):
        """Stop the drain thread, write what is queued and close the bag, then the node."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._warn_drops(final=True)
        if not self._failed:
            try:
                self._recorder.close()
                self.get_logger().info(f'closed {self._path} with '
                                       f'{self._writer.message_count} messages')
            except BagError as exc:
                print(f'[ERROR] record: {exc}', file=sys.stderr, flush=True)
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros record --ros-args -p output:=...``; Ctrl-C closes."""
    sys.exit(spin_node(RecordNode, args))


if __name__ == '__main__':
    main()

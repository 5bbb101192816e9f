"""Replay node: a rosbag2 bag's messages republished as recorded (raw CDR, never decoded).

Pacing, looping, topic selection and remapping are bags.replay's Pacer; this node creates one
publisher per replayed topic with the type and QoS the bag recorded, publishes each message's
bytes unchanged, optionally drives /clock from the bag time, and exits 0 at the end of the bag
(unless looping). An unreadable or corrupt bag is one clear line and exit status 1.

Replay never drives: a command, arming or override topic, in any namespace (by type: Twist,
TwistStamped, AckermannDrive(Stamped); by name: */command, */arm, *cmd_vel*; an arming
std_msgs/Bool; bags.replay.command_topic_reason), recorded or as a remap target, is not
published unless ``play_command_topics`` names it, and each one that is gets a WARN. Played as
is, such a topic is skipped with a WARN; named in ``topics`` or ``remap`` alone, it is refused at
start-up. ``monet-ros up replay`` locks play_command_topics empty.

Names: a bag stores absolute topic names. In the root namespace each is published as recorded
(or remapped); in another namespace (``--ros-args -r __ns:=/car1``) as the node-relative name,
so a recorded /camera/image_raw reaches the stack of /car1 on /car1/camera/image_raw
(``published_name``). /tf, /tf_static, /clock, /diagnostics and the rcl topics stay absolute.

Transforms: ``drop_transforms`` leaves chosen edges out of the recorded tf2_msgs/TFMessage
topics (bags.replay.TransformFilter: the other transforms of a message play as recorded, a
message left empty does not play), so that a car's map -> odom (its own localiser) and odom ->
base_link (its wheel-odometry driver) do not fight the stack's pose node, which publishes both
(``monet-ros up replay`` sets it; monet_ros/bringup/replay_plan.py, ``replay_setup``).
"""
from dataclasses import dataclass, field
import sys
import threading
import time

from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from tqdm import tqdm

from monet_ros import topics
from monet_ros.bags.reader import BagError, open_bag
from monet_ros.bags.replay import command_topics, replay_bag, replay_topics, ReplayConfig
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.stamps import seconds_text

NODE_NAME = 'replay'
CLOCK_TOPIC = topics.CLOCK
# Recorded names published as they are in any namespace: tf2's (a multi-robot setup remaps
# them), the clock, the aggregated diagnostics and rcl's own topics.
GLOBAL_TOPICS = topics.GLOBAL_TOPICS
_PROGRESS_BYTES = 64 * 2**20   # bags at least this large show a progress bar while checked

# Where a bag recorded no QoS: what rclpy publishers default to (reliable, volatile).
_FALLBACK = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


@dataclass
class ReplayParams:
    """Which bag, how fast, which topics.

    Lists are comma-separated strings: an empty list cannot be declared as a typed parameter.
    """

    bag: str = field(default='', metadata=param('The bag: a rosbag2 directory or one .mcap/.db3'))
    rate: float = field(default=1.0, metadata=param(
        'Rate factor: 1 = recorded pace, 2 = twice as fast, 0 = as fast as possible',
        range=(0.0, 1000.0)))
    loop: bool = field(default=False, metadata=param('Start again at the end of the bag'))
    max_loops: int = field(default=0, metadata=param(
        'With loop: stop after this many passes (0 = forever)', range=(0, 1000000)))
    topics: str = field(default='', metadata=param(
        'Recorded topics to replay, comma-separated, as the bag names them (empty: all)'))
    remap: str = field(default='', metadata=param(
        'Comma-separated /old:=/new pairs of bag names, applied after the topic selection (in '
        'a namespace /new is published in it, as every recorded name)'))
    drop_transforms: str = field(default='', metadata=param(
        "Comma-separated parent->child edges ('*->odom': any parent) left out of the recorded "
        'tf2_msgs/TFMessage topics (/tf, /tf_static); a message left empty is not played. up '
        "replay drops the car's map -> odom and odom -> base_link where the stack's pose node "
        'publishes its own'))
    play_command_topics: str = field(default='', metadata=param(
        'Comma-separated recorded command, arming or override topics (a Twist, TwistStamped or '
        'AckermannDrive type, a name ending in /command, /arm or with cmd_vel, an arming Bool) '
        'that may play, each with a WARN: they can arm and drive a car. Empty: none plays, '
        'whatever topics and remap say (up replay keeps it empty)'))
    publish_clock: bool = field(default=False, metadata=param(
        'Publish /clock from the bag time (for nodes run with use_sim_time)'))
    clock_rate_hz: float = field(default=100.0, metadata=param(
        '/clock rate between messages', range=(1.0, 1000.0)))
    clock_tail_s: float = field(default=0.0, metadata=param(
        "With publish_clock: after the bag's last message /clock runs on this long past its end "
        '(at the replay rate; rate 0: at wall pace) before the node exits, so the timers of '
        'nodes on bag time fire once more (their /diagnostics then count the last messages; up '
        'replay sets 1.5). 0: /clock stops at the last message', range=(0.0, 60.0)))
    min_queue_depth: int = field(default=10, metadata=param(
        'Publisher queues are at least this deep (the recorded depth may be 1; depth does not '
        'affect QoS matching)', range=(1, 100000)))
    wait_for_subscribers: int = field(default=0, metadata=param(
        'Before the first message, wait until every replayed topic has this many subscribers',
        range=(0, 1000)))
    wait_for_topics: str = field(default='', metadata=param(
        'Comma-separated topics that also need wait_for_subscribers subscribers first (e.g. '
        "the stack's inner topics, so its nodes are wired before the first frame; relative: "
        "in the node's namespace)"))
    wait_timeout_s: float = field(default=10.0, metadata=param(
        'Give up waiting for subscribers after this long and replay anyway',
        range=(0.0, 3600.0)))
    ack_timeout_s: float = field(default=5.0, metadata=param(
        'At the end, wait up to this long for reliable subscribers to acknowledge everything',
        range=(0.0, 3600.0)))
    delay_s: float = field(default=0.0, metadata=param(
        'Wait this long before the first message, after any wait for subscribers (as ros2 bag '
        'play --delay)', range=(0.0, 3600.0)))
    check_integrity: bool = field(default=True, metadata=param(
        'Before playing, read every stored byte and check its CRCs (sqlite: integrity check), '
        'so a damaged bag publishes nothing; false plays at once and stops at the first bad '
        'chunk'))


PARAMS = ReplayParams


def _split(text):
    return tuple(s.strip() for s in text.split(',') if s.strip())


def _type_known(msgtype):
    try:
        conv.message_class(msgtype)
    except ValueError:
        return False
    return True


def published_name(name, namespace):
    """Return the topic name the replay node publishes recorded (or remapped) ``name`` on.

    In the root namespace: ``name`` itself. In another: the node-relative name, so that it
    resolves in that namespace ('/camera/image_raw' -> 'camera/image_raw', i.e.
    /car1/camera/image_raw), except the GLOBAL_TOPICS, which stay absolute.
    """
    if namespace in ('', '/') or name in GLOBAL_TOPICS or not name.startswith('/'):
        return name
    return name[1:]


def profile_from_recorded(offered, min_depth):
    """Return the rclpy QoSProfile for republishing what the bag's publishers offered.

    Reliability and durability are the recorded ones (with several publishers: reliable and
    transient-local only if all offered it, as rosbag2 does); depth is at least ``min_depth``.
    """
    if not offered:
        return QoSProfile(depth=max(_FALLBACK.depth, min_depth), reliability=_FALLBACK.reliability,
                          durability=_FALLBACK.durability, history=HistoryPolicy.KEEP_LAST)
    # rosbags enums carry the rmw values: reliability 1 reliable / 2 best effort, durability
    # 1 transient local / 2 volatile (0 = system default, taken as the rmw default).
    reliable = all(q.reliability.value in (0, 1) for q in offered)
    latched = all(q.durability.value == 1 for q in offered)
    depth = max([int(q.depth) for q in offered] + [min_depth])
    return qos.matching_profile(reliable=reliable, latched=latched, depth=depth)


class ReplayNode(Node):
    """Plays one bag in a thread; shuts the process down when the bag is done."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, ReplayParams)
            cfg = ReplayConfig(rate=p.rate, loop=p.loop, max_loops=p.max_loops,
                               topics=_split(p.topics), remap=_split(p.remap),
                               play_command_topics=_split(p.play_command_topics),
                               drop_transforms=_split(p.drop_transforms))
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'replay: parameter: {exc}') from None
        if not p.bag:
            raise StartupError('replay: no bag given (set the parameter bag:=/path/to/bag)')
        self.exit_code = 0
        try:
            self._bag = open_bag(p.bag)
        except BagError as exc:
            raise StartupError(f'replay: {exc}') from None
        try:
            plan = replay_topics(self._bag, cfg, type_known=_type_known)
            for name, why in plan.skipped:
                self.get_logger().warning(f'skipping {name}: {why}')
            if not plan.topics:
                raise ValueError('nothing to replay: every selected topic was skipped')
            for name, target, why in command_topics(plan, self._bag):
                shown = name if target == name else f'{name} as {target}'
                self.get_logger().warning(f'playing {shown}, {why}, because '
                                          'play_command_topics names it: it can arm or drive a '
                                          'car')
            self._pacer = replay_bag(self._bag, cfg, plan=plan)
            self._pubs = {}
            for name, (msgtype, offered) in plan.topics.items():
                profile = profile_from_recorded(offered, p.min_queue_depth)
                self._pubs[name] = self.create_publisher(
                    conv.message_class(msgtype), published_name(name, self.get_namespace()),
                    profile)
        except (BagError, ValueError) as exc:
            self._bag.close()
            raise StartupError(f'replay: {p.bag}: {exc}') from None
        self._diag = Diagnostics(self)
        self._diag.set('bag', p.bag)
        self._clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, qos.SENSOR) \
            if p.publish_clock else None
        # (recorded stamp, wall deadline, loop) of the newest message; before the first one the
        # clock stands at the bag's start (deadline None), so nodes on use_sim_time see bag time
        # from the start and judge the first frames' age against it.
        self._start_ns = self._bag.start_ns or 0
        self._last = (self._start_ns, None, 0)
        self._end_ns = self._bag.end_ns or 0
        # /clock never passes this (the bag's end, until the tail: clock_tail_s).
        self._cap_ns = self._end_ns
        self._clock_speed = None      # bag seconds per wall second in the tail
        self._clock_lock = threading.Lock()
        self._clock_ns, self._clock_loop = 0, -1
        self._lock = threading.Lock()
        if self._clock_pub is not None:
            self.create_timer(1.0 / p.clock_rate_hz, self._tick_clock)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._play, name='replay', daemon=True)
        # Start from the first executor tick: a bag that ends (or fails) at once must not shut
        # the context down before rclpy.spin has built its executor.
        self._begin_timer = self.create_timer(0.01, self._begin)
        count = sum(self._bag.topics[name].count for name in plan.sources)
        self.get_logger().info(f'replaying {count} messages of {p.bag} on '
                               f'{sorted(pub.topic_name for pub in self._pubs.values())} at '
                               f'rate {p.rate:g}'
                               + (' (looping)' if p.loop else '')
                               + (f'; leaving {", ".join(cfg.drop_transforms)} out of tf'
                                  if cfg.drop_transforms else ''))

    def _begin(self):
        self._begin_timer.cancel()
        if not self._thread.is_alive() and not self._done.is_set():
            self._thread.start()

    def _wait_for_subscribers(self):
        want = self.params.wait_for_subscribers
        deadline = time.monotonic() + self.params.wait_timeout_s
        published = {pub.topic_name for pub in self._pubs.values()}
        extra = [name for name in map(self.resolve_topic_name, _split(self.params.wait_for_topics))
                 if name not in published]
        while not self._done.is_set():
            short = [pub.topic_name for pub in self._pubs.values()
                     if pub.get_subscription_count() < want]
            short += [t for t in extra if self.count_subscribers(t) < want]
            if not short:
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(f'replaying without {want} subscriber(s) on {short}')
                return
            time.sleep(0.02)

    def _check(self):
        """Read and check the whole bag before the first message; a progress bar if large."""
        size = self._bag.size_bytes
        with tqdm(total=size, unit='B', unit_scale=True, desc='replay: checking bag',
                  disable=size < _PROGRESS_BYTES, file=sys.stderr) as bar:
            count = self._bag.verify(bar.update)
        self.get_logger().info(f'bag checked: {count} messages, {size / 2**20:.1f} MiB intact')

    def _play(self):
        try:
            if self.params.check_integrity:
                self._check()
            if self.params.wait_for_subscribers:
                self._wait_for_subscribers()
            if self.params.delay_s and self._done.wait(self.params.delay_s):
                return
            for item in self._pacer:
                with self._lock:
                    self._last = (item.recorded_stamp_ns, item.wall_deadline, item.loop)
                if self._clock_pub is not None:
                    self._publish_clock(item.recorded_stamp_ns, item.loop)
                self._pubs[item.topic].publish(item.data)
                self._diag.count('messages')
            tail_s = self._start_tail()
            self._diag.set('state', 'finished')
            if self._pacer.transforms:
                self._diag.set('dropped_transforms', self._pacer.transforms.dropped)
            self._diag.set('late_messages', self._pacer.late)
            self._diag.set('max_lag_ms', f'{1000.0 * self._pacer.max_lag_s:.1f}')
        except BagError as exc:
            # A chunk that fails its CRC mid-bag, a truncated record: one line, exit status 1.
            self.exit_code = 1
            self._diag.problem(str(exc), ERROR)
            print(f'[FATAL] replay: {exc}', file=sys.stderr, flush=True)
            tail_s = 0.0
        if self._done.is_set():
            return
        self._finish(tail_s)

    def _start_tail(self):
        """At the bag's end: stop /clock, or let it run on clock_tail_s; return the tail's wall s.

        Nodes on use_sim_time run their timers (/diagnostics, once a bag second) on /clock: when
        it stops with the last message they never report the last second of the bag.
        """
        tail = self.params.clock_tail_s if self._clock_pub is not None else 0.0
        with self._lock:
            if tail <= 0 or not self._pacer.published or self.exit_code:
                self._last = None          # the bag is over: /clock stops with it
                return 0.0
            loop = self._last[2] if self._last is not None else 0
            self._clock_speed = self._pacer.rate or 1.0
            self._cap_ns = self._end_ns + int(tail * 1e9)
            self._last = (self._end_ns, time.monotonic(), loop)
        return tail / self._clock_speed

    def _finish(self, tail_s=0.0):
        # Readers acknowledge on the writer's heartbeat (Fast DDS: every 3 s), so this can take
        # that long; one deadline for all publishers.
        deadline = time.monotonic() + self.params.ack_timeout_s
        tail_end = time.monotonic() + tail_s
        for pub in self._pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                left = max(0.0, deadline - time.monotonic())
                if not pub.wait_for_all_acked(Duration(seconds=left)):
                    self.get_logger().warning(f'{pub.topic_name}: not every subscriber '
                                              'acknowledged the last messages')
        # The clock's tail runs beside the acknowledgement wait; the node ends after both.
        if self._done.wait(max(0.0, tail_end - time.monotonic())):
            return
        with self._lock:
            self._last = None
        self._diag.publish_final()
        if self.exit_code == 0:
            clock = ''
            if self._clock_pub is not None:
                # Where bag time stopped, as sent: /clock is best effort, so a subscriber may
                # not have had the last one.
                with self._clock_lock:
                    clock = f'; /clock stopped at {seconds_text(self._clock_ns)} s'
            self.get_logger().info(f'end of bag after {self._pacer.published} messages{clock}')
        self.context.try_shutdown()

    def _publish_clock(self, stamp_ns, loop):
        # Two threads publish (messages, timer): the clock never runs back within a pass; it
        # jumps back once per loop, to the bag's first stamp.
        with self._clock_lock:
            if loop == self._clock_loop:
                stamp_ns = max(stamp_ns, self._clock_ns)
            self._clock_ns, self._clock_loop = stamp_ns, loop
            msg = Clock()
            msg.clock = conv.ns_to_stamp(stamp_ns)
            self._clock_pub.publish(msg)

    def _tick_clock(self):
        with self._lock:
            last = self._last
        if last is None:
            return
        stamp_ns, deadline, loop = last
        if deadline is None:
            self._publish_clock(stamp_ns, loop)
            return
        # Between messages the bag time runs on at the replay rate from the last one's stamp.
        rate = self._clock_speed or self._pacer.rate
        ahead = max(0.0, time.monotonic() - deadline) * rate if rate > 0 else 0.0
        # Never past the bag's end (during a loop gap or the acknowledgement wait), but in the
        # tail (clock_tail_s).
        self._publish_clock(min(stamp_ns + int(ahead * 1e9), self._cap_ns), loop)

    def destroy_node(self):
        """Stop the replay thread and close the bag, then the node."""
        self._done.set()
        self._pacer.stop()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._bag.close()
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros replay --ros-args -p bag:=...``; 0 at the bag's end."""
    nodes = []

    def factory():
        nodes.append(ReplayNode())
        return nodes[-1]
    code = spin_node(factory, args)
    sys.exit(code or (nodes[0].exit_code if nodes else 0))


if __name__ == '__main__':
    main()

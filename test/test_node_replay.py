"""Replay node contract: every message arrives with the recorded bytes, in order; exit codes."""
import threading
import time

from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import NodeProcess, Probe
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import String

from monet_ros.bags import messages as m
from monet_ros.bags.reader import open_bag
from monet_ros.bags.writer import BagWriter
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.replay import profile_from_recorded, published_name

T0 = 1_700_000_000_000_000_000
CAMERA, COMMAND, LABEL = '/camera/image_raw', '/monet/command', '/monet/decision/label'
TYPES = {CAMERA: Image, COMMAND: TwistStamped, LABEL: String}


def _write_bag(path, n=12, period_ns=50_000_000):
    """A 0.55 s bag: images (sensor QoS), commands (command QoS), labels (decision QoS)."""
    with BagWriter(path) as w:
        w.add_topic(CAMERA, m.IMAGE, 'sensor')
        w.add_topic(COMMAND, m.TWIST_STAMPED, 'command')
        w.add_topic(LABEL, m.STRING, 'decision')
        for k in range(n):
            t = T0 + k * period_ns
            w.write(CAMERA, t, m.numpy_to_image(np.full((4, 6), k, np.uint8), stamp_ns=t,
                                                frame_id='camera'))
            w.write(COMMAND, t + 1000, m.command_to_msg(0.01 * k, -0.02 * k, stamp_ns=t))
            if k % 3 == 0:
                w.write(LABEL, t + 2000, m.string_to_msg(f'label{k}'))
    with open_bag(path) as bag:
        return [(msg.topic, msg.data) for msg in bag.messages()]


def _unpadded(received, recorded):
    """The payload as recorded: DDS pads serialized data to a multiple of 4 with zero bytes."""
    pad = len(received) - len(recorded)
    if 0 <= pad < 4 and received[len(recorded):] == bytes(pad) and len(received) % 4 == 0:
        return received[:len(recorded)]
    return received


def _same(received, recorded):
    return len(received) == len(recorded) and all(
        _unpadded(a, b) == b for a, b in zip(received, recorded))


class _RawSink:
    """Raw subscriptions on a probe: (topic, bytes) in arrival order per topic."""

    def __init__(self, probe, topics, depth=100):
        self.got = {t: [] for t in topics}
        self.lock = threading.Lock()
        self.subs = []
        for topic, (msg_type, reliable) in topics.items():
            # Deep reader queues: a probe slowed by a busy machine must not drop anything itself.
            profile = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliable
                                 else ReliabilityPolicy.BEST_EFFORT)
            self.subs.append(probe.node.create_subscription(
                msg_type, topic, self._cb(topic), profile, raw=True))

    def _cb(self, topic):
        def callback(data):
            with self.lock:
                self.got[topic].append(bytes(data))
        return callback

    def total(self):
        with self.lock:
            return sum(len(v) for v in self.got.values())


@pytest.mark.slow
def test_replay_identical_bytes_in_order_then_exit_0(tmp_path):
    """At rate 2 every message arrives unchanged and in order per topic; the node exits 0."""
    recorded = _write_bag(tmp_path / 'bag')
    with Probe('replay_probe') as probe:
        sink = _RawSink(probe, {CAMERA: (Image, False), COMMAND: (TwistStamped, True),
                                LABEL: (String, True)})
        # A command topic plays only where play_command_topics names it (with a WARN).
        params = {'bag': str(tmp_path / 'bag'), 'rate': 2.0, 'wait_for_subscribers': 1,
                  'topics': f'{CAMERA},{COMMAND},{LABEL}', 'play_command_topics': COMMAND}
        with NodeProcess('replay', params=params) as node:
            code = node.wait(30.0)
            probe.wait_for(lambda: sink.total() >= len(recorded), 5.0)
    assert code == 0, node.output
    for topic in TYPES:
        want = [data for t, data in recorded if t == topic]
        assert _same(sink.got[topic], want), f'{topic}: {len(sink.got[topic])} of {len(want)}'
    # Header stamps ride in the bytes: check one decoded message too.
    cmd = sink.got[COMMAND][3]
    steer, throttle, stamp = m.msg_to_command(m.deserialize(cmd, m.TWIST_STAMPED))
    assert stamp == T0 + 3 * 50_000_000 and abs(steer - 0.03) < 1e-12


@pytest.mark.slow
def test_selection_remap_loop_and_clock(tmp_path):
    """One topic, remapped, two passes at full speed; /clock follows the bag time."""
    recorded = _write_bag(tmp_path / 'bag')
    commands = [data for t, data in recorded if t == COMMAND]
    with Probe('replay_probe') as probe:
        sink = _RawSink(probe, {'/replayed/command': (TwistStamped, True),
                                CAMERA: (Image, False)})
        probe.subscribe(Clock, '/clock', qos.SENSOR)
        params = {'bag': str(tmp_path / 'bag'), 'rate': 1.0, 'topics': COMMAND,
                  'remap': f'{COMMAND}:=/replayed/command', 'play_command_topics': COMMAND,
                  'loop': True, 'max_loops': 2,
                  'publish_clock': True, 'wait_for_subscribers': 1}
        with NodeProcess('replay', params=params) as node:
            code = node.wait(30.0)
            probe.wait_for(lambda: sink.total() >= 2 * len(commands), 5.0)
    assert code == 0, node.output
    assert _same(sink.got['/replayed/command'], commands * 2) and sink.got[CAMERA] == []
    clock = [conv.stamp_to_ns(c.clock) for c in probe.messages('/clock')]
    assert clock and all(T0 <= c <= T0 + 12 * 50_000_000 for c in clock)
    # Within a pass the clock never runs back; it jumps back once, at the loop.
    assert sum(1 for a, b in zip(clock, clock[1:]) if b < a) <= 1


def test_published_names_in_a_namespace():
    """Bag names are absolute: as recorded at the root, node-relative in a namespace."""
    assert published_name(CAMERA, '/') == CAMERA
    assert published_name(CAMERA, '/car1') == 'camera/image_raw'
    for name in ('/tf', '/tf_static', '/clock', '/diagnostics', '/rosout'):
        assert published_name(name, '/car1') == name


@pytest.mark.slow
def test_in_a_namespace_recorded_topics_play_under_it_and_clock_stays_absolute(tmp_path):
    """``__ns:=/car1``: a recorded /camera/image_raw plays on /car1/camera/image_raw, /clock."""
    recorded = _write_bag(tmp_path / 'bag')
    frames = [data for t, data in recorded if t == CAMERA]
    with Probe('replay_probe_ns') as probe:
        sink = _RawSink(probe, {'/car1' + CAMERA: (Image, False), CAMERA: (Image, False)})
        probe.subscribe(Clock, '/clock', qos.SENSOR)
        params = {'bag': str(tmp_path / 'bag'), 'rate': 1.0, 'topics': CAMERA,
                  'publish_clock': True, 'wait_for_subscribers': 1,
                  'wait_for_topics': 'camera/image_raw'}
        with NodeProcess('replay', params=params, ros_args=('-r', '__ns:=/car1')) as node:
            code = node.wait(30.0)
            probe.wait_for(lambda: sink.total() >= len(frames), 5.0)
    assert code == 0, node.output
    assert len(sink.got['/car1' + CAMERA]) >= len(frames) - 2 and sink.got[CAMERA] == []
    assert probe.messages('/clock'), node.output


@pytest.mark.slow
def test_corrupt_bag_is_one_line_and_exit_1(tmp_path):
    """A truncated bag: exit status 1 and one line naming the file."""
    _write_bag(tmp_path / 'bag')
    storage = tmp_path / 'bag' / 'bag.mcap'
    data = storage.read_bytes()
    storage.write_bytes(data[:len(data) // 2])
    with NodeProcess('replay', params={'bag': str(tmp_path / 'bag')}) as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'bag.mcap' in lines[0] and 'Traceback' not in node.output


@pytest.mark.slow
def test_played_as_is_a_bag_publishes_no_command(tmp_path):
    """Default topics: camera and labels play, /monet/command is skipped with one warning."""
    recorded = _write_bag(tmp_path / 'bag')
    with Probe('replay_probe') as probe:
        sink = _RawSink(probe, {CAMERA: (Image, False), COMMAND: (TwistStamped, True),
                                LABEL: (String, True)})
        params = {'bag': str(tmp_path / 'bag'), 'rate': 0.0, 'wait_for_subscribers': 1}
        with NodeProcess('replay', params=params) as node:
            code = node.wait(30.0)
            want = sum(1 for t, _ in recorded if t != COMMAND)
            probe.wait_for(lambda: sink.total() >= want, 5.0)
    assert code == 0, node.output
    assert sink.got[COMMAND] == [] and len(sink.got[LABEL]) == 4
    warnings = [ln for ln in node.output.splitlines() if 'skipping' in ln]
    assert len(warnings) == 1 and COMMAND in warnings[0], node.output


def _flip_in_chunk(tmp_path):
    _write_bag(tmp_path / 'bag')
    storage = tmp_path / 'bag' / 'bag.mcap'
    data = bytearray(storage.read_bytes())
    data[len(data) // 3] ^= 0xFF
    storage.write_bytes(bytes(data))


@pytest.mark.slow
def test_damaged_bag_publishes_nothing_by_default(tmp_path):
    """The integrity check before playing finds a flipped chunk byte: exit 1, not one message."""
    _flip_in_chunk(tmp_path)
    with Probe('replay_probe') as probe:
        sink = _RawSink(probe, {CAMERA: (Image, False), LABEL: (String, True)})
        with NodeProcess('replay', params={'bag': str(tmp_path / 'bag'), 'rate': 0.0}) as node:
            assert node.wait(20.0) == 1
        time.sleep(0.5)  # anything in flight would arrive by now
    assert sink.total() == 0
    fatal = [ln for ln in node.output.splitlines() if '[FATAL]' in ln]
    assert len(fatal) == 1 and 'bag.mcap' in fatal[0] and 'CRC' in fatal[0]


@pytest.mark.slow
def test_corruption_found_while_playing_is_exit_1(tmp_path):
    """Unchecked (check_integrity false), a bad chunk fails its CRC mid-replay: exit 1."""
    _flip_in_chunk(tmp_path)
    params = {'bag': str(tmp_path / 'bag'), 'rate': 0.0, 'check_integrity': False}
    with NodeProcess('replay', params=params) as node:
        assert node.wait(20.0) == 1
    fatal = [ln for ln in node.output.splitlines() if '[FATAL]' in ln]
    assert len(fatal) == 1 and 'bag.mcap' in fatal[0] and 'CRC' in fatal[0]
    assert 'Traceback' not in node.output


@pytest.mark.slow
def test_unknown_topic_and_missing_bag(tmp_path):
    """Selecting a topic the bag lacks, or a missing bag, fails at start-up in one line."""
    _write_bag(tmp_path / 'bag')
    with NodeProcess('replay', params={'bag': str(tmp_path / 'bag'),
                                       'topics': '/not/there'}) as node:
        assert node.wait(20.0) == 1
    assert '/not/there' in node.output and 'Traceback' not in node.output
    with NodeProcess('replay', params={'bag': str(tmp_path / 'nobag')}) as node:
        assert node.wait(20.0) == 1
    assert 'nobag' in node.output


def test_padding_rule_itself():
    """Only up to three zero bytes that align the payload to 4 are forgiven."""
    assert _same([b'abcde\x00\x00\x00'], [b'abcde'])
    assert not _same([b'abcdef\x00\x00'], [b'abcde'])
    assert not _same([b'abcd\x00\x00\x00\x00'], [b'abcd'])
    assert not _same([b'abcdX\x00\x00\x00'], [b'abcd'])


def test_qos_from_recorded_profiles():
    """Reliability and durability follow the recording; depth is at least the minimum."""
    from monet_ros.bags.writer import QOS_PROFILES
    sensor = profile_from_recorded([QOS_PROFILES['sensor']], 10)
    assert sensor.reliability == ReliabilityPolicy.BEST_EFFORT and sensor.depth == 10
    latched = profile_from_recorded([QOS_PROFILES['latched']], 1)
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 1
    mixed = profile_from_recorded([QOS_PROFILES['sensor'], QOS_PROFILES['command']], 1)
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert profile_from_recorded([], 3).reliability == ReliabilityPolicy.RELIABLE

"""Record node contract: what was published is in a closed bag; a killed one keeps its flushes."""
import os
import signal
import time

from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from ros_harness import diagnostic_count, NodeProcess, Probe
from rosbags.interfaces import QosDurability, QosReliability
from sensor_msgs.msg import Image
from std_msgs.msg import String

from monet_ros.bags import messages as m
from monet_ros.bags.reader import BagError, open_bag
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.record import parse_topics

CMD, IMG, LABEL = '/rec/command', '/rec/image', '/rec/label'


def _wait_subscribed(probe, pubs, timeout=20.0):
    return probe.wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs), timeout)


def _recorded(probe, key, count, timeout=30.0):
    """Wait until the recorder's counter ``key`` (/diagnostics) reaches ``count``; whether it did.

    A fixed sleep was the wait before: a loaded host let it pass before the messages were in.
    """
    return probe.wait_for(lambda: diagnostic_count(probe, 'record', key) >= count, timeout)


def _publish(probe, cmd_pub, img_pub, n, period_s=0.02):
    for k in range(n):
        stamp = probe.node.get_clock().now().nanoseconds
        cmd_pub.publish(conv.command_to_msg(0.01 * k, 0.5, stamp_ns=stamp))
        if img_pub is not None:
            img_pub.publish(conv.numpy_to_image(np.full((3, 5), k, np.uint8), stamp_ns=stamp,
                                                frame_id='cam'))
        time.sleep(period_s)


@pytest.mark.slow
def test_discover_all_record_then_sigint_closes_bag(tmp_path):
    """Every topic seen is recorded with its type and QoS; SIGINT leaves a complete bag."""
    out = tmp_path / 'bag'
    n = 20
    with Probe('record_probe') as probe:
        cmd_pub = probe.publisher(TwistStamped, CMD, qos.COMMAND)
        img_pub = probe.publisher(Image, IMG, qos.SENSOR)
        label_pub = probe.publisher(String, LABEL, qos.LATCHED)
        label_pub.publish(String(data='LT'))      # before the recorder exists: latched
        probe.subscribe_diagnostics()
        with NodeProcess('record', params={'output': str(out), 'flush_period_s': 0.2}) as node:
            assert _wait_subscribed(probe, [cmd_pub, img_pub, label_pub]), node.output
            _publish(probe, cmd_pub, img_pub, n)
            # Every message in, then SIGINT (best-effort images may be fewer: then the deadline).
            _recorded(probe, 'received', 2 * n + 1)
            code = node.stop()
    assert code == 0, node.output
    with open_bag(out) as bag:                    # not recover: the bag must be complete
        assert bag.complete
        topics = bag.topics
        assert topics[CMD].msgtype == m.TWIST_STAMPED and topics[CMD].count == n
        assert topics[LABEL].count == 1 and topics[IMG].count >= n - 3
        assert '/rosout' not in topics
        assert topics[LABEL].qos[0].durability == QosDurability.TRANSIENT_LOCAL
        assert topics[IMG].qos[0].reliability == QosReliability.BEST_EFFORT
        assert topics[CMD].qos[0].reliability == QosReliability.RELIABLE
        cmds = [m.msg_to_command(msg.decode()) for msg in bag.messages(CMD)]
        images = [int(m.image_to_numpy(msg.decode())[0, 0]) for msg in bag.messages(IMG)]
        label = next(bag.messages(LABEL)).decode().data
        stamps = [msg.stamp_ns for msg in bag.messages()]
    assert [round(s, 6) for s, _, _ in cmds] == [round(0.01 * k, 6) for k in range(n)]
    assert images == sorted(images) and label == 'LT'
    assert stamps == sorted(stamps)


@pytest.mark.slow
def test_explicit_topic_with_type_only(tmp_path):
    """With topics given, only they are recorded."""
    out = tmp_path / 'bag'
    with Probe('record_probe') as probe:
        cmd_pub = probe.publisher(TwistStamped, CMD, qos.COMMAND)
        img_pub = probe.publisher(Image, IMG, qos.SENSOR)
        probe.subscribe_diagnostics()
        params = {'output': str(out), 'topics': f'{CMD}:geometry_msgs/msg/TwistStamped'}
        with NodeProcess('record', params=params) as node:
            assert _wait_subscribed(probe, [cmd_pub]), node.output
            _publish(probe, cmd_pub, img_pub, 5)
            _recorded(probe, 'received', 5)
            assert node.stop() == 0
    with open_bag(out) as bag:
        assert list(bag.topics) == [CMD] and bag.topics[CMD].count == 5


def test_topic_names_are_taken_in_the_node_namespace():
    """A relative name is in the recorder's namespace, /name absolute; private names refused."""
    assert parse_topics('camera/image_raw,/x:std_msgs/msg/String') == {
        '/camera/image_raw': None, '/x': 'std_msgs/msg/String'}
    assert parse_topics('camera/image_raw,/tf', '/car1') == {
        '/car1/camera/image_raw': None, '/tf': None}
    for bad in ('~private', '1scan', ':std_msgs/msg/String'):
        with pytest.raises(ValueError, match='topic'):
            parse_topics(bad)


@pytest.mark.slow
def test_killed_recorder_keeps_flushed_messages(tmp_path):
    """SIGKILL after a flush: the unclosed bag is refused plainly but recovers every message."""
    out = tmp_path / 'bag'
    with Probe('record_probe') as probe:
        cmd_pub = probe.publisher(TwistStamped, CMD, qos.COMMAND)
        probe.subscribe_diagnostics()
        params = {'output': str(out), 'topics': CMD, 'flush_period_s': 0.1}
        with NodeProcess('record', params=params) as node:
            assert _wait_subscribed(probe, [cmd_pub]), node.output
            _publish(probe, cmd_pub, None, 10)
            _recorded(probe, 'flushed', 10)       # all 10 flushed (reported), then SIGKILL
            os.killpg(node.proc.pid, signal.SIGKILL)
            node.proc.wait(10.0)
    with pytest.raises(BagError, match='never closed|truncated'):
        open_bag(out)
    with open_bag(out, recover=True) as bag:
        assert bag.recovered and bag.topics[CMD].count == 10


@pytest.mark.slow
def test_existing_output_is_one_line(tmp_path):
    """A bag is never overwritten: an existing output path fails at start-up."""
    (tmp_path / 'bag').mkdir()
    with NodeProcess('record', params={'output': str(tmp_path / 'bag')}) as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'exists already' in lines[0]

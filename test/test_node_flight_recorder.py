"""Flight recorder node contract: a snapshot for a hand-over and one by hand, none otherwise.

The node alone (monet_ros/nodes/flight_recorder.py) against a probe that publishes the stack's
topics; the snapshots are read back from its output_dir (docs/flight_recorder.md).
"""
import time

import numpy as np
import pytest
from ros_harness import diagnostic_count, NodeProcess, Probe
from sensor_msgs.msg import Image
from std_msgs.msg import Bool, Float32, String
from std_srvs.srv import Trigger

from monet_ros.bags import snapshots as fmt
from monet_ros.bags.reader import open_bag
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

pytestmark = pytest.mark.slow

NAME = 'flight_recorder'


def _complete(folder):
    if not folder.is_dir():
        return []
    return [i for i in fmt.list_snapshots(folder) if not i.problem]


def test_handover_and_manual_snapshots_with_their_window_and_nothing_else(tmp_path):
    out = tmp_path / 'snapshots'
    params = {'output_dir': str(out), 'before_s': 1.0, 'after_s': 0.5, 'fsync': False,
              'discovery_period_s': 0.2, 'entropy_threshold': 5.0}
    with Probe('flight_recorder_probe') as probe:
        source = probe.publisher(String, '/hybrid/source', qos.LATCHED)
        sha = probe.publisher(String, '/monet/model_sha256', qos.LATCHED)
        camera = probe.publisher(Image, '/camera/image_raw', qos.SENSOR)
        entropy = probe.publisher(Float32, '/monet/decision/entropy', qos.DECISION)
        arm = probe.publisher(Bool, '/vehicle/arm', qos.COMMAND)
        probe.subscribe_diagnostics()
        source.publish(String(data='monet: confident'))
        sha.publish(String(data='cd' * 32))
        client = probe.node.create_client(Trigger, f'/{NAME}/snapshot')
        with NodeProcess(NAME, params=params) as node:
            pubs = (source, sha, camera, entropy, arm)
            assert probe.wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs),
                                  60.0), node.output

            def frames(seconds):
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    stamp = probe.node.get_clock().now().nanoseconds
                    camera.publish(conv.numpy_to_image(np.zeros((6, 8), np.uint8),
                                                       stamp_ns=stamp, frame_id='camera'))
                    entropy.publish(Float32(data=0.5))
                    time.sleep(0.05)
            frames(1.5)
            arm.publish(Bool(data=True))        # arming is no trigger; only its drop is
            source.publish(String(data='controller: entropy 1.3 above 1.1'))
            frames(1.0)
            assert probe.wait_for(lambda: len(_complete(out)) == 1, 60.0), node.output
            assert client.wait_for_service(timeout_sec=30.0)
            future = client.call_async(Trigger.Request())
            assert probe.wait_for(future.done, 30.0)
            assert future.result().success, future.result().message
            frames(1.0)
            assert probe.wait_for(lambda: len(_complete(out)) == 2, 60.0), node.output
            assert probe.wait_for(
                lambda: diagnostic_count(probe, NAME, 'snapshots') == 2, 30.0), node.output
            assert diagnostic_count(probe, NAME, 'buffered_bytes') > 0
            assert diagnostic_count(probe, NAME, 'triggers_handover') == 1
            assert diagnostic_count(probe, NAME, 'triggers_manual') == 1
            assert node.stop() == 0, node.output
    assert 'Traceback' not in node.output, node.output
    infos = fmt.list_snapshots(out)
    assert [i.triggers for i in infos] == [('handover',), ('manual',)], infos
    handover = infos[0]
    assert handover.detail == 'monet -> controller: entropy 1.3 above 1.1'
    assert handover.model_sha256 == 'cd' * 32
    assert (handover.before_s, handover.after_s) == (1.0, 0.5)
    with open_bag(handover.path) as bag:
        assert {'/camera/image_raw', '/hybrid/source', '/monet/model_sha256',
                '/monet/decision/entropy'} <= set(bag.topics)
        t = fmt.read_custom_data(handover.path)[fmt.TRIGGER_TIME_NS]
        stamps = [msg.stamp_ns for msg in bag.messages('/camera/image_raw')]
        assert stamps and min(stamps) >= int(t) - 10**9 and max(stamps) <= int(t) + 10**9 // 2
    assert f'wrote snapshot {handover.path}' in node.output


def test_start_up_refuses_without_output_dir_in_one_line():
    with NodeProcess(NAME) as node:
        assert node.wait(60.0) == 1
    lines = [line for line in node.output.splitlines() if line.strip()]
    assert len(lines) == 1 and 'output_dir' in lines[0], node.output

"""Camera node contract: folder and video sources over real DDS, diagnostics, start-up errors."""
import cv2
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, NodeProcess, Probe
from sensor_msgs.msg import Image

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

TOPIC = '/camera/image_raw'
# Best effort as the node offers, but deep: a probe slowed by a busy machine must not drop.
DEEP = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


def _status(probe, name='camera'):
    s = diagnostic(probe, name)
    return None if s is None else s.values


def test_image_folder_published_in_order_with_stamps(tmp_path):
    """A looping folder of colour PNGs arrives as mono8 frames, in order, stamped, frame_id set."""
    folder = tmp_path / 'imgs'
    folder.mkdir()
    levels = [30, 130, 230]
    for k, level in enumerate(levels):
        cv2.imwrite(str(folder / f'{k}.png'), np.full((6, 8, 3), level, np.uint8))
    with Probe('camera_probe') as probe:
        probe.subscribe(Image, TOPIC, DEEP)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        params = {'source': str(folder), 'rate_hz': 20.0, 'loop': True, 'frame_id': 'cam_test',
                  'trace_file': str(tmp_path / 'camera.trace')}
        with NodeProcess('camera', params=params) as node:
            msgs = probe.wait_for_messages(TOPIC, count=8, timeout=30.0)
            assert len(msgs) >= 8, node.output
            assert probe.wait_for(lambda: _status(probe) is not None, 10.0), node.output
            assert node.alive()
            assert node.stop() == 0
    now_ns = probe.node.get_clock().now().nanoseconds
    values = []
    for m in msgs:
        assert m.encoding == 'mono8' and (m.height, m.width) == (6, 8)
        assert m.header.frame_id == 'cam_test'
        values.append(int(conv.image_to_numpy(m, encoding='mono8')[0, 0]))
    # In order, round and round (the first frame may go before the probe is matched).
    start = levels.index(values[0])
    assert values == [levels[(start + k) % 3] for k in range(len(values))]
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in msgs]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # trace_file: every frame published is recorded under its stamp.
    traced = [line.split() for line in (tmp_path / 'camera.trace').read_text().splitlines()]
    assert {kind for kind, _, _ in traced} == {'publish'}
    assert set(stamps) <= {int(stamp) for _, stamp, _ in traced}
    assert abs(now_ns - stamps[-1]) < 10e9
    gaps = np.diff(stamps) / 1e9
    assert 0.03 < float(np.median(gaps)) < 0.1   # about 1 / 20 Hz
    status = _status(probe)
    assert status['source'].startswith('folder') and int(status['frames']) >= 1


def test_video_file_then_finished(tmp_path):
    """A short video is published frame by frame, then the node stays up and reports the end."""
    path = tmp_path / 'clip.avi'
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'FFV1'), 10, (32, 24))
    levels = [40, 80, 120, 160]
    for level in levels:
        writer.write(np.full((24, 32, 3), level, np.uint8))
    writer.release()
    with Probe('camera_probe') as probe:
        probe.subscribe(Image, TOPIC, DEEP)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        params = {'source': str(path), 'rate_hz': 5.0, 'wait_for_subscriber': True}
        with NodeProcess('camera', params=params) as node:
            finished = probe.wait_for(
                lambda: (_status(probe) or {}).get('state') == 'finished', 30.0)
            assert finished, node.output
            assert node.alive()
    values = [int(conv.image_to_numpy(m).mean()) for m in probe.messages(TOPIC)]
    # Each frame once, in order: the node held the first frame until the probe matched.
    assert values == levels


def test_missing_folder_is_one_line_and_exit_1(tmp_path):
    """A missing source fails at start-up: exit status 1, one line naming the path."""
    missing = tmp_path / 'nowhere'
    with NodeProcess('camera', params={'source': str(missing), 'kind': 'folder'}) as node:
        code = node.wait(20.0)
    assert code == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and '[FATAL]' in lines[0] and str(missing) in lines[0]


def test_bad_parameter_is_one_line(tmp_path):
    """An out-of-range rate is refused with one clear line, not a traceback."""
    with NodeProcess('camera', params={'source': str(tmp_path), 'rate_hz': 1000.0}) as node:
        code = node.wait(20.0)
    assert code == 1
    assert 'Traceback' not in node.output and 'rate_hz' in node.output

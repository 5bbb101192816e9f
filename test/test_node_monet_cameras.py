"""The monet node drives from a D435i's own streams: any encoding, any size, raw or compressed.

The node is fed what realsense-ros publishes (rgb8 1280x720 with its CameraInfo, mono8 848x480
infrared without one, jpeg on image_transport's ``.../compressed``); each command must equal the
policy on the model crop that the one camera rule (sensors/camera_input.py ``to_model_crop``,
the training view's crop resized once) makes of it.
"""
import time

import cv2
import numpy as np
import pytest
from ros_harness import NodeProcess, Probe
from sensor_msgs.msg import CameraInfo, CompressedImage
import test_node_monet
from test_node_monet import _assert_command, _map, CMD, Rig

from monet_ros.model.inference import Policy
from monet_ros.navigation.topology_map import to_model_input
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sensors import camera_input as ci
from monet_ros.sensors.preprocess import to_model_range

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

# The tiny models of the monet node's own contract test (a module-scoped fixture).
models = test_node_monet.models


def _scene(height, width, seed):
    """A smooth random grey scene (so resampling differences stay small)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (height // 16, width // 16), dtype=np.uint8)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)


def _drive(rig, send, topology_map, timeout=40.0):
    """Send map + frame (``send(stamp)``) under one fresh stamp until a command comes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        while rig.now() - rig.newest_map_ns < 300_000_000:
            time.sleep(0.02)
        stamp = rig.now()
        rig.send_map(topology_map, stamp)
        send(stamp)
        if rig.probe.wait_for(lambda: rig.stamped(CMD, stamp), 0.5):
            return stamp, rig.stamped(CMD, stamp)[0]
    raise AssertionError('no /monet/command within the timeout')


def _on_crop(policy, pixels, encoding, source, topology_map):
    """The policy on the model crop the node makes (direct_crop, its default): one resize."""
    crop = ci.to_model_crop(pixels, encoding, ci.view_map(source), policy.preprocess_cfg)
    return policy.run_prepared(to_model_range(crop)[None, None],
                               to_model_input(topology_map)[None])


def _value(probe, key):
    """The monet node's latest /diagnostics value of ``key`` ('' before any)."""
    for msg in reversed(probe.messages('/diagnostics')):
        for status in msg.status:
            if status.name == 'monet':
                values = {kv.key: kv.value for kv in status.values}
                if key in values:
                    return values[key]
    return ''


def _camera_info(width, height, fx, cx, cy):
    msg = CameraInfo(width=width, height=height, distortion_model='plumb_bob')
    msg.k = [fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0]
    msg.header.frame_id = 'camera_color_optical_frame'
    return msg


def test_raw_streams_of_any_encoding_and_size_drive_through_the_camera_rule(models):
    """rgb8 1280x720 + CameraInfo, mono8 848x480 by its size, bgra8 with a hand-set hfov."""
    policy = Policy.load(models['pt'])
    with Probe('monet_cam_probe') as probe, NodeProcess('monet', params={
            'model_path': str(models['pt']), 'num_threads': 1,
            'max_frame_age_s': 2.0}) as node:
        rig = Rig(probe)
        info_pub = probe.publisher(CameraInfo, '/camera/camera_info', qos.SENSOR)
        # The colour stream with its CameraInfo: a principal point off centre, as calibrated.
        info = _camera_info(1280, 720, 925.0, 650.0, 350.0)

        def info_known():
            info_pub.publish(info)
            return _value(probe, 'camera_info').startswith('1280x720 fx 925.0')
        assert probe.wait_for(info_known, 30.0), node.output
        grey = _scene(720, 1280, 1)
        rgb = np.repeat(grey[:, :, None], 3, axis=2)
        stamp, cmd = _drive(rig, lambda s: rig.image_pub.publish(
            conv.numpy_to_image(rgb, stamp_ns=s, frame_id='camera')), _map(0))
        source = ci.Intrinsics.from_camera_info(1280, 720, info.k)
        view = ci.to_training_view(ci.to_grey(rgb, 'rgb8'), ci.view_map(source))
        _assert_command(cmd, _on_crop(policy, rgb, 'rgb8', source, _map(0)), stamp)
        # Without the CameraInfo it would have been the 69 deg default: a different view.
        default = ci.to_training_view(grey, ci.view_map(ci.Intrinsics.from_hfov(1280, 720, 69.)))
        assert np.abs(default.astype(int) - view).mean() > 2.0
        # Infrared 848x480 mono8 without a CameraInfo of its size: the D435i's 87 deg.
        infra = _scene(480, 848, 2)
        stamp, cmd = _drive(rig, lambda s: rig.image_pub.publish(
            conv.numpy_to_image(infra, stamp_ns=s, frame_id='camera')), _map(1))
        _assert_command(cmd, _on_crop(policy, infra, 'mono8',
                                      ci.Intrinsics.from_hfov(848, 480, 87.0), _map(1)), stamp)
        assert 'covers 100%' in node.output
    assert 'Traceback' not in node.output


def test_compressed_transport_drives_from_jpeg(models):
    """image_transport:=compressed takes CompressedImage jpeg on .../image_raw/compressed."""
    policy = Policy.load(models['pt'])
    grey = _scene(480, 640, 3)
    jpeg = cv2.imencode('.jpg', cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    decoded = ci.decode_compressed('jpeg', jpeg)
    with Probe('monet_jpeg_probe') as probe, NodeProcess('monet', params={
            'model_path': str(models['pt']), 'num_threads': 1, 'image_transport': 'compressed',
            'max_frame_age_s': 2.0}) as node:
        rig = Rig(probe)
        pub = probe.publisher(CompressedImage, '/camera/image_raw/compressed', qos.SENSOR)

        def send(stamp):
            # A bare 'jpeg' names no stream: at 640x480 it is taken as the training camera (a
            # 'bgr8; jpeg compressed bgr8' of that size would need its CameraInfo).
            msg = CompressedImage(format='jpeg', data=jpeg)
            msg.header.stamp = conv.ns_to_stamp(stamp)
            pub.publish(msg)
        stamp, cmd = _drive(rig, send, _map(2))
        _assert_command(cmd, policy(decoded, _map(2)), stamp)
    assert 'Traceback' not in node.output


def test_an_unknown_transport_is_one_line(models):
    """image_transport must be raw or compressed."""
    with NodeProcess('monet', params={'model_path': str(models['pt']),
                                      'image_transport': 'theora'}) as node:
        assert node.wait(timeout=60.0) == 1
    fatal = [line for line in node.output.splitlines() if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and "image_transport 'theora': choose one of raw, compressed" in (
        fatal[0])


@pytest.mark.parametrize('encoding', ['bgra8', 'mono16'])
def test_other_encodings_at_the_training_size(models, encoding):
    """bgra8 (with the training camera's CameraInfo) and mono16 at 640x480 drive as mono8."""
    policy = Policy.load(models['pt'])
    grey = _scene(480, 640, 4)
    if encoding == 'bgra8':
        pixels = np.dstack([grey, grey, grey, np.full_like(grey, 255)])
        data, step = pixels.tobytes(), 640 * 4
    else:
        data, step = ((grey.astype('<u2') << 8) | 0x55).tobytes(), 640 * 2
    with Probe('monet_enc_probe') as probe, NodeProcess('monet', params={
            'model_path': str(models['pt']), 'num_threads': 1, 'max_frame_age_s': 2.0}):
        rig = Rig(probe)
        if encoding == 'bgra8':
            # A colour frame needs its CameraInfo even at 640x480 (it is not the training
            # camera by size alone): here one with the training camera's own intrinsics.
            train = ci.training_intrinsics()
            info_pub = probe.publisher(CameraInfo, '/camera/camera_info', qos.SENSOR)
            info = _camera_info(640, 480, train.fx, train.cx, train.cy)

            def info_known():
                info_pub.publish(info)
                return _value(probe, 'camera_info').startswith('640x480')
            assert probe.wait_for(info_known, 30.0)

        def send(stamp):
            msg = conv.numpy_to_image(grey, stamp_ns=stamp, frame_id='camera')
            msg.encoding, msg.step, msg.data = encoding, step, data
            rig.image_pub.publish(msg)
        stamp, cmd = _drive(rig, send, _map(3))
        _assert_command(cmd, policy(grey, _map(3)), stamp)

"""Shared node pieces: message conversions (no rclpy.init needed) and typed parameters."""
import dataclasses
import math

import numpy as np
import pytest
import rclpy
from rclpy.exceptions import InvalidParameterValueException

from monet_ros.nodes import conversions as conv
from monet_ros.nodes.params import declare_params, param


def test_image_round_trip_mono_and_rgb():
    """numpy -> Image -> numpy is exact for mono8 and rgb8, stamp preserved."""
    rng = np.random.default_rng(0)
    mono = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    rgb = rng.integers(0, 256, (8, 6, 3), dtype=np.uint8)
    m = conv.numpy_to_image(mono, stamp_ns=1_500_000_123, frame_id='camera')
    assert m.encoding == 'mono8' and m.step == 64
    assert conv.stamp_to_ns(m.header.stamp) == 1_500_000_123
    np.testing.assert_array_equal(conv.image_to_numpy(m, encoding='mono8'), mono)
    r = conv.numpy_to_image(rgb, stamp_ns=0, frame_id='map')
    np.testing.assert_array_equal(conv.image_to_numpy(r), rgb)


def test_image_with_row_padding():
    """A step longer than the row (padded rows) is read correctly."""
    mono = np.arange(12, dtype=np.uint8).reshape(3, 4)
    m = conv.numpy_to_image(mono, stamp_ns=0, frame_id='c')
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = mono
    m.step = 6
    m.data = padded.tobytes()
    np.testing.assert_array_equal(conv.image_to_numpy(m), mono)


@pytest.mark.parametrize('mutate, expect', [
    (lambda m: setattr(m, 'encoding', '16UC1'), 'encoding'),
    (lambda m: setattr(m, 'step', 3), 'step'),
    (lambda m: setattr(m, 'data', bytes(5)), 'bytes'),
])
def test_bad_images_are_rejected(mutate, expect):
    """Wrong encoding, a short step, or a wrong data length raise ValueError naming the issue."""
    m = conv.numpy_to_image(np.zeros((4, 4), np.uint8), stamp_ns=0, frame_id='c')
    mutate(m)
    with pytest.raises(ValueError, match=expect):
        conv.image_to_numpy(m)


def test_image_expected_size_and_encoding():
    """An image of the wrong size or encoding for the caller is rejected."""
    m = conv.numpy_to_image(np.zeros((4, 4), np.uint8), stamp_ns=0, frame_id='c')
    with pytest.raises(ValueError, match='4x4'):
        conv.image_to_numpy(m, height=480, width=640)
    with pytest.raises(ValueError, match='rgb8'):
        conv.image_to_numpy(m, encoding='rgb8')


def test_command_and_validity():
    """Command fields follow the README's message conventions; bad values are invalid."""
    msg = conv.command_to_msg(0.25, -0.5, stamp_ns=42)
    assert msg.twist.angular.z == 0.25 and msg.twist.linear.x == -0.5
    assert conv.msg_to_command(msg) == (0.25, -0.5, 42)
    assert conv.command_is_valid(1.0, -1.0)
    for bad in [(math.nan, 0.0), (0.0, math.inf), (1.01, 0.0), (0.0, -1.5)]:
        assert not conv.command_is_valid(*bad)


def test_pose_and_float_array_round_trip():
    """Yaw survives the quaternion; class labels ride in dim[0].label."""
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        x, y, yaw2, ns = conv.msg_to_pose(conv.pose_to_msg(1.0, -2.0, yaw, stamp_ns=7))
        assert (x, y, ns) == (1.0, -2.0, 7) and abs(math.remainder(yaw2 - yaw, 2 * math.pi)) < 1e-9
    values, labels = conv.float_array_values(conv.float_array([0.1, 0.9], ['ST', 'LT']))
    np.testing.assert_allclose(values, [0.1, 0.9], rtol=1e-6)
    assert labels == ['ST', 'LT']


@dataclasses.dataclass
class _Params:
    rate_hz: float = dataclasses.field(default=30.0, metadata=param('rate', range=(1.0, 60.0)))
    device: str = dataclasses.field(default='/dev/video0', metadata=param('device'))
    size: tuple = dataclasses.field(default=(640, 480), metadata=param('size'))
    verbose: bool = dataclasses.field(default=False, metadata=param('verbose'))


_Params.__annotations__['size'] = tuple[int, ...]


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_declare_params_defaults_overrides_and_ranges(context):
    """Defaults come from the dataclass, overrides from ROS, out-of-range values are refused."""
    node = rclpy.create_node('p', context=context, parameter_overrides=[
        rclpy.parameter.Parameter('rate_hz', value=10.0)])
    try:
        p = declare_params(node, _Params)
        assert p == _Params(rate_hz=10.0)
        desc = node.describe_parameter('rate_hz')
        assert desc.read_only and desc.floating_point_range[0].to_value == 60.0
    finally:
        node.destroy_node()
    node = rclpy.create_node('q', context=context, parameter_overrides=[
        rclpy.parameter.Parameter('rate_hz', value=100.0)])
    try:
        with pytest.raises(InvalidParameterValueException):
            declare_params(node, _Params)
    finally:
        node.destroy_node()


def test_node_and_bag_builders_are_one_code_path():
    """A node's message and a bag's message of the same values carry the same CDR content.

    nodes/conversions.py builds with bags/messages.py and rclpy's classes, so the two cannot
    drift apart (checks included).
    """
    from rclpy.serialization import serialize_message

    from monet_ros.bags import messages as bagmsg
    rng = np.random.default_rng(1)
    pixels = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    ranges = rng.uniform(0.1, 20.0, 1081).astype(np.float32)
    cases = [
        ('numpy_to_image', (pixels,), {'stamp_ns': 12_000_000_345, 'frame_id': 'camera'}),
        ('command_to_msg', (0.25, -0.5), {'stamp_ns': 7, 'frame_id': 'base_link'}),
        ('pose_to_msg', (1.5, -2.0, 0.3), {'stamp_ns': 9, 'frame_id': 'map'}),
        ('scan_to_msg', (ranges,), {'angle_min': -2.356, 'angle_increment': 0.00436,
                                    'range_min': 0.02, 'range_max': 20.0, 'stamp_ns': 11,
                                    'frame_id': 'laser'}),
        ('float_array', ([0.1, 0.2, 0.3, 0.4], ['ST', 'LT', 'RT', 'CA']), {}),
    ]
    for name, args, kwargs in cases:
        node_msg = getattr(conv, name)(*args, **kwargs)
        bag_msg = getattr(bagmsg, name)(*args, **kwargs)
        msgtype = bagmsg.msgtype_of(bag_msg)
        # Through rosbags' reader, so alignment padding (which rclpy leaves unset) is zeroed.
        node_cdr = bagmsg.serialize(bagmsg.deserialize(serialize_message(node_msg), msgtype))
        assert node_cdr == bagmsg.serialize(bag_msg), name
    # The bag side's checks now hold for the nodes too.
    with pytest.raises(ValueError, match='commas'):
        conv.float_array([1.0, 2.0], ['a,b', 'c'])
    with pytest.raises(ValueError, match='does not fit'):
        conv.numpy_to_image(pixels, stamp_ns=0, frame_id='c', encoding='rgb8')
    with pytest.raises(ValueError, match='int32'):
        conv.ns_to_stamp(2**31 * 1_000_000_000)

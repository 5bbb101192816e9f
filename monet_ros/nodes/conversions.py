"""Message <-> numpy conversions shared by the nodes; every check raises ValueError with a reason.

Stamps are int nanoseconds in the ROS-free cores; these helpers are the only place that converts.
"""
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

_CHANNELS = {'mono8': 1, 'rgb8': 3, 'bgr8': 3}


def stamp_to_ns(stamp):
    """builtin_interfaces/Time -> int nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns):
    """Int nanoseconds -> builtin_interfaces/Time."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def image_to_numpy(msg, *, encoding=None, height=None, width=None):
    """Return the pixels of a sensor_msgs/Image as (H, W) or (H, W, 3) uint8, validated.

    ``encoding``, ``height`` and ``width`` are what the caller expects; a mismatch, a step that
    does not fit the row size, or a data length that does not fit step * height is an error.
    """
    if msg.encoding not in _CHANNELS:
        raise ValueError(f'unsupported image encoding {msg.encoding!r}')
    if encoding is not None and msg.encoding != encoding:
        raise ValueError(f'expected encoding {encoding!r}, got {msg.encoding!r}')
    if (height is not None and msg.height != height) or (width is not None and msg.width != width):
        raise ValueError(f'expected {height}x{width} image, got {msg.height}x{msg.width}')
    channels = _CHANNELS[msg.encoding]
    row = msg.width * channels
    if msg.step < row:
        raise ValueError(f'image step {msg.step} is shorter than a row ({row} bytes)')
    if len(msg.data) != msg.step * msg.height:
        raise ValueError(f'image data has {len(msg.data)} bytes, expected step*height = '
                         f'{msg.step * msg.height}')
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
    pixels = buf[:, :row]
    # (H, step) -> (H, W, C); drop the channel axis for mono.
    pixels = pixels.reshape(msg.height, msg.width, channels)
    return pixels[:, :, 0].copy() if channels == 1 else pixels.copy()


def numpy_to_image(pixels, *, stamp_ns, frame_id, encoding=None):
    """Build a sensor_msgs/Image from (H, W) mono8 or (H, W, 3) rgb8 uint8 pixels."""
    pixels = np.ascontiguousarray(pixels)
    if pixels.dtype != np.uint8:
        raise ValueError(f'image pixels must be uint8, got {pixels.dtype}')
    if pixels.ndim == 2:
        encoding = encoding or 'mono8'
        channels = 1
    elif pixels.ndim == 3 and pixels.shape[2] == 3:
        encoding = encoding or 'rgb8'
        channels = 3
    else:
        raise ValueError(f'image pixels must be (H, W) or (H, W, 3), got {pixels.shape}')
    msg = Image()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(pixels.shape[0]), int(pixels.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels
    msg.data = pixels.tobytes()
    return msg


def command_to_msg(steering, throttle, *, stamp_ns, frame_id='base_link'):
    """Build a command TwistStamped: angular.z = steering (+ left), linear.x = throttle."""
    msg = TwistStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.twist.angular.z = float(steering)
    msg.twist.linear.x = float(throttle)
    return msg


def msg_to_command(msg):
    """Return (steering, throttle, stamp_ns) of a command TwistStamped (not validated)."""
    return msg.twist.angular.z, msg.twist.linear.x, stamp_to_ns(msg.header.stamp)


def command_is_valid(steering, throttle):
    """Whether both values are finite and inside [-1, 1] (invalid commands are never clipped)."""
    return all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in (steering, throttle))


def float_array(values, labels=None):
    """Build a Float32MultiArray; ``labels`` (class names) go comma-separated in dim[0].label."""
    values = np.asarray(values, dtype=np.float32).ravel()
    msg = Float32MultiArray()
    label = ','.join(labels) if labels is not None else ''
    msg.layout.dim = [MultiArrayDimension(label=label, size=int(values.size),
                                          stride=int(values.size))]
    msg.data = values.tolist()
    return msg


def float_array_values(msg):
    """Return (values as float32 array, labels list or None) of a Float32MultiArray."""
    values = np.asarray(msg.data, dtype=np.float32)
    labels = None
    if msg.layout.dim and msg.layout.dim[0].label:
        labels = msg.layout.dim[0].label.split(',')
    return values, labels


def pose_to_msg(x, y, yaw, *, stamp_ns, frame_id='map'):
    """Build a planar PoseStamped (z = 0, rotation about z by ``yaw``)."""
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    msg.pose.orientation.z = math.sin(yaw / 2.0)
    msg.pose.orientation.w = math.cos(yaw / 2.0)
    return msg


def msg_to_pose(msg):
    """Return (x, y, yaw, stamp_ns) of a PoseStamped (yaw from the quaternion; tilt ignored)."""
    q = msg.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return msg.pose.position.x, msg.pose.position.y, yaw, stamp_to_ns(msg.header.stamp)


def scan_to_msg(ranges, *, angle_min, angle_increment, range_min, range_max, stamp_ns,
                frame_id='laser', scan_time=0.025):
    """Build a LaserScan from a ranges array and its geometry."""
    ranges = np.asarray(ranges, dtype=np.float32)
    msg = LaserScan()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.angle_min = float(angle_min)
    msg.angle_increment = float(angle_increment)
    msg.angle_max = float(angle_min + angle_increment * (ranges.size - 1))
    msg.time_increment = float(scan_time / max(ranges.size, 1))
    msg.scan_time = float(scan_time)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.ranges = ranges.tolist()
    return msg


def msg_to_scan(msg):
    """Return (ranges float32 array, dict of scan geometry, stamp_ns) of a LaserScan."""
    geometry = {'angle_min': msg.angle_min, 'angle_increment': msg.angle_increment,
                'range_min': msg.range_min, 'range_max': msg.range_max}
    return np.asarray(msg.ranges, dtype=np.float32), geometry, stamp_to_ns(msg.header.stamp)

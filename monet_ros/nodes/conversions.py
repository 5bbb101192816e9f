"""Message <-> numpy conversions shared by the nodes; every check raises ValueError with a reason.

Stamps are int nanoseconds in the ROS-free cores. Builders here make rclpy message objects; the
readers are the duck-typed ones of monet_ros.bags.messages (they only read fields, so the same
validated code serves rclpy messages and rosbags' typestore objects).
"""
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from monet_ros.bags.messages import (  # noqa: F401 - re-exported readers
    float_array_values, image_to_numpy, msg_to_command, msg_to_pose, msg_to_scan,
    time_to_ns as stamp_to_ns)


def ns_to_stamp(ns):
    """Int nanoseconds -> builtin_interfaces/Time."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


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

"""rclpy messages from plain values: the builders of monet_ros.bags.messages with rclpy's classes.

Stamps are int nanoseconds in the ROS-free cores. There is one set of builders and readers
(bags/messages.py, ROS-free); ``RCLPY`` tells it where rclpy's message classes are and how
rclpy fills array fields, so a node's message passes exactly the checks a bag's does. The
readers are duck-typed and serve rclpy messages as they are.
"""
import array
import functools
import importlib

from monet_ros.bags import messages as bagmsg
# Re-exported readers: the nodes read messages with the bags' validated code.
from monet_ros.bags.messages import (  # noqa: F401
    float_array_values, image_to_numpy, msg_to_command, msg_to_pose, msg_to_scan)
from monet_ros.bags.messages import time_to_ns as stamp_to_ns  # noqa: F401
# The one command-validity rule (real, finite, in [-1, 1]), the bridge's and the arbiter's too.
from monet_ros.vehicle.command import command_is_valid  # noqa: F401


@functools.lru_cache(maxsize=None)
def message_class(msgtype):
    """Return the rclpy message class of a type name 'pkg/msg/Name' (e.g. 'sensor_msgs/msg/Image').

    The node layer's one lookup: the message builders (``RCLPY``), and replay and record for a
    bag's or the graph's type names. A name of another form, or a type that is not installed,
    is a ValueError.
    """
    parts = str(msgtype).split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'{msgtype!r} is not a pkg/msg/Name type name')
    package, kind, name = parts
    try:
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError):
        raise ValueError(f'message type {msgtype} is not installed') from None


# uint8[] takes bytes, float32[] an array.array('f'): both without a per-element Python loop.
RCLPY = bagmsg.MessageTypes(
    message_class, uint8_array=lambda a: a.tobytes(),
    float32_array=lambda a: array.array('f', a.astype('float32', copy=False).tobytes()))


def ns_to_stamp(ns):
    """Int nanoseconds -> builtin_interfaces/Time."""
    return bagmsg.ns_to_time(int(ns), types=RCLPY)


def numpy_to_image(pixels, *, stamp_ns, frame_id, encoding=None):
    """Build a sensor_msgs/Image from (H, W) mono8 or (H, W, 3) rgb8 uint8 pixels."""
    return bagmsg.numpy_to_image(pixels, stamp_ns=int(stamp_ns), frame_id=frame_id,
                                 encoding=encoding, types=RCLPY)


def compressed_image(data, *, fmt, stamp_ns, frame_id):
    """Build a sensor_msgs/CompressedImage of encoded ``data`` and its image_transport format."""
    return bagmsg.compressed_image(data, fmt=fmt, stamp_ns=int(stamp_ns), frame_id=frame_id,
                                   types=RCLPY)


def command_to_msg(steering, throttle, *, stamp_ns, frame_id='base_link'):
    """Build a command TwistStamped: angular.z = steering (+ left), linear.x = throttle."""
    return bagmsg.command_to_msg(steering, throttle, stamp_ns=int(stamp_ns), frame_id=frame_id,
                                 types=RCLPY)


def float_array(values, labels=None):
    """Build a Float32MultiArray; ``labels`` (class names) go comma-separated in dim[0].label."""
    return bagmsg.float_array(values, labels, types=RCLPY)


def pose_to_msg(x, y, yaw, *, stamp_ns, frame_id='map'):
    """Build a planar PoseStamped (z = 0, rotation about z by ``yaw``)."""
    return bagmsg.pose_to_msg(x, y, yaw, stamp_ns=int(stamp_ns), frame_id=frame_id,
                              types=RCLPY)


def scan_to_msg(ranges, *, angle_min, angle_increment, range_min, range_max, stamp_ns,
                frame_id='laser', scan_time=0.025):
    """Build a LaserScan from a ranges array and its geometry."""
    return bagmsg.scan_to_msg(ranges, angle_min=angle_min, angle_increment=angle_increment,
                              range_min=range_min, range_max=range_max,
                              stamp_ns=int(stamp_ns), frame_id=frame_id, scan_time=scan_time,
                              types=RCLPY)

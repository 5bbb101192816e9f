"""The one set of message builders and readers, ROS-free; stamps are int nanoseconds.

Builders make rosbags (Jazzy typestore) objects by default. Given ``types=`` another
``MessageTypes`` they make that library's objects instead: nodes/conversions.py passes rclpy's
message classes, so the nodes and the bags share every check. Readers only read fields, so they
serve rclpy messages and rosbags objects alike.
"""
import dataclasses
import functools
import math

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import get_typestore, Stores

IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
LASER_SCAN = 'sensor_msgs/msg/LaserScan'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
STRING = 'std_msgs/msg/String'
FLOAT32 = 'std_msgs/msg/Float32'
FLOAT32_MULTI_ARRAY = 'std_msgs/msg/Float32MultiArray'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'

_CHANNELS = {'mono8': 1, 'rgb8': 3, 'bgr8': 3}
_NS = 1_000_000_000
_INT32_MAX = 2**31 - 1


class BagError(RuntimeError):
    """A bag, or a message in one, that cannot be read or written; the text names the file."""


@functools.lru_cache(maxsize=1)
def typestore():
    """Return the ROS 2 Jazzy typestore shared by the bag code (built once, on first use)."""
    return get_typestore(Stores.ROS2_JAZZY)


class MessageTypes:
    """Where message classes come from, and how the two array field kinds are filled.

    ``lookup('sensor_msgs/msg/Image')`` returns the class; ``uint8_array`` and
    ``float32_array`` turn a flat numpy array into what that library stores in a ``uint8[]`` or
    ``float32[]`` field (rosbags: numpy arrays; rclpy: bytes and array.array).
    """

    def __init__(self, lookup, *, uint8_array, float32_array):
        self._lookup = lookup
        self.uint8_array = uint8_array
        self.float32_array = float32_array

    def __getitem__(self, name):
        return self._lookup(name)


ROSBAGS = MessageTypes(lambda name: typestore().types[name],
                       uint8_array=lambda a: a.copy(), float32_array=lambda a: a)


def _types(types=None):
    return ROSBAGS if types is None else types


def ns_to_time(stamp_ns, *, types=None):
    """Int nanoseconds -> builtin_interfaces/Time (sec must fit int32, as in the message)."""
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
        raise ValueError(f'stamp must be int nanoseconds, got {stamp_ns!r}')
    sec, nanosec = divmod(int(stamp_ns), _NS)
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ValueError(f'stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 sec)')
    return _types(types)['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def time_to_ns(stamp):
    """builtin_interfaces/Time -> int nanoseconds."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def header(stamp_ns, frame_id='', *, types=None):
    """Build a std_msgs/Header."""
    return _types(types)['std_msgs/msg/Header'](stamp=ns_to_time(stamp_ns, types=types),
                                                frame_id=str(frame_id))


def numpy_to_image(pixels, *, stamp_ns, frame_id, encoding=None, types=None):
    """Build a sensor_msgs/Image from (H, W) mono8 or (H, W, 3) rgb8 uint8 pixels."""
    pixels = np.ascontiguousarray(pixels)
    if pixels.dtype != np.uint8:
        raise ValueError(f'image pixels must be uint8, got {pixels.dtype}')
    if pixels.ndim == 2:
        encoding = encoding or 'mono8'
    elif pixels.ndim == 3 and pixels.shape[2] == 3:
        encoding = encoding or 'rgb8'
    else:
        raise ValueError(f'image pixels must be (H, W) or (H, W, 3), got {pixels.shape}')
    if _CHANNELS.get(encoding) != (1 if pixels.ndim == 2 else 3):
        raise ValueError(f'encoding {encoding!r} does not fit pixels of shape {pixels.shape}')
    height, width = int(pixels.shape[0]), int(pixels.shape[1])
    t = _types(types)
    return t[IMAGE](
        header=header(stamp_ns, frame_id, types=t), height=height, width=width,
        encoding=encoding, is_bigendian=0, step=width * _CHANNELS[encoding],
        data=t.uint8_array(pixels.reshape(-1)))  # (H, W[, 3]) -> (H * W * C,)


def compressed_image(data, *, fmt, stamp_ns, frame_id, types=None):
    """Build a sensor_msgs/CompressedImage of encoded ``data`` (bytes) and its ``format`` text.

    ``fmt`` as image_transport's compressed plugin writes it, e.g. 'rgb8; jpeg compressed
    bgr8' (sensors/camera_input.py ``decode_compressed`` reads it back).
    """
    t = _types(types)
    return t[COMPRESSED_IMAGE](header=header(stamp_ns, frame_id, types=t), format=str(fmt),
                               data=t.uint8_array(np.frombuffer(bytes(data), dtype=np.uint8)))


def image_to_numpy(msg, *, encoding=None, height=None, width=None):
    """Return the pixels of an Image as (H, W) or (H, W, 3) uint8 (a copy), validated.

    ``encoding``, ``height`` and ``width`` are what the caller expects; a mismatch, a step that
    does not fit the row size, or a data length that is not step * height is a ValueError.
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
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size != msg.step * msg.height:
        raise ValueError(f'image data has {data.size} bytes, expected step*height = '
                         f'{msg.step * msg.height}')
    rows = data.reshape(msg.height, msg.step)[:, :row]  # (H * step,) -> (H, W * C)
    pixels = rows.reshape(msg.height, msg.width, channels)  # (H, W * C) -> (H, W, C)
    return pixels[:, :, 0].copy() if channels == 1 else pixels.copy()


def scan_to_msg(ranges, *, angle_min, angle_increment, range_min, range_max, stamp_ns,
                frame_id='laser', scan_time=0.025, intensities=None, types=None):
    """Build a LaserScan from a ranges array and its geometry (angle_max is derived)."""
    ranges = np.asarray(ranges, dtype=np.float32).ravel()
    if intensities is None:
        intensities = np.zeros(0, dtype=np.float32)
    intensities = np.asarray(intensities, dtype=np.float32).ravel()
    if intensities.size not in (0, ranges.size):
        raise ValueError(f'{intensities.size} intensities for {ranges.size} ranges')
    t = _types(types)
    return t[LASER_SCAN](
        header=header(stamp_ns, frame_id, types=t), angle_min=float(angle_min),
        angle_max=float(angle_min + angle_increment * (ranges.size - 1)),
        angle_increment=float(angle_increment),
        time_increment=float(scan_time / max(ranges.size, 1)), scan_time=float(scan_time),
        range_min=float(range_min), range_max=float(range_max),
        ranges=t.float32_array(ranges), intensities=t.float32_array(intensities))


def msg_to_scan(msg):
    """Return (ranges float32 array, dict of scan geometry, stamp_ns) of a LaserScan."""
    geometry = {'angle_min': float(msg.angle_min), 'angle_increment': float(msg.angle_increment),
                'range_min': float(msg.range_min), 'range_max': float(msg.range_max)}
    return (np.array(msg.ranges, dtype=np.float32), geometry,
            time_to_ns(msg.header.stamp))


def pose_to_msg(x, y, yaw, *, stamp_ns, frame_id='map', types=None):
    """Build a planar PoseStamped (z = 0, rotation about z by ``yaw``)."""
    t = _types(types)
    pose = t['geometry_msgs/msg/Pose'](
        position=t['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=0.0),
        orientation=t['geometry_msgs/msg/Quaternion'](
            x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0)))
    return t[POSE_STAMPED](header=header(stamp_ns, frame_id, types=t), pose=pose)


def msg_to_pose(msg):
    """Return (x, y, yaw, stamp_ns) of a PoseStamped (yaw from the quaternion; tilt ignored)."""
    q = msg.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return (float(msg.pose.position.x), float(msg.pose.position.y), yaw,
            time_to_ns(msg.header.stamp))


def command_to_msg(steering, throttle, *, stamp_ns, frame_id='base_link', types=None):
    """Build a command TwistStamped: angular.z = steering (+ left), linear.x = throttle."""
    t = _types(types)
    vector = t['geometry_msgs/msg/Vector3']
    twist = t['geometry_msgs/msg/Twist'](linear=vector(x=float(throttle), y=0.0, z=0.0),
                                         angular=vector(x=0.0, y=0.0, z=float(steering)))
    return t[TWIST_STAMPED](header=header(stamp_ns, frame_id, types=t), twist=twist)


def msg_to_command(msg):
    """Return (steering, throttle, stamp_ns) of a command TwistStamped (not validated)."""
    return (float(msg.twist.angular.z), float(msg.twist.linear.x),
            time_to_ns(msg.header.stamp))


def string_to_msg(text, *, types=None):
    """Build a std_msgs/String (task labels such as 'LT')."""
    if not isinstance(text, str):
        raise ValueError(f'std_msgs/String needs str, got {type(text).__name__}')
    return _types(types)[STRING](data=text)


def float32_to_msg(value, *, types=None):
    """Build a std_msgs/Float32 (the decision entropy)."""
    return _types(types)[FLOAT32](data=float(value))


def float_array(values, labels=None, *, types=None):
    """Build a Float32MultiArray; ``labels`` (class names) go comma-separated in dim[0].label."""
    t = _types(types)
    values = np.asarray(values, dtype=np.float32).ravel()
    labels = list(labels) if labels is not None else None
    if labels is not None and any(',' in name for name in labels):
        raise ValueError(f'labels may not contain commas: {labels}')
    dim = t['std_msgs/msg/MultiArrayDimension'](
        label=','.join(labels) if labels is not None else '', size=int(values.size),
        stride=int(values.size))
    return t[FLOAT32_MULTI_ARRAY](
        layout=t['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0),
        data=t.float32_array(values))


def float_array_values(msg):
    """Return (values as float32 array, labels list or None) of a Float32MultiArray."""
    values = np.array(msg.data, dtype=np.float32)
    labels = None
    if msg.layout.dim and msg.layout.dim[0].label:
        labels = msg.layout.dim[0].label.split(',')
    return values, labels


@dataclasses.dataclass(frozen=True, kw_only=True)
class Status:
    """One diagnostic_msgs/DiagnosticStatus as plain values (level 0 OK .. 3 STALE)."""

    name: str
    level: int = 0
    message: str = ''
    hardware_id: str = ''
    values: tuple = ()  # ((key, value), ...) strings, order kept


def diagnostics_to_msg(statuses, *, stamp_ns, types=None):
    """Build a DiagnosticArray from ``Status`` values."""
    t = _types(types)
    out = []
    for s in statuses:
        if not 0 <= int(s.level) <= 3:
            raise ValueError(f'diagnostic level must be 0..3, got {s.level}')
        values = [t['diagnostic_msgs/msg/KeyValue'](key=str(k), value=str(v))
                  for k, v in s.values]
        out.append(t['diagnostic_msgs/msg/DiagnosticStatus'](
            level=int(s.level), name=s.name, message=s.message, hardware_id=s.hardware_id,
            values=values))
    return t[DIAGNOSTIC_ARRAY](header=header(stamp_ns, types=t), status=out)


def msg_to_diagnostics(msg):
    """Return (list of ``Status``, stamp_ns) of a DiagnosticArray."""
    statuses = [Status(name=s.name, level=int(s.level), message=s.message,
                       hardware_id=s.hardware_id,
                       values=tuple((kv.key, kv.value) for kv in s.values))
                for s in msg.status]
    return statuses, time_to_ns(msg.header.stamp)


def msgtype_of(msg):
    """Return the ROS type name ('pkg/msg/Name') of a typestore message object."""
    name = getattr(type(msg), '__msgtype__', None)
    if not isinstance(name, str):
        raise BagError(f'{type(msg).__name__} is not a rosbags typestore message')
    return name


def serialize(msg, msgtype=None):
    """Return the CDR bytes (little endian, with encapsulation header) of ``msg``."""
    msgtype = msgtype or msgtype_of(msg)
    try:
        return bytes(typestore().serialize_cdr(msg, msgtype))
    except KeyError:
        raise BagError(f'message type {msgtype!r} is not in the Jazzy typestore') from None
    except (SerdeError, AttributeError, TypeError, ValueError, OverflowError) as exc:
        raise BagError(f'cannot serialise {msgtype}: {exc}') from None


def deserialize(raw, msgtype):
    """Return the typestore object that the CDR bytes ``raw`` encode as ``msgtype``."""
    if msgtype not in typestore().types:
        raise BagError(f'message type {msgtype!r} is not in the Jazzy typestore')
    try:
        return typestore().deserialize_cdr(raw, msgtype)
    except (SerdeError, ValueError, IndexError, UnicodeDecodeError) as exc:
        raise BagError(f'cannot deserialise {len(raw)} bytes as {msgtype}: {exc}') from None

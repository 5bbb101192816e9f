"""Camera node: a V4L2 device, video file or image folder -> /camera/image_raw (mono8).

Capture runs in its own thread (monet_ros/sensors/capture.py); a timer publishes the newest frame
at ``rate_hz``. Live frames are stamped when captured, file frames when published. With
``trace_file`` each publication is recorded (nodes/trace.py: the camera end of monet-ros bench's
per-hop latencies, on the car).

``encoding`` rgb8 publishes the grey frame as rgb8 (three equal channels), and ``transport``
'compressed' publishes sensor_msgs/CompressedImage JPEG on camera/image_raw/compressed with
image_transport's format text ('<encoding>; jpeg compressed bgr8'): the forms a D435i's
realsense-ros stream takes, for monet-ros bench (docs/performance.md "Three camera forms").
A looping image folder's message of each frame is built once and only restamped after that.
"""
from dataclasses import dataclass, field
import sys

import cv2
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image

from monet_ros import topics
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.trace import Trace
from monet_ros.sensors.capture import (CaptureConfig, CaptureError, FolderSource, Grabber,
                                       open_source)

NODE_NAME = 'camera'
TOPIC = topics.CAMERA
COMPRESSED_TOPIC = topics.CAMERA_COMPRESSED
ENCODINGS = ('mono8', 'rgb8')
TRANSPORTS = ('raw', 'compressed')
MAX_BUILT = 512      # messages kept for a looping folder's frames


@dataclass
class CameraParams:
    """The camera node's own parameters (the source and its shape are CaptureConfig's)."""

    rate_hz: float = field(default=15.0, metadata=param(
        'Publish rate; a live camera publishes its newest frame at this rate', range=(0.1, 240.0)))
    frame_id: str = field(default='camera', metadata=param('header.frame_id of the images'))
    wait_for_subscriber: bool = field(default=False, metadata=param(
        'Files: hold the first frame until a subscriber is matched (none is published unseen)'))
    trace_file: str = field(default='', metadata=param(
        'Append each published frame (stamp, time) to this file (monet-ros bench; empty: off)'))
    encoding: str = field(default='mono8', metadata=param(
        "Image encoding published: 'mono8', or 'rgb8' (the grey frame in three channels)"))
    transport: str = field(default='raw', metadata=param(
        "'raw' (sensor_msgs/Image on camera/image_raw) or 'compressed' (sensor_msgs/"
        'CompressedImage JPEG on camera/image_raw/compressed, as image_transport names it)'))
    jpeg_quality: int = field(default=95, metadata=param(
        "JPEG quality with transport 'compressed'", range=(1, 100)))


PARAMS = (CameraParams, CaptureConfig)


class CameraNode(Node):
    """Publishes the newest captured frame as mono8 at a fixed rate."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, CameraParams)
            self._source = open_source(declare_params(self, CaptureConfig))
        except (CaptureError, ParameterException, ValueError) as exc:
            raise StartupError(f'camera: {exc}') from None
        try:
            self._trace = Trace.open(p.trace_file, NODE_NAME)
        except StartupError:
            self._source.close()
            raise
        if p.encoding not in ENCODINGS or p.transport not in TRANSPORTS:
            self._source.close()
            raise StartupError(f'camera: encoding {p.encoding!r} / transport {p.transport!r}: '
                               f'choose one of {", ".join(ENCODINGS)} / '
                               f'{", ".join(TRANSPORTS)}')
        self._diag = Diagnostics(self)
        self._diag.set('source', self._source.describe())
        if p.transport == 'compressed':
            self._pub = self.create_publisher(CompressedImage, COMPRESSED_TOPIC, qos.SENSOR)
        else:
            self._pub = self.create_publisher(Image, TOPIC, qos.SENSOR)
        # A looping folder returns the same arrays every pass: each one's message, built once.
        self._built = {} if isinstance(self._source, FolderSource) and self._source.cfg.loop \
            else None
        self._grabber = Grabber(self._source, clock=self._now_ns).start()
        self._errors_seen = 0
        self._finished_reported = False
        self._started = False
        self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        self.get_logger().info(f'publishing {self._source.describe()} on '
                               f'{self._pub.topic_name} at {p.rate_hz:g} Hz')

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _tick(self):
        g = self._grabber
        if g.read_errors > self._errors_seen:
            self._errors_seen = g.read_errors
            self._diag.problem(f'capture: {g.last_error}')
        if (self.params.wait_for_subscriber and not self._source.live and not self._started):
            if self._pub.get_subscription_count() == 0:
                return
            self._started = True
        frame = g.take()
        self._diag.set('captured', g.captured)
        self._diag.set('dropped', g.dropped)
        self._diag.set('read_errors', g.read_errors)
        if frame is None:
            if g.finished.is_set() and not self._finished_reported:
                self._finished_reported = True
                self._diag.set('state', 'finished')
                self.get_logger().info(f'end of {self._source.describe()}')
            return
        # A file frame "happens" when it is shown; a live frame when the sensor delivered it.
        stamp_ns = frame.stamp_ns if self._source.live else self._now_ns()
        msg = self._message(frame.pixels, stamp_ns)
        if self._trace is not None:
            self._trace.event('publish', stamp_ns)
        self._pub.publish(msg)
        self._diag.count('frames')

    def _message(self, pixels, stamp_ns):
        built = self._built.get(id(pixels)) if self._built is not None else None
        if built is not None and built[0] is pixels:
            msg = built[1]
            msg.header.stamp = conv.ns_to_stamp(stamp_ns)
            return msg
        p = self.params
        if p.transport == 'compressed':
            bgr = cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR)
            ok, data = cv2.imencode('.jpg', bgr, [cv2.IMWRITE_JPEG_QUALITY, p.jpeg_quality])
            if not ok:
                raise RuntimeError('camera: JPEG encoding failed')
            msg = conv.compressed_image(data.tobytes(), fmt=f'{p.encoding}; jpeg compressed bgr8',
                                        stamp_ns=stamp_ns, frame_id=p.frame_id)
        elif p.encoding == 'rgb8':
            msg = conv.numpy_to_image(cv2.cvtColor(pixels, cv2.COLOR_GRAY2RGB),
                                      stamp_ns=stamp_ns, frame_id=p.frame_id)
        else:
            msg = conv.numpy_to_image(pixels, stamp_ns=stamp_ns, frame_id=p.frame_id)
        if self._built is not None and len(self._built) < MAX_BUILT:
            self._built[id(pixels)] = (pixels, msg)   # the array kept: its id stays its own
        return msg

    def destroy_node(self):
        """Stop the capture thread (it closes the device or file), then the node."""
        self._grabber.stop()
        if self._trace is not None:
            self._trace.close()
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros camera`` / ``python -m monet_ros.nodes.camera``."""
    sys.exit(spin_node(CameraNode, args))


if __name__ == '__main__':
    main()

"""Foxglove WebSocket server node: the car's topics for the Foxglove app, no ROS on the laptop.

Serves, through the ``foxglove-sdk`` package (its WebSocket server, subprotocol
``foxglove.sdk.v1``), the camera, the live Fig. 7 (``monet/live_view``), the decoded decision
(probabilities, entropy, label), the arbiter's active source and both commands, and the LiDAR
scan, each as one Foxglove channel named like its resolved ROS topic. Images use Foxglove's
well-known ``foxglove.RawImage`` schema (or ``foxglove.CompressedImage`` JPEG with
``jpeg_quality``), the scan ``foxglove.LaserScan``, the rest JSON with a JSON Schema. A message
is converted only while a client subscribes to its channel. /hybrid/source is latched in ROS;
a client that subscribes later is sent its last value too.

The server binds to ``host``:``port``, loopback by default: anyone who can reach the port can
watch the car and there is no authentication (docs/live_view.md). No capability is offered:
a client cannot publish, call services or set parameters. Stopped with the node.
"""
from dataclasses import dataclass, field
import ipaddress
import sys
import threading

import cv2
from geometry_msgs.msg import TwistStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros.interpret.live_view import parse_source
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.interpreter import stamp_of
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

NODE_NAME = 'foxglove_server'
FOXGLOVE_SDK = 'foxglove-sdk==0.30.3'
# How often a channel a client just subscribed to is sent its latched value.
LATCHED_RESEND_S = 0.2

_NUMBER = {'type': 'number'}
_TIMESTAMP = {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                               'nsec': {'type': 'integer'}}}
# JSON Schemas of the JSON channels (Foxglove's Plot and Raw Messages panels read the fields).
SCHEMAS = {
    'probabilities': {'type': 'object', 'title': 'monet_ros.DecisionProbabilities',
                      'properties': {'timestamp': _TIMESTAMP, 'label': {'type': 'string'},
                                     'probabilities': {'type': 'object',
                                                       'additionalProperties': _NUMBER}}},
    'entropy': {'type': 'object', 'title': 'monet_ros.DecisionEntropy',
                'properties': {'data': _NUMBER}},
    'label': {'type': 'object', 'title': 'monet_ros.DecisionLabel',
              'properties': {'data': {'type': 'string'}}},
    'source': {'type': 'object', 'title': 'monet_ros.HybridSource',
               'properties': {'source': {'type': 'string'}, 'reason': {'type': 'string'},
                              'text': {'type': 'string'}}},
    'command': {'type': 'object', 'title': 'monet_ros.Command',
                'properties': {'timestamp': _TIMESTAMP, 'frame_id': {'type': 'string'},
                               'steering': _NUMBER, 'throttle': _NUMBER}},
}
# (ROS topic, message type, QoS, kind): kind is an image, the scan, or a JSON schema's key.
TOPICS = (
    ('camera/image_raw', Image, qos.SENSOR, 'image'),
    ('monet/live_view', Image, qos.SENSOR, 'image'),
    ('monet/decision/probabilities', Float32MultiArray, qos.DECISION, 'probabilities'),
    ('monet/decision/entropy', Float32, qos.DECISION, 'entropy'),
    ('monet/decision/label', String, qos.DECISION, 'label'),
    ('hybrid/source', String, qos.LATCHED, 'source'),
    ('monet/command', TwistStamped, qos.COMMAND, 'command'),
    ('hybrid/command', TwistStamped, qos.COMMAND, 'command'),
    ('scan', LaserScan, qos.SENSOR, 'scan'),
)


@dataclass
class FoxgloveServerParams:
    """Parameters of the foxglove_server node (read once at start-up)."""

    host: str = field(default='127.0.0.1', metadata=param(
        'Address the WebSocket server binds to: loopback by default; 0.0.0.0 serves every '
        'network the car is on, without authentication (docs/live_view.md)'))
    port: int = field(default=8765, metadata=param(
        'TCP port of the WebSocket server (0: any free port, logged)', range=(0, 65535)))
    jpeg_quality: int = field(default=0, metadata=param(
        'Images as foxglove.CompressedImage JPEG of this quality (a tenth of the bytes or less '
        'over Wi-Fi, ~0.6 ms an image); 0: foxglove.RawImage, as published', range=(0, 100)))


PARAMS = FoxgloveServerParams


def _import_foxglove():
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as exc:
        raise StartupError(f'foxglove_server: the foxglove-sdk package is not installed '
                           f'({exc}); pip install {FOXGLOVE_SDK}') from None
    return foxglove, channels, messages


def _timestamp(stamp_ns):
    return {'sec': int(stamp_ns) // 1_000_000_000, 'nsec': int(stamp_ns) % 1_000_000_000}


def _is_loopback(host):
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Listener:
    """Counts client subscriptions (SDK threads) and notes the channels to re-send."""

    def __init__(self, latched_ids):
        self._lock = threading.Lock()
        self._latched_ids = set(latched_ids)
        self.subscriptions = 0
        self.resend = set()

    def on_subscribe(self, client, channel):
        with self._lock:
            self.subscriptions += 1
            if channel.id in self._latched_ids:
                self.resend.add(channel.id)

    def on_unsubscribe(self, client, channel):
        with self._lock:
            self.subscriptions = max(0, self.subscriptions - 1)

    def take_resend(self):
        with self._lock:
            ids, self.resend = self.resend, set()
            return ids


class FoxgloveServerNode(Node):
    """Subscribes the stack's topics and logs each to a Foxglove channel while watched."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, FoxgloveServerParams)
        except ParameterException as exc:  # out of range, wrong type: one line, no traceback
            self.destroy_node()
            raise StartupError(f'{NODE_NAME}: {exc}') from None
        try:
            self._fg, channels, self._messages = _import_foxglove()
        except StartupError:
            self.destroy_node()
            raise
        self.diag = Diagnostics(self)
        for key in ('messages_in', 'messages_out', 'rejected', 'errors'):
            self.diag.count(key, 0)
        self.diag.set('subscriptions', 0)

        # One context for this node's channels: nothing else in the process is served.
        self._fg_context = self._fg.Context()
        image_channel = (channels.CompressedImageChannel if p.jpeg_quality
                         else channels.RawImageChannel)
        self._channels = {}
        self._latched = {}          # Foxglove channel id -> last payload of a latched topic
        self._subs = []
        for topic, msg_type, profile, kind in TOPICS:
            name = self.resolve_topic_name(topic)
            if kind == 'image':
                channel = image_channel(name, context=self._fg_context)
            elif kind == 'scan':
                channel = channels.LaserScanChannel(name, context=self._fg_context)
            else:
                channel = self._fg.Channel(name, schema=SCHEMAS[kind], context=self._fg_context)
            self._channels[topic] = channel
            if profile is qos.LATCHED:
                self._latched[channel.id()] = None
            self._subs.append(self.create_subscription(
                msg_type, topic, self._callback(topic, kind, channel), profile))
        self._listener = _Listener(self._latched)
        try:
            self.server = self._fg.start_server(
                name=f'monet_ros {self.get_fully_qualified_name()}', host=p.host, port=p.port,
                context=self._fg_context, server_listener=self._listener)
        except RuntimeError as exc:  # FoxgloveError: the address is taken or not this host's
            self.server = None
            self.destroy_node()
            raise StartupError(f'{NODE_NAME}: cannot serve on {p.host}:{p.port}: {exc}') from None
        self.url = f'ws://{p.host}:{self.server.port}'
        self.diag.set('url', self.url)
        self._resend_timer = self.create_timer(LATCHED_RESEND_S, self._resend_latched)
        self.get_logger().info(
            f'serving {len(TOPICS)} topics to Foxglove on {self.url} '
            f'({"JPEG " + str(p.jpeg_quality) if p.jpeg_quality else "raw"} images)')
        if not _is_loopback(p.host):
            self.get_logger().warning(
                f'{self.url} is reachable beyond this machine: anyone on that network can watch '
                'the car (no authentication); see docs/live_view.md')

    # ------------------------------------------------------------ ROS -> Foxglove

    def _callback(self, topic, kind, channel):
        convert = getattr(self, f'_{kind}')
        latched = channel.id() in self._latched

        def on_message(msg):
            self.diag.count('messages_in')
            if not (latched or channel.has_sinks()):
                return      # nobody watches: not even converted
            try:
                payload = convert(msg)
            except ValueError as exc:
                self.diag.count('rejected')
                self.diag.problem(f'{self.resolve_topic_name(topic)}: {exc}; not served')
                return
            if latched:
                self._latched[channel.id()] = payload
                if not channel.has_sinks():
                    return
            channel.log(payload)
            self.diag.count('messages_out')
        return on_message

    def _image(self, msg):
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
        stamp = self._messages.Timestamp(*divmod(stamp_ns, 1_000_000_000))
        if not self.params.jpeg_quality:
            return self._messages.RawImage(
                timestamp=stamp, frame_id=msg.header.frame_id, width=msg.width,
                height=msg.height, encoding=msg.encoding, step=msg.step, data=bytes(msg.data))
        pixels = conv.image_to_numpy(msg)        # ValueError on a malformed image
        if pixels.ndim == 3:
            pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)   # OpenCV encodes BGR
        ok, jpeg = cv2.imencode('.jpg', pixels, [cv2.IMWRITE_JPEG_QUALITY,
                                                 self.params.jpeg_quality])
        if not ok:
            raise ValueError('JPEG encoding failed')
        return self._messages.CompressedImage(timestamp=stamp, frame_id=msg.header.frame_id,
                                              data=jpeg.tobytes(), format='jpeg')

    def _scan(self, msg):
        ranges, geometry, stamp_ns = conv.msg_to_scan(msg)
        end = geometry['angle_min'] + geometry['angle_increment'] * max(len(ranges) - 1, 0)
        return self._messages.LaserScan(
            timestamp=self._messages.Timestamp(*divmod(stamp_ns, 1_000_000_000)),
            frame_id=msg.header.frame_id, start_angle=geometry['angle_min'], end_angle=end,
            ranges=ranges.tolist(), intensities=list(msg.intensities))

    @staticmethod
    def _probabilities(msg):
        values, labels = conv.float_array_values(msg)
        if labels is None or len(labels) != len(values):
            raise ValueError(f'{len(values)} probabilities without one class name each in '
                             'layout.dim[0].label')
        out = {'probabilities': {name: float(v) for name, v in zip(labels, values)},
               'label': labels[int(values.argmax())] if len(values) else ''}
        stamp_ns = stamp_of(msg)
        if stamp_ns is not None:
            out['timestamp'] = _timestamp(stamp_ns)
        return out

    @staticmethod
    def _entropy(msg):
        return {'data': float(msg.data)}

    @staticmethod
    def _label(msg):
        return {'data': msg.data}

    @staticmethod
    def _source(msg):
        source, reason = parse_source(msg.data)
        return {'source': source, 'reason': reason, 'text': msg.data}

    @staticmethod
    def _command(msg):
        steering, throttle, stamp_ns = conv.msg_to_command(msg)
        return {'timestamp': _timestamp(stamp_ns), 'frame_id': msg.header.frame_id,
                'steering': steering, 'throttle': throttle}

    def _resend_latched(self):
        self.diag.set('subscriptions', self._listener.subscriptions)
        for channel_id in self._listener.take_resend():
            payload = self._latched.get(channel_id)
            if payload is None:
                continue
            for channel in self._channels.values():
                if channel.id() == channel_id:
                    channel.log(payload)
                    self.diag.count('messages_out')

    def destroy_node(self):
        """Stop the WebSocket server (clients are disconnected) before the node goes."""
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        return super().destroy_node()


def main(args=None):
    """Run the Foxglove server node (``ros2 run monet_ros foxglove_server``)."""
    sys.exit(spin_node(FoxgloveServerNode, args))


if __name__ == '__main__':
    main()

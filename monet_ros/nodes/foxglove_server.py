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

Web pages. A browser lets any page open a WebSocket to ws://localhost:8765, and it always sends
the page's ``Origin`` with the handshake, so the server refuses (HTTP 403, a throttled WARN
naming the origin, the ``refused_origins`` diagnostics counter) a handshake whose Origin is
present and not in ``allowed_origins``. The default allows loopback pages
(``http://localhost:*``, ``http://127.0.0.1:*``, ``http://[::1]:*``: a tool served on this
machine) and the Foxglove web app, ``https://app.foxglove.dev``, which docs/live_view.md tells
users to open; a handshake without an Origin is not a web page (the Foxglove desktop app, a
script, websocket-client) and is accepted. An entry is an exact origin (``scheme://host`` or
``scheme://host:port``), ``scheme://host:*`` for any port, ``null`` for the opaque origin of a
file or sandboxed page, or ``*`` for any origin (the behaviour before issue 20); an empty
string matches nothing, so ``['']`` admits only clients without an Origin. The SDK has no hook
for the handshake, so the node itself listens on ``host``:``port`` (``_OriginGate``), checks
the Origin and relays an accepted connection byte for byte to the SDK's server, which listens
on an unlogged random loopback address (127.x.y.z) and port that no page can guess.
"""
from dataclasses import dataclass, field
import ipaddress
import secrets
import socket
import struct
import sys
import threading
import time
from typing import List
from urllib.parse import urlsplit

import cv2
from geometry_msgs.msg import TwistStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros import topics
from monet_ros.interpret.live_view import parse_source
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.stamps import stamp_of

NODE_NAME = 'foxglove_server'
FOXGLOVE_SDK = 'foxglove-sdk==0.30.3'
# How often a channel a client just subscribed to is sent its latched value.
LATCHED_RESEND_S = 0.2
# Web origins a WebSocket handshake may come from (module docstring: "Web pages").
DEFAULT_ALLOWED_ORIGINS = ('http://localhost:*', 'http://127.0.0.1:*', 'http://[::1]:*',
                           'https://app.foxglove.dev')
# A client has this long to send its handshake, of at most this many bytes (browsers send ~1 kB).
HANDSHAKE_TIMEOUT_S = 10.0
MAX_HANDSHAKE_BYTES = 16384
# Connections relayed at once; more are closed at accept (each costs two threads).
MAX_CONNECTIONS = 32
# A client whose server side ended has this long to close its end before it is reset.
CLOSE_GRACE_S = 1.0
# At most one WARN per this many seconds about refused origins (a page may retry in a loop).
REFUSED_WARN_PERIOD_S = 5.0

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
TOPICS = tuple(
    (topic, msg_type, qos.of(topic), kind) for topic, msg_type, kind in (
        (topics.CAMERA, Image, 'image'),
        (topics.LIVE_VIEW, Image, 'image'),
        (topics.PROBABILITIES, Float32MultiArray, 'probabilities'),
        (topics.ENTROPY, Float32, 'entropy'),
        (topics.LABEL, String, 'label'),
        (topics.HYBRID_SOURCE, String, 'source'),
        (topics.COMMAND, TwistStamped, 'command'),
        (topics.HYBRID_COMMAND, TwistStamped, 'command'),
        (topics.SCAN, LaserScan, 'scan')))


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
    allowed_origins: List[str] = field(default_factory=lambda: list(DEFAULT_ALLOWED_ORIGINS),
                                       metadata=param(
        'Web page origins whose WebSocket handshake is accepted (any other Origin: HTTP 403); '
        'scheme://host[:port], scheme://host:* for any port, null, or * for any; a client '
        "sending no Origin (not a browser) is always accepted; [''] admits no web page"))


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


def parse_origin(text):
    """Return (scheme, host, port or None) of a serialised web origin; ValueError if it is not.

    'null' is ('null', '', None). A path, query, user or a malformed port is not an origin.
    """
    text = text.strip().lower()
    if text == 'null':
        return 'null', '', None
    try:
        parts = urlsplit(text)
        port = parts.port
    except ValueError:
        raise ValueError(f'{text!r} is not a web origin (scheme://host[:port])') from None
    if (not parts.scheme or not parts.hostname or parts.path not in ('', '/') or parts.query
            or parts.fragment or parts.username is not None or '@' in parts.netloc):
        raise ValueError(f'{text!r} is not a web origin (scheme://host[:port])')
    return parts.scheme, parts.hostname, port


class OriginPolicy:
    """Which Origin headers a handshake may carry: ``allowed_origins`` entries, parsed once."""

    def __init__(self, entries):
        self.entries = tuple(entries)
        self.any = False
        self._rules = []            # (scheme, host, port or None, any port)
        for entry in self.entries:
            entry = entry.strip().lower()
            if not entry:
                continue            # '' matches nothing: [''] admits no web page
            if entry == '*':
                self.any = True
                continue
            wildcard = entry.endswith(':*')
            try:
                scheme, host, port = parse_origin(entry[:-2] if wildcard else entry)
            except ValueError as exc:
                raise ValueError(f'allowed_origins: {exc}, or null, or *') from None
            self._rules.append((scheme, host, port, wildcard))

    def allows(self, origin):
        """Whether a handshake with Origin ``origin`` (None: no header) is accepted."""
        if origin is None or self.any:
            return True
        try:
            scheme, host, port = parse_origin(origin)
        except ValueError:
            return False
        for r_scheme, r_host, r_port, wildcard in self._rules:
            if (scheme, host) == (r_scheme, r_host) and (wildcard or port == r_port):
                return True
        return False


def _handshake_origin(head):
    """Return the Origin of an HTTP request head (bytes): None if absent, ValueError if several."""
    lines = head.decode('latin-1').split('\r\n')
    origins = []
    for line in lines[1:]:
        name, sep, value = line.partition(':')
        if sep and name.strip().lower() == 'origin':
            origins.append(value.strip())
    if len(origins) > 1:
        raise ValueError('several Origin headers')
    return origins[0] if origins else None


def _shutdown(sock, how=socket.SHUT_RDWR):
    try:
        sock.shutdown(how)
    except OSError:
        pass


class _Relay:
    """One accepted connection relayed byte for byte to the SDK's server, both ways.

    Whoever closes a TCP connection first keeps its port in TIME_WAIT, so the gate never closes
    the client's side first: when the SDK's server ends a connection the client has
    CLOSE_GRACE_S to close its end (it has the WebSocket close frame), then the connection is
    reset (SO_LINGER 0). The public port is then free as soon as the node is gone.
    """

    def __init__(self, conn, upstream):
        self.conn = conn
        self.upstream = upstream
        self._client_done = threading.Event()
        self._abort = False

    def run(self, data):
        """Send the handshake ``data`` on, then relay until either side ends (blocks)."""
        for s in (self.conn, self.upstream):
            s.settimeout(None)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.upstream.sendall(data)
        back = threading.Thread(target=self._server_to_client, name='foxglove-gate-out',
                                daemon=True)
        back.start()
        try:
            self._copy(self.conn, self.upstream)
        finally:
            self._client_done.set()
            _shutdown(self.upstream)      # wakes the other direction's recv
            back.join()

    def _server_to_client(self):
        self._copy(self.upstream, self.conn)
        if not self._client_done.wait(CLOSE_GRACE_S):
            self.abort()

    def abort(self):
        """End the relay now; the client's side is reset, not closed (no TIME_WAIT)."""
        self._abort = True
        _shutdown(self.conn, socket.SHUT_RD)  # wakes run()'s recv, sends nothing
        _shutdown(self.upstream)

    @staticmethod
    def _copy(src, dst):
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    return
                dst.sendall(data)
        except OSError:
            return                          # either side went away: nothing left to relay

    def close(self):
        """Close both sockets (after run())."""
        if self._abort:
            self.conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack('ii', 1, 0))
        self.conn.close()
        self.upstream.close()


class _OriginGate:
    """Listens on the public address, refuses foreign Origins, relays the rest to ``upstream``.

    ``on_refused(origin, peer)`` is called (from a gate thread) for every refused handshake.
    """

    _FORBIDDEN = (b'HTTP/1.1 403 Forbidden\r\nContent-Type: text/plain\r\n'
                  b'Content-Length: %d\r\nConnection: close\r\n\r\n%s')

    def __init__(self, host, port, upstream, policy, on_refused):
        self._upstream = upstream
        self._policy = policy
        self._on_refused = on_refused
        self._lock = threading.Lock()
        self._connections = 0
        self._relays = set()
        self._stopping = False
        # OSError (gaierror included) for an address that is taken or not this host's.
        family, kind, proto, _, address = socket.getaddrinfo(
            host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
        self._sock = socket.socket(family, kind, proto)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind(address)
            self._sock.listen(16)
        except OSError:
            self._sock.close()
            raise
        self.port = self._sock.getsockname()[1]
        self._thread = threading.Thread(target=self._accept_loop, name='foxglove-gate',
                                        daemon=True)
        self._thread.start()

    def _accept_loop(self):
        while True:
            try:
                conn, peer = self._sock.accept()
            except OSError:
                return              # the listening socket was shut down: stop()
            with self._lock:
                if self._stopping or self._connections >= MAX_CONNECTIONS:
                    conn.close()
                    continue
                self._connections += 1
            threading.Thread(target=self._serve, args=(conn, peer), name='foxglove-gate-conn',
                             daemon=True).start()

    @staticmethod
    def _read_head(conn):
        conn.settimeout(HANDSHAKE_TIMEOUT_S)
        data = b''
        while b'\r\n\r\n' not in data:
            if len(data) > MAX_HANDSHAKE_BYTES:
                return None
            chunk = conn.recv(4096)
            if not chunk:
                return None
            data += chunk
        return data

    def _serve(self, conn, peer):
        relay = None
        try:
            data = self._read_head(conn)
            if data is None:
                return
            try:
                origin = _handshake_origin(data[:data.index(b'\r\n\r\n')])
                allowed = self._policy.allows(origin)
            except ValueError as exc:
                origin, allowed = f'<{exc}>', False
            if not allowed:
                body = b'Origin not allowed by this server (allowed_origins)\n'
                conn.sendall(self._FORBIDDEN % (len(body), body))
                self._on_refused(origin, peer)
                return
            relay = _Relay(conn, socket.create_connection(self._upstream,
                                                          timeout=HANDSHAKE_TIMEOUT_S))
            with self._lock:
                if self._stopping:
                    relay.abort()
                self._relays.add(relay)
            relay.run(data)         # the handshake as it came, and anything after it
        except OSError:
            pass                    # the client or the server went away: nothing to relay
        finally:
            with self._lock:
                self._connections -= 1
                self._relays.discard(relay)
            if relay is not None:
                relay.close()
            else:
                conn.close()

    def stop(self):
        """Stop accepting; give live connections CLOSE_GRACE_S to end, then reset them."""
        with self._lock:
            self._stopping = True
        _shutdown(self._sock)        # wakes accept() (Linux)
        self._sock.close()
        self._thread.join(timeout=2.0)
        if not self._wait_idle(CLOSE_GRACE_S):
            with self._lock:
                for relay in self._relays:
                    relay.abort()
            # Until each reset is done: sockets the process leaves open at exit are closed, not
            # reset, and would hold the port in TIME_WAIT.
            self._wait_idle(CLOSE_GRACE_S)

    def _wait_idle(self, timeout):
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if not self._connections:
                    return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)


def _private_loopback():
    """Return a random 127.x.y.z for the SDK's server: no page scans 2**24 addresses x ports."""
    return '127.' + '.'.join(str(secrets.randbelow(254) + 1) for _ in range(3))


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
            self._origins = OriginPolicy(p.allowed_origins)
        except (ParameterException, ValueError) as exc:  # one line, no traceback
            self.destroy_node()
            raise StartupError(f'{NODE_NAME}: {exc}') from None
        try:
            self._fg, channels, self._messages = _import_foxglove()
        except StartupError:
            self.destroy_node()
            raise
        self.diag = Diagnostics(self)
        for key in ('messages_in', 'messages_out', 'rejected', 'errors', 'refused_origins'):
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
        self.server = self._gate = None
        try:
            self.server = self._start_sdk_server()
        except RuntimeError as exc:  # FoxgloveError: no loopback address to listen on
            self.destroy_node()
            raise StartupError(f'{NODE_NAME}: cannot start the SDK server on loopback: '
                               f'{exc}') from None
        self._refused_warned = 0.0
        try:
            self._gate = _OriginGate(p.host, p.port, (self._sdk_host, self.server.port),
                                     self._origins, self._on_refused)
        except OSError as exc:       # the address is taken or not this host's
            self.destroy_node()
            reason = exc.strerror or str(exc)
            raise StartupError(f'{NODE_NAME}: cannot serve on {p.host}:{p.port}: '
                               f'{reason}') from None
        self.url = f'ws://{p.host}:{self._gate.port}'
        self.diag.set('url', self.url)
        self._resend_timer = self.create_timer(LATCHED_RESEND_S, self._resend_latched)
        self.get_logger().info(
            f'serving {len(TOPICS)} topics to Foxglove on {self.url} '
            f'({"JPEG " + str(p.jpeg_quality) if p.jpeg_quality else "raw"} images)')
        if not _is_loopback(p.host):
            self.get_logger().warning(
                f'{self.url} is reachable beyond this machine: anyone on that network can watch '
                'the car (no authentication); see docs/live_view.md')

    def _start_sdk_server(self):
        """Start the SDK's server on a private loopback address and any port, for the gate."""
        name = f'monet_ros {self.get_fully_qualified_name()}'
        last = None
        # 127.0.0.1 last: a system where only it is configured on lo (not Linux) still works.
        for host in (_private_loopback(), _private_loopback(), '127.0.0.1'):
            try:
                server = self._fg.start_server(name=name, host=host, port=0,
                                               context=self._fg_context,
                                               server_listener=self._listener)
            except RuntimeError as exc:
                last = exc
                continue
            self._sdk_host = host
            return server
        raise last

    def _on_refused(self, origin, peer):
        """Count a handshake refused for its Origin (a gate thread); WARN, throttled."""
        self.diag.count('refused_origins')
        now = time.monotonic()
        if now - self._refused_warned >= REFUSED_WARN_PERIOD_S:
            self._refused_warned = now
            self.get_logger().warning(
                f'refused a WebSocket handshake from Origin {origin!r} (client {peer[0]}): not '
                f'in allowed_origins {list(self.params.allowed_origins)}: a web page of that '
                'origin could watch the camera; if it is yours, add it to allowed_origins '
                '(config/foxglove_server.yaml). Later refusals: /diagnostics refused_origins')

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
        # The SDK's server first: its goodbye reaches the clients through the gate, which then
        # lets them close (their port, not the public one, keeps the TIME_WAIT).
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        gate = getattr(self, '_gate', None)
        if gate is not None:
            gate.stop()
            self._gate = None
        return super().destroy_node()


def main(args=None):
    """Run the Foxglove server node (``ros2 run monet_ros foxglove_server``)."""
    sys.exit(spin_node(FoxgloveServerNode, args))


if __name__ == '__main__':
    main()

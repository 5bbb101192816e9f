"""foxglove_server node contract: a WebSocket client on loopback sees the channels and data.

The client speaks the Foxglove WebSocket protocol as the Foxglove app does (``websocket-client``;
the SDK's server picks ``foxglove.sdk.v1`` from the subprotocols offered): JSON ``serverInfo``
and ``advertise``, a JSON ``subscribe``, then binary message frames (opcode 1, subscription id
u32, log time u64, payload). Payloads are JSON or protobuf (Foxglove's well-known schemas),
decoded here with a few lines of protobuf wire format.
"""
import json
import socket
import struct
import time

import cv2
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from ros_harness import diagnostic_value, NodeProcess, Probe
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, Float32MultiArray, String
import websocket

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.stamps import stamp_dimension

SUBPROTOCOLS = ['foxglove.websocket.v1', 'foxglove.sdk.v1']
TOPICS = {'/camera/image_raw', '/monet/live_view', '/monet/decision/probabilities',
          '/monet/decision/entropy', '/monet/decision/label', '/hybrid/source',
          '/monet/command', '/hybrid/command', '/scan'}
CLASSES = ('ST', 'LT', 'RT', 'CA')
DIAG = '/diagnostics'


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _connect(port, node, timeout=30.0):
    """Connect to the node's server once it listens (it starts after rclpy and the channels)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return websocket.create_connection(f'ws://127.0.0.1:{port}', timeout=5,
                                               subprotocols=SUBPROTOCOLS)
        except (ConnectionError, OSError, websocket.WebSocketException):
            if time.monotonic() > deadline or not node.alive():
                raise AssertionError(f'no server on 127.0.0.1:{port}\n{node.output}')
            time.sleep(0.2)


def _protobuf(data):
    """Decode protobuf wire format into {field number: [values]} (bytes for length-delimited)."""
    fields, i = {}, 0

    def varint():
        nonlocal i
        value, shift = 0, 0
        while True:
            byte = data[i]
            i += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if not byte & 0x80:
                return value
    while i < len(data):
        key = varint()
        number, wire = key >> 3, key & 7
        if wire == 0:
            value = varint()
        elif wire == 1:
            value, i = data[i:i + 8], i + 8
        elif wire == 2:
            size = varint()
            value, i = data[i:i + size], i + size
        elif wire == 5:
            value, i = data[i:i + 4], i + 4
        else:
            raise ValueError(f'wire type {wire} at {i}')
        fields.setdefault(number, []).append(value)
    return fields


def _u32(raw):
    return struct.unpack('<I', raw)[0]


class Client:
    """The protocol's client side: advertised channels, subscriptions, received payloads."""

    def __init__(self, ws):
        self.ws = ws
        self.server_info = None
        self.channels = {}          # topic -> advertised channel
        self.received = {}          # subscription id -> [payload bytes]

    def pump(self, until, timeout):
        """Read frames until ``until()`` holds; return whether it did in time."""
        deadline = time.monotonic() + timeout
        while not until():
            if time.monotonic() > deadline:
                return False
            self.ws.settimeout(max(0.05, min(0.5, deadline - time.monotonic())))
            try:
                opcode, data = self.ws.recv_data()
            except websocket.WebSocketTimeoutException:
                continue
            if opcode == websocket.ABNF.OPCODE_TEXT:
                message = json.loads(data)
                if message['op'] == 'serverInfo':
                    self.server_info = message
                elif message['op'] == 'advertise':
                    self.channels.update({c['topic']: c for c in message['channels']})
            elif opcode == websocket.ABNF.OPCODE_BINARY and data[0] == 1:
                sub_id = _u32(data[1:5])
                self.received.setdefault(sub_id, []).append(bytes(data[13:]))
        return True

    def subscribe(self, topics):
        subs = [{'id': k, 'channelId': self.channels[t]['id']} for k, t in enumerate(topics)]
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
        return {t: k for k, t in enumerate(topics)}


def _value(probe, key):
    return diagnostic_value(probe, 'foxglove_server', key)


def _publish_until(client, pub, msg, sub_id, timeout=20.0):
    """Publish ``msg`` until the client got a payload on ``sub_id`` (its subscription is
    registered by the server asynchronously); return the first payload."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(msg)
        if client.pump(lambda: sub_id in client.received, 0.5):
            return client.received[sub_id][0]
    raise AssertionError(f'nothing arrived on subscription {sub_id}')


@pytest.mark.slow
@pytest.mark.parametrize('images', ['raw', 'jpeg'])
def test_a_websocket_client_sees_the_channels_and_decodes_messages(images):
    """Advertised: every served topic with its schema; subscribed: the ROS message, decoded.

    Nothing is sent before a client subscribes; the latched /hybrid/source reaches a client
    that subscribes after it was published; the node stops cleanly and frees the port.
    """
    port = _free_port()
    params = {'port': port, 'jpeg_quality': 80 if images == 'jpeg' else 0}
    with Probe('foxglove_probe') as probe, NodeProcess('foxglove_server', params=params) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        source = probe.publisher(String, '/hybrid/source', qos.LATCHED)
        source.publish(String(data='controller: time to collision 0.40 s'))
        entropy = probe.publisher(Float32, '/monet/decision/entropy', qos.DECISION)
        probabilities = probe.publisher(Float32MultiArray, '/monet/decision/probabilities',
                                        qos.DECISION)
        camera = probe.publisher(Image, '/camera/image_raw', qos.SENSOR)
        assert probe.wait_for(lambda: all(p.get_subscription_count() > 0 for p in (
            source, entropy, probabilities, camera)), 30.0), node.output

        ws = _connect(port, node)
        assert ws.subprotocol in SUBPROTOCOLS
        client = Client(ws)
        assert client.pump(lambda: client.server_info and set(client.channels) >= TOPICS, 20.0)
        assert set(client.channels) == TOPICS
        assert 'monet_ros' in client.server_info['name']
        # No capabilities: a viewer can neither publish (drive the car), call services nor set
        # parameters.
        assert client.server_info['capabilities'] == []
        image_schema = 'foxglove.CompressedImage' if images == 'jpeg' else 'foxglove.RawImage'
        for topic, channel in client.channels.items():
            if topic in ('/camera/image_raw', '/monet/live_view'):
                assert (channel['encoding'], channel['schemaName']) == ('protobuf', image_schema)
            elif topic == '/scan':
                assert channel['schemaName'] == 'foxglove.LaserScan'
            else:
                assert (channel['encoding'], channel['schemaEncoding']) == ('json', 'jsonschema')
                assert 'properties' in json.loads(channel['schema']), topic
        # Watched by nobody yet: received, not sent.
        entropy.publish(Float32(data=0.25))
        assert probe.wait_for(lambda: _value(probe, 'messages_in') not in (None, '0'), 20.0)
        assert _value(probe, 'messages_out') == '0' and _value(probe, 'url') == \
            f'ws://127.0.0.1:{port}'

        subs = client.subscribe(['/monet/decision/entropy', '/monet/decision/probabilities',
                                 '/camera/image_raw', '/hybrid/source'])
        got = json.loads(_publish_until(client, entropy, Float32(data=0.75),
                                        subs['/monet/decision/entropy']))
        assert got == {'data': 0.75}
        # Latched in ROS: the value published before the subscription arrives after it.
        assert client.pump(lambda: subs['/hybrid/source'] in client.received, 10.0)
        assert json.loads(client.received[subs['/hybrid/source']][0]) == {
            'source': 'controller', 'reason': 'time to collision 0.40 s',
            'text': 'controller: time to collision 0.40 s'}

        stamp = 1_700_000_001_250_000_007
        msg = conv.float_array(np.array([0.1, 0.2, 0.3, 0.4], np.float32), CLASSES)
        msg.layout.dim.append(stamp_dimension(stamp))
        got = json.loads(_publish_until(client, probabilities, msg,
                                        subs['/monet/decision/probabilities']))
        assert got['label'] == 'CA' and list(got['probabilities']) == list(CLASSES)
        np.testing.assert_allclose(list(got['probabilities'].values()), [0.1, 0.2, 0.3, 0.4],
                                   rtol=1e-6)
        assert got['timestamp'] == {'sec': stamp // 10**9, 'nsec': stamp % 10**9}

        rgb = np.zeros((48, 64, 3), np.uint8)
        rgb[:, :32] = (230, 20, 20)          # left red, right green: channel order shows
        rgb[:, 32:] = (20, 200, 20)
        image = conv.numpy_to_image(rgb, stamp_ns=stamp, frame_id='camera')
        fields = _protobuf(_publish_until(client, camera, image, subs['/camera/image_raw']))
        ts = _protobuf(fields[1][0])
        assert (ts[1][0], ts[2][0]) == (stamp // 10**9, stamp % 10**9)
        if images == 'raw':
            # foxglove.RawImage: width 2, height 3, encoding 4, step 5, data 6, frame_id 7.
            assert (_u32(fields[2][0]), _u32(fields[3][0]), _u32(fields[5][0])) == (64, 48, 192)
            assert fields[4][0] == b'rgb8' and fields[7][0] == b'camera'
            assert fields[6][0] == rgb.tobytes()
        else:
            # foxglove.CompressedImage: data 2, format 3, frame_id 4.
            assert fields[3][0] == b'jpeg' and fields[4][0] == b'camera'
            decoded = cv2.imdecode(np.frombuffer(fields[2][0], np.uint8), cv2.IMREAD_COLOR)
            decoded = cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
            assert decoded.shape == rgb.shape
            assert np.abs(decoded.astype(int) - rgb).mean() < 8.0

        assert node.stop() == 0, node.output
        assert 'Traceback' not in node.output, node.output
        # The server went with the node: the connection is closed and the port is free.
        with pytest.raises((websocket.WebSocketException, ConnectionError, OSError)):
            ws.settimeout(5.0)
            while True:
                ws.recv_data()
        with socket.socket() as s:
            s.bind(('127.0.0.1', port))


@pytest.mark.slow
@pytest.mark.parametrize('case', ['port_taken', 'bad_host'])
def test_an_address_it_cannot_bind_fails_start_up_with_one_line(case):
    """A taken port or a host that is not this machine's: exit 1, one line naming the address."""
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        host = '127.0.0.1' if case == 'port_taken' else 'no-such-host.invalid'
        with NodeProcess('foxglove_server', params={'host': host, 'port': port}) as node:
            assert node.wait(timeout=60.0) == 1
    fatal = [line for line in node.output.splitlines() if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and 'Traceback' not in node.output, node.output
    assert f'{host}:{port}' in fatal[0], fatal


def _handshake(port, node, **kwargs):
    """One handshake with the server once it listens; the open socket, or the refusal."""
    deadline = time.monotonic() + 30.0
    while True:
        try:
            return websocket.create_connection(f'ws://127.0.0.1:{port}', timeout=5,
                                               subprotocols=SUBPROTOCOLS, **kwargs)
        except websocket.WebSocketBadStatusException as exc:
            return exc
        except (ConnectionError, OSError, websocket.WebSocketException):
            if time.monotonic() > deadline or not node.alive():
                raise AssertionError(f'no server on 127.0.0.1:{port}\n{node.output}')
            time.sleep(0.2)


@pytest.mark.slow
def test_a_web_page_of_another_origin_is_refused_with_403():
    """Origin http://evil.example: HTTP 403 and a WARN naming it; loopback, the Foxglove web
    app and clients without an Origin (scripts, not web pages) still get the server."""
    port = _free_port()
    with Probe('foxglove_origin_probe') as probe:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        with NodeProcess('foxglove_server', params={'port': port}) as node:
            accepted = {}
            for origin in ('http://localhost:3000', 'http://127.0.0.1:8080',
                           'https://app.foxglove.dev', None):
                kwargs = {'origin': origin} if origin else {'suppress_origin': True}
                ws = _handshake(port, node, **kwargs)
                assert isinstance(ws, websocket.WebSocket), (origin, ws, node.output)
                client = Client(ws)
                accepted[origin] = client.pump(lambda: client.server_info is not None, 20.0)
                ws.close()
            assert all(accepted.values()), accepted
            for origin in ('http://evil.example', 'http://localhost.evil.example',
                           'null', 'https://app.foxglove.dev.evil.example'):
                refused = _handshake(port, node, origin=origin)
                assert isinstance(refused, websocket.WebSocketBadStatusException), origin
                assert refused.status_code == 403, (origin, refused)
            assert probe.wait_for(lambda: _value(probe, 'refused_origins') == '4', 20.0), \
                _value(probe, 'refused_origins')
            # The server still serves after refusing.
            ws = _handshake(port, node)
            assert isinstance(ws, websocket.WebSocket)
            ws.close()
            node.stop()
    warnings = [ln for ln in node.output.splitlines()
                if 'http://evil.example' in ln and 'allowed_origins' in ln]
    assert warnings and warnings[0].startswith('[WARN]'), node.output


def test_origin_policy_matches_whole_origins_only():
    """Entries match scheme, host and port exactly (``:*`` any port); '*' any; '' nothing."""
    from monet_ros.nodes.foxglove_server import DEFAULT_ALLOWED_ORIGINS, OriginPolicy
    policy = OriginPolicy(DEFAULT_ALLOWED_ORIGINS)
    for origin in (None, 'http://localhost', 'http://localhost:8080', 'HTTP://LOCALHOST:1',
                   'http://127.0.0.1:3000', 'http://[::1]:5173', 'https://app.foxglove.dev'):
        assert policy.allows(origin), origin
    for origin in ('http://evil.example', 'https://localhost:8080', 'http://localhost.evil',
                   'https://app.foxglove.dev:444', 'https://app.foxglove.dev.evil.example',
                   'http://user@localhost:80', 'http://localhost/path', 'null', '', 'garbage'):
        assert not policy.allows(origin), origin
    assert OriginPolicy(['*']).allows('http://evil.example')
    assert not OriginPolicy(['']).allows('http://localhost:1')
    assert OriginPolicy(['']).allows(None)
    assert OriginPolicy(['null']).allows('null')
    with pytest.raises(ValueError, match='allowed_origins'):
        OriginPolicy(['localhost:8080'])

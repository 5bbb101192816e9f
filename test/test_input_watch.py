"""No silent input failure (issue 21): absent, wrong type and refused inputs say so, once.

nodes/input_watch.py: the monet node is fed over loopback DDS what a real recording gives when
it goes wrong (a CompressedImage under /camera/image_raw, no camera at all, frames of a size no
field of view is known for) and must say so in one log line naming the topic and the reason,
with an ERROR on /diagnostics, and one INFO line when good input returns. The states
themselves, the sim-time rule and the once-per-episode logging are checked on a fake clock.
"""
import cv2
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from ros_harness import diagnostic, diagnostics, NodeProcess, Probe
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CompressedImage, Image, LaserScan
import test_node_monet
from test_node_monet import _frame, _map, CMD, Rig
import test_node_topology_map

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics, ERROR, OK, WARN
from monet_ros.nodes.input_watch import (ABSENT, ActiveTime, Input, InputWatch, MIXED_TYPES,
                                         OK_STATE, REFUSED, type_name, WAITING, WRONG_TYPE)

# The tiny models of the monet node's and env1's road graph of the topology_map node's own
# contract tests (module-scoped fixtures).
models = test_node_monet.models
env1_graph = test_node_topology_map.env1_graph

DIAG = '/diagnostics'
IMAGE, COMPRESSED = 'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'
WRONG_LINE = ('topic /camera/image_raw is published as sensor_msgs/msg/CompressedImage, this '
              'node subscribes sensor_msgs/msg/Image')


def _status(probe, name='monet'):
    """The node's latest /diagnostics (level as an int, message, values), or (None, '', {})."""
    status = diagnostic(probe, name)
    return (None, '', {}) if status is None else (status.level, status.message, status.values)


def _lines(node, text):
    return [line for line in node.output.splitlines() if text in line]


def _diag_count(probe, name='monet'):
    return len(diagnostics(probe, name))


def _wait_diagnostics(probe, periods, name='monet', timeout=60.0):
    """Wait for ``periods`` more /diagnostics of the node (about a second each)."""
    start = _diag_count(probe, name)
    assert probe.wait_for(lambda: _diag_count(probe, name) >= start + periods, timeout)


def _monet(models):
    return NodeProcess('monet', params={'model_path': str(models['pt']), 'num_threads': 1,
                                        'max_frame_age_s': 2.0})


# ---- the real node over loopback DDS ---------------------------------------------------------

@pytest.mark.slow
def test_a_compressed_image_under_the_raw_topic_is_one_error_line(models):
    """A CompressedImage on /camera/image_raw: one ERROR line naming both types, ERROR diag.

    Before, the node waited with zero frames while its diagnostics said OK.
    """
    jpeg = cv2.imencode('.jpg', _frame(0))[1].tobytes()
    with Probe('watch_probe_type') as probe, _monet(models) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(CompressedImage, '/camera/image_raw', qos.SENSOR)

        def publishing_until_reported():
            # As a bag's player does: it keeps publishing, none of it ever arrives.
            pub.publish(CompressedImage(format='jpeg', data=jpeg))
            return _status(probe)[2].get('camera_state') == 'wrong_type'
        assert probe.wait_for(publishing_until_reported, 60.0, poll=0.1), node.output
        level, message, values = _status(probe)
        assert level == 2 and WRONG_LINE in message, message
        assert values['camera_topic'] == '/camera/image_raw'
        assert probe.wait_for(lambda: _lines(node, WRONG_LINE), 20.0), node.output
        # Still one line some seconds on, while the publisher keeps sending.
        for _ in range(4):
            pub.publish(CompressedImage(format='jpeg', data=jpeg))
            _wait_diagnostics(probe, 1)
        lines = _lines(node, WRONG_LINE)
        assert len(lines) == 1 and '[ERROR]' in lines[0], node.output
        # The line says what takes such a stream.
        assert "image_transport to 'compressed'" in lines[0]
        assert _status(probe)[2]['camera_in'] == '0' and _status(probe)[0] == 2
        assert node.alive()


@pytest.mark.slow
def test_no_camera_is_one_no_messages_line_cleared_by_frames(models):
    """No camera: after the timeout one 'no messages' line and ERROR; frames clear it (INFO)."""
    with Probe('watch_probe_absent') as probe, _monet(models) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        assert probe.wait_for(lambda: _status(probe)[2].get('camera_state') == 'absent', 60.0), \
            node.output
        level, message, _ = _status(probe)
        assert level == 2 and '/camera/image_raw: no messages for' in message, message
        assert probe.wait_for(lambda: _lines(node, '/camera/image_raw: no messages for'), 20.0)
        _wait_diagnostics(probe, 3)
        lines = _lines(node, '/camera/image_raw: no messages for')
        assert len(lines) == 1 and '[ERROR]' in lines[0] and '(no publisher)' in lines[0], \
            node.output
        # Frames and maps come: commands, the state clears with one INFO line.
        rig = Rig(probe)
        rig.drive(_frame(1), _map(1), timeout=60.0)
        assert probe.wait_for(lambda: _status(probe)[2].get('camera_state') == 'ok'
                              and _status(probe)[2].get('topology_map_state') == 'ok', 30.0)
        assert probe.wait_for(lambda: _lines(node, '/camera/image_raw: messages again'), 20.0)
        clear = _lines(node, '/camera/image_raw: messages again')
        assert len(clear) == 1 and '[INFO]' in clear[0], node.output
        assert len(_lines(node, '/camera/image_raw: no messages for')) == 1
        rig.drive(_frame(2), _map(2), timeout=60.0)
        assert probe.wait_for(lambda: _status(probe)[0] == 0, 20.0), _status(probe)


@pytest.mark.slow
def test_frames_refused_for_seconds_are_one_error_line_cleared_by_good_frames(models):
    """mono8 1000x500, no field of view known: refused frame after frame -> one ERROR line.

    The first refusal is one WARN line; after REFUSED_S one ERROR line with the reason; good
    frames then give a command and one INFO line, and the state is ok again.
    """
    odd = np.zeros((500, 1000), np.uint8)
    reason = 'no field of view known for a 1000x500 mono frame'
    with Probe('watch_probe_refused') as probe, _monet(models) as node:
        rig = Rig(probe)

        def refused_until_reported():
            stamp = rig.now()
            rig.send_map(_map(0), stamp)
            rig.send_frame(odd, stamp)
            return _status(probe)[2].get('camera_state') == 'refused'
        assert probe.wait_for(refused_until_reported, 90.0, poll=0.1), node.output
        level, message, values = _status(probe)
        assert level == 2 and 'every message refused' in message and reason in message
        assert int(values['camera_refused_rejected']) > 0
        assert probe.wait_for(lambda: _lines(node, 'every message refused'), 20.0)
        for _ in range(3):
            refused_until_reported()
            _wait_diagnostics(probe, 1)
        errors = _lines(node, 'every message refused')
        assert len(errors) == 1 and '[ERROR]' in errors[0], node.output
        assert '/camera/image_raw' in errors[0] and reason in errors[0]
        first = _lines(node, 'refused a message (rejected')
        assert len(first) == 1 and '[WARN]' in first[0], node.output
        assert not probe.messages(CMD)
        # Good frames: a command, one INFO line, the state ok.
        rig.drive(_frame(3), _map(3), timeout=60.0)
        assert probe.wait_for(lambda: _status(probe)[2].get('camera_state') == 'ok', 30.0)
        assert probe.wait_for(lambda: _lines(node, 'messages accepted again'), 20.0)
        assert len(_lines(node, 'messages accepted again')) == 1
        assert len(_lines(node, 'every message refused')) == 1
        assert node.alive()


@pytest.mark.slow
def test_topology_map_names_an_odometry_under_its_pose_topic(env1_graph):
    """pose_type PoseStamped, an Odometry published on localization/pose: one ERROR line."""
    path, _ = env1_graph
    wrong = ('topic /localization/pose is published as nav_msgs/msg/Odometry, this node '
             'subscribes geometry_msgs/msg/PoseStamped')
    with Probe('watch_probe_pose') as probe, NodeProcess(
            'topology_map', params={'graph_file': str(path)}) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(Odometry, '/localization/pose', qos.SENSOR)

        def reported():
            pub.publish(Odometry())
            return _status(probe, 'topology_map')[2].get('pose_state') == 'wrong_type'
        assert probe.wait_for(reported, 60.0, poll=0.2), node.output
        level, message, _ = _status(probe, 'topology_map')
        assert level == 2 and wrong in message, message
        _wait_diagnostics(probe, 3, 'topology_map')
        lines = _lines(node, wrong)
        assert len(lines) == 1 and '[ERROR]' in lines[0], node.output
        assert not _lines(node, 'no messages')


@pytest.mark.slow
def test_on_sim_time_a_standing_clock_is_no_absence(env1_graph):
    """use_sim_time, no /clock: no 'no messages' line; /clock running: one, and ERROR.

    A replay that has not started, is paused or has ended stands /clock still: no fault.
    """
    path, _ = env1_graph
    absent = '/localization/pose: no messages for'
    with Probe('watch_probe_sim') as probe, NodeProcess('topology_map', params={
            'graph_file': str(path), 'use_sim_time': True}) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        clock = probe.publisher(Clock, '/clock', qos.SENSOR)
        assert probe.wait_for(lambda: 'waiting for' in node.output, 60.0), node.output
        # Well past the 5 s limit of steady time with /clock standing: nothing said. (A busy
        # machine only runs fewer checks; none of them counts standing time.)
        probe.wait_for(lambda: _lines(node, absent), 12.0)
        assert not _lines(node, absent), node.output
        start = probe.node.get_clock().now().nanoseconds

        def clock_running():
            now = probe.node.get_clock().now().nanoseconds
            clock.publish(Clock(clock=conv.ns_to_stamp(now - start + 1_000_000_000)))
            return bool(_lines(node, absent)) and _status(probe, 'topology_map')[0] == 2
        assert probe.wait_for(clock_running, 60.0, poll=0.05), node.output
        assert len(_lines(node, absent)) == 1 and '(no publisher)' in _lines(node, absent)[0]
        assert 'pose_state' in _status(probe, 'topology_map')[2]


# ---- the rules on a fake clock ---------------------------------------------------------------

def test_type_name_is_the_graph_s():
    """The message class's name as get_publishers_info_by_topic gives it."""
    assert type_name(Image) == IMAGE and type_name(CompressedImage) == COMPRESSED
    assert type_name(LaserScan) == 'sensor_msgs/msg/LaserScan'


def test_absent_then_ok_then_wrong_type_then_refused():
    """Each state at the time it becomes true, the changes returned once, the text named."""
    camera = Input('camera', IMAGE, topic='/camera/image_raw')
    assert camera.update(0.0, []) is None and camera.state == WAITING
    assert camera.update(4.0, []) is None and camera.state == WAITING
    assert camera.update(5.0, []) == WAITING and camera.state == ABSENT
    assert camera.text == '/camera/image_raw: no messages for 5 s (no publisher)'
    assert camera.level == ERROR
    assert camera.update(6.0, [(IMAGE, None)]) is None and camera.state == ABSENT
    assert camera.text.endswith('(1 publisher(s) of the type)')
    camera.received()
    assert camera.update(7.0, [(IMAGE, None)]) == ABSENT and camera.state == OK_STATE
    # Quiet for less than the limit: still ok; then absent again.
    assert camera.update(11.0, [(IMAGE, None)]) is None
    assert camera.update(12.0, [(IMAGE, None)]) == OK_STATE and camera.state == ABSENT
    # Another type on the topic wins over absence.
    assert camera.update(13.0, [(COMPRESSED, None)]) == ABSENT
    assert camera.state == WRONG_TYPE and camera.level == ERROR
    assert camera.text == WRONG_LINE
    assert camera.update(14.0, [(COMPRESSED, None), (IMAGE, None)]) == WRONG_TYPE
    assert camera.state == MIXED_TYPES and camera.level == WARN
    # Refused: every message for 5 s, with the last reason; one accepted ends it.
    t = 15.0
    for _ in range(5):
        camera.received()
        camera.refused('rejected', 'frame is 1000x500')
        camera.update(t, [(IMAGE, None)])
        t += 1.0
    assert camera.state == OK_STATE      # refused since t=15, 4 s so far
    camera.received()
    camera.refused('stale', 'frame stamp is 3 s old')
    assert camera.update(t, [(IMAGE, None)]) == OK_STATE and camera.state == REFUSED
    assert camera.text == ('/camera/image_raw: every message refused for 5 s (6 refused, '
                           'last: stale: frame stamp is 3 s old)')
    assert camera.refused_by == {'rejected': 5, 'stale': 1}
    camera.received()
    camera.accepted()
    assert camera.update(t + 1.0, [(IMAGE, None)]) == REFUSED and camera.state == OK_STATE
    # Refused, then nothing at all: absent, not refused.
    for k in range(7):
        camera.received()
        camera.refused('rejected')
        camera.update(t + 2.0 + k, [])
    assert camera.state == REFUSED and camera.text.endswith('last: rejected)')
    assert camera.update(t + 8.0 + 5.0, []) == REFUSED and camera.state == ABSENT


def test_mixed_messages_are_no_refusal_and_unjudged_inputs_never_refused():
    """One accepted message per check keeps it ok; an input never judged is never refused."""
    judged = Input('scan', 'sensor_msgs/msg/LaserScan', topic='/scan')
    unjudged = Input('entropy', 'std_msgs/msg/Float32', topic='/e')
    for t in range(20):
        for _ in range(3):
            judged.received()
            judged.refused('stale')
            unjudged.received()
        judged.accepted()
        judged.update(float(t), [])
        unjudged.update(float(t), [])
        assert judged.state == unjudged.state == OK_STATE


def test_latched_and_optional_inputs():
    """Latched: absent only before its first message. Optional: never absent, type checked."""
    route = Input('route', 'nav_msgs/msg/Path', topic='/route/path', latched=True)
    route.update(0.0, [])
    assert route.update(5.0, []) == WAITING and route.state == ABSENT
    route.received()
    route.update(6.0, [])
    assert route.update(600.0, []) is None and route.state == OK_STATE
    odometry = Input('odometry', 'nav_msgs/msg/Odometry', topic='/odom', absent_s=None)
    assert odometry.update(600.0, []) is None and odometry.state == WAITING
    assert odometry.update(601.0, [('geometry_msgs/msg/TwistStamped', None)]) == WAITING
    assert odometry.state == WRONG_TYPE


def test_an_absent_input_names_a_publisher_of_incompatible_qos():
    """A best-effort publisher of a reliable subscription delivers nothing: the line says why."""
    command = Input('monet', 'geometry_msgs/msg/TwistStamped', topic='/monet/command',
                    qos_profile=qos.COMMAND)
    command.update(0.0, [])
    command.update(5.0, [('geometry_msgs/msg/TwistStamped', qos.SENSOR)])
    assert command.state == ABSENT
    assert command.text.startswith('/monet/command: no messages for 5 s (1 publisher(s) of the '
                                   'type, QoS incompatible: '), command.text


def test_first_refusal_of_each_reason_is_reported_once():
    """on_first_refusal runs once per reason, whatever the number of refusals."""
    seen = []
    camera = Input('camera', IMAGE, topic='/camera/image_raw')
    camera.on_first_refusal = lambda watched, reason, detail: seen.append((reason, detail))
    for _ in range(100):
        camera.refused('rejected', 'a')
        camera.refused('stale', 'b')
    assert seen == [('rejected', 'a'), ('stale', 'b')]


def test_active_time_stops_with_a_stopped_sim_clock():
    """Without sim time all steady time counts; on sim time only while /clock moves."""
    s = 1_000_000_000
    wall = ActiveTime()
    assert [wall.advance(t) for t in (10 * s, 11 * s, 13 * s + s // 2)] == [0.0, 1.0, 3.5]
    sim = ActiveTime()
    sim.advance(0, 0)
    assert sim.advance(1 * s, 0) == 0.0          # no /clock yet: time 0, standing
    assert sim.advance(2 * s, 5_000) == 1.0      # /clock runs
    assert sim.advance(3 * s, 7_000) == 2.0      # at any rate
    assert sim.advance(60 * s, 7_000) == 2.0     # a paused or finished replay
    assert sim.advance(61 * s, 1_000) == 3.0     # a looped replay jumped back: it runs
    assert sim.advance(61 * s, 2_000) == 3.0     # no steady time, nothing added


class _FakeEndpoint:
    def __init__(self, topic_type):
        self.topic_type = topic_type
        self.qos_profile = qos.SENSOR


class _FakeSubscription:
    def __init__(self, msg_type, topic, callback, qos_profile):
        self.msg_type, self.callback, self.qos_profile = msg_type, callback, qos_profile
        self.topic_name = '/' + topic


class _FakeLogger:
    def __init__(self):
        self.lines = []

    def _log(self, level, text, **_):
        self.lines.append((level, text))

    def error(self, text, **kw):
        self._log('ERROR', text)

    def warning(self, text, **kw):
        self._log('WARN', text)

    def info(self, text, **kw):
        self._log('INFO', text)


class _FakeTime:
    def __init__(self):
        self.nanoseconds = 0

    def to_msg(self):
        return conv.ns_to_stamp(self.nanoseconds)


class _FakeClock:
    """Both the node clock (system time) and the watch's steady clock, stepped by the test."""

    ros_time_is_active = False

    def __init__(self):
        self.time = _FakeTime()

    def now(self):
        return self.time


class _FakeNode:
    """What Diagnostics and InputWatch use of a node, without ROS."""

    def __init__(self):
        self.logger = _FakeLogger()
        self.clock = _FakeClock()
        self.publishers = {}
        self.published = []
        self.subscriptions = {}

    def get_name(self):
        return 'fake'

    def get_fully_qualified_name(self):
        return '/fake'

    def get_logger(self):
        return self.logger

    def get_clock(self):
        return self.clock

    def create_publisher(self, msg_type, topic, profile):
        node = self

        class _Pub:
            def publish(self, msg):
                node.published.append(msg)
        return _Pub()

    def create_timer(self, period, callback, clock=None):
        return None

    def create_subscription(self, msg_type, topic, callback, profile):
        sub = self.subscriptions[topic] = _FakeSubscription(msg_type, topic, callback, profile)
        return sub

    def get_publishers_info_by_topic(self, topic):
        return [_FakeEndpoint(t) for t in self.publishers.get(topic, ())]


def _latest(node):
    status = node.published[-1].status[0]
    return status.level, status.message, {kv.key: kv.value for kv in status.values}


def test_the_watch_logs_one_line_per_episode_and_holds_the_error():
    """Through InputWatch and Diagnostics: one line per change, ERROR held past clear()."""
    node = _FakeNode()
    diag = Diagnostics(node)
    inputs = InputWatch(node, diag)
    inputs._steady = node.clock          # the test steps the watch's steady clock
    got = []
    sub = inputs.subscribe('camera', Image, 'camera/image_raw', got.append, qos.SENSOR)
    camera = inputs['camera']

    def tick(seconds):
        node.clock.time.nanoseconds += int(seconds * 1e9)
        inputs.check()
        diag.publish()
        return _latest(node)
    level, message, values = tick(0.0)
    assert level == OK and values['camera_state'] == 'waiting'
    assert values['camera_topic'] == '/camera/image_raw'
    for _ in range(4):
        tick(1.0)
    level, message, values = tick(1.0)
    assert level == ERROR and values['camera_state'] == 'absent'
    assert message == '/camera/image_raw: no messages for 5 s (no publisher)'
    for _ in range(10):
        level, message, _ = tick(1.0)
    assert message == '/camera/image_raw: no messages for 15 s (no publisher)'
    assert node.logger.lines == [('ERROR', '/camera/image_raw: no messages for 5 s '
                                           '(no publisher)')]
    # A node's own problem and clear() leave the held input fault in place.
    diag.problem('something else', log=False)
    diag.clear()
    level, message, _ = tick(0.5)
    assert level == ERROR and message.startswith('/camera/image_raw: no messages')
    # Another type appears: a new episode, one ERROR line.
    node.publishers['/camera/image_raw'] = [COMPRESSED]
    for _ in range(3):
        level, message, values = tick(1.0)
    assert values['camera_state'] == 'wrong_type' and message.startswith(WRONG_LINE)
    assert node.logger.lines[-1][0] == 'ERROR' and node.logger.lines[-1][1].startswith(
        WRONG_LINE) and "image_transport to 'compressed'" not in node.logger.lines[-1][1]
    assert len(node.logger.lines) == 2
    # Frames of the right type: counted in, refused, then accepted.
    node.publishers['/camera/image_raw'] = [IMAGE]
    for _ in range(8):
        for _ in range(10):
            sub.callback('frame')
            camera.refused('rejected', 'frame is 1000x500')
        level, message, values = tick(1.0)
    assert len(got) == 80 and values['camera_in'] == '80'
    assert values['camera_refused'] == values['camera_refused_rejected'] == '80'
    assert values['camera_state'] == 'refused' and level == ERROR
    assert 'every message refused' in message and 'last: rejected: frame is 1000x500' in message
    kinds = [level for level, _ in node.logger.lines]
    # The first refusal is logged as it happens, the type's end at the next check.
    assert kinds == ['ERROR', 'ERROR', 'WARN', 'INFO', 'ERROR'], node.logger.lines
    assert 'further ones are counted on /diagnostics as camera_refused_rejected' in (
        node.logger.lines[2][1])
    assert node.logger.lines[3][1].startswith('/camera/image_raw: no publisher of another')
    sub.callback('frame')
    camera.accepted()
    level, message, values = tick(1.0)
    assert values['camera_state'] == 'ok' and level == OK and message == 'ok'
    assert node.logger.lines[-1] == ('INFO', '/camera/image_raw: messages accepted again '
                                             '(81 in, 80 refused so far)')
    assert len(node.logger.lines) == 6


def test_a_stopped_sim_clock_is_no_absence():
    """On sim time, a /clock that stands (replay paused, ended, not started) is not a fault."""
    node = _FakeNode()
    node.clock.ros_time_is_active = True
    diag = Diagnostics(node)
    steady = _FakeClock()
    inputs = InputWatch(node, diag)
    inputs._steady = steady
    inputs.subscribe('scan', LaserScan, 'scan', lambda msg: None, qos.SENSOR)
    for _ in range(60):                   # a minute, /clock at 0
        steady.time.nanoseconds += 1_000_000_000
        inputs.check()
    assert inputs['scan'].state == WAITING and not node.logger.lines
    for _ in range(5):                    # /clock runs: five seconds of silence
        steady.time.nanoseconds += 1_000_000_000
        node.clock.time.nanoseconds += 1_000_000_000
        inputs.check()
    assert inputs['scan'].state == ABSENT
    assert node.logger.lines == [('ERROR', '/scan: no messages for 5 s (no publisher)')]


@pytest.mark.parametrize('held', [ERROR, WARN])
def test_diagnostics_hold_release(held):
    """A held condition sets the level and message until released; clear() does not end it."""
    node = _FakeNode()
    diag = Diagnostics(node)
    diag.hold('input:a', 'a is absent', held)
    diag.problem('own problem', WARN, log=False)
    diag.publish()
    level, message, _ = _latest(node)
    assert level == held and message == 'a is absent; own problem'
    diag.clear()
    diag.publish()
    assert _latest(node)[:2] == (held, 'a is absent')
    diag.release('input:a')
    diag.release('input:a')
    diag.publish()
    assert _latest(node)[:2] == (OK, 'ok') and diag.level == OK


@pytest.mark.slow
def test_the_bridge_names_a_twist_on_its_command_topic():
    """A cmd_vel habit: geometry_msgs/Twist on /monet/command never drives, and says so once."""
    from geometry_msgs.msg import Twist
    wrong = ('topic /monet/command is published as geometry_msgs/msg/Twist, this node '
             'subscribes geometry_msgs/msg/TwistStamped')
    with Probe('watch_probe_bridge') as probe, NodeProcess(
            'serial_bridge', params={'dry_run': True}) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(Twist, '/monet/command', qos.COMMAND)

        def reported():
            pub.publish(Twist())
            return _status(probe, 'serial_bridge')[2].get('command_state') == 'wrong_type'
        assert probe.wait_for(reported, 60.0, poll=0.2), node.output
        _wait_diagnostics(probe, 3, 'serial_bridge')
        level, message, _ = _status(probe, 'serial_bridge')
        assert level == 2 and wrong in message, message
        lines = _lines(node, wrong)
        assert len(lines) == 1 and '[ERROR]' in lines[0], node.output
        assert not _lines(node, 'no messages')


@pytest.mark.slow
def test_pose_without_a_scan_says_so():
    """No /scan at all: pose logs one 'no messages' line naming the topic, and an ERROR."""
    import test_node_pose
    from monet_ros.navigation.map_files import save_map_server_map
    from monet_ros.sim.world import load_world
    import tempfile
    grid = load_world('env1', seed=0).occupancy_grid(0.05)
    with tempfile.TemporaryDirectory() as folder:
        map_file = save_map_server_map(f'{folder}/env1.yaml', grid.data,
                                       resolution=grid.resolution,
                                       origin=(grid.origin_x, grid.origin_y))
        with Probe('watch_probe_scan') as probe, NodeProcess(
                'pose', params=test_node_pose.start_params(map_file, (3.0, 1.0, 0.0))) as node:
            probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
            assert probe.wait_for(
                lambda: _status(probe, 'pose')[2].get('scan_state') == 'absent', 60.0), (
                node.output)
            level, message, _ = _status(probe, 'pose')
            assert level == 2 and '/scan' in message, message
            lines = _lines(node, 'no messages')
            assert len(lines) == 1 and '/scan' in lines[0], node.output

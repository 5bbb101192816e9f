"""The serial_bridge node's arming rules, reproduced as issue 20 found them, on virtual Arduinos.

Teleop drives only armed and fresh by stamp; a board with another board_id on the bridge's port
is not armed before a new /vehicle/arm; a second publisher of the command topic or a second
bridge on the domain disarms, until it is gone. Absence of motion is asserted only once a
witness shows the bridge was heard meanwhile (frames at the board, messages counted), never
after a fixed sleep.
"""
import os

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import TwistStamped
import pytest
from ros_harness import NodeProcess, Probe
from std_msgs.msg import Bool
from test_node_serial_bridge import _us, FAST, NEUTRAL, Rig, STEADY_TELEOP

from monet_ros.nodes import qos
from monet_ros.vehicle.protocol import Arm, Command, Mode, NEUTRAL_COMMAND
from monet_ros.vehicle.virtual_arduino import VirtualArduino, VirtualArduinoConfig

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

BOARD_A = 0xA0A0A0A0
BOARD_B = 0xB0B0B0B0


def _as_int(level):
    # A byte field: rclpy gives bytes (b'\x02'), also for the class constants.
    return level if isinstance(level, int) else level[0]


ERROR = _as_int(DiagnosticStatus.ERROR)


@pytest.fixture
def arduino():
    va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.03))
    va.start()
    try:
        yield va
    finally:
        va.stop()


@pytest.fixture
def boards():
    """Two virtual Arduinos with different board ids (EEPROM ids on real boards)."""
    made = [VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.03, board_id=board_id)).start()
            for board_id in (BOARD_A, BOARD_B)]
    try:
        yield made
    finally:
        for va in made:
            va.stop()


def _drive_frames(va):
    """ARM frames and non-neutral COMMAND frames the board accepted."""
    return [f.message for _, _, f in va.received()
            if isinstance(f.message, Arm)
            or (isinstance(f.message, Command) and f.message != NEUTRAL_COMMAND)]


def _status(probe, port=None):
    """The latest serial_bridge DiagnosticStatus (of the bridge on ``port``, if given)."""
    for msg in reversed(probe.messages('/diagnostics')):
        for status in msg.status:
            if status.name != 'serial_bridge':
                continue
            values = {kv.key: kv.value for kv in status.values}
            if port is None or values.get('port') == port:
                return status, values
    return None, {}


def _level(status):
    return _as_int(status.level)


def _arm_until(rig, va, predicate, tries=60):
    """Publish true on /vehicle/arm until ``predicate(va)``: a message sent before DDS matched
    the bridge's subscription is lost, not late."""
    for _ in range(tries):
        rig.arm_pub.publish(Bool(data=True))
        if va.wait_for(predicate, 0.5):
            return True
    return False


def _lines(output, *words):
    return [line for line in output.splitlines() if all(w in line for w in words)]


def test_teleop_drives_only_armed_and_fresh_by_stamp(arduino):
    """Issue 20, item 3: fresh /teleop/command without /vehicle/arm never arms the board (it
    drove at 1750/1950 us); armed it drives, over the model; stamped 10 s off it drives neutral,
    counted; released, the car is disarmed."""
    va = arduino
    with Probe('bridge_rules_teleop') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, **FAST, **STEADY_TELEOP}) as node:
        rig = Rig(probe)
        try:
            rig.human.send(0.5, 0.9)
            # Witness: the teleop stream reaches the bridge and the bridge talks to the board.
            assert probe.wait_for(lambda: int(rig.diag('overrides_in') or 0) >= 50, 60.0), \
                node.output
            assert va.wait_for(lambda v: len(v.received()) >= 50, 30.0), node.output
            assert va.mode is Mode.DISARMED and va.output_us == NEUTRAL
            assert _drive_frames(va) == []
            assert probe.wait_for(lambda: int(rig.diag('neutral_not_armed') or 0) >= 25, 20.0)

            # Armed: teleop drives, and wins over a fresh model command.
            rig.model.send(-0.3, 0.2)
            assert _arm_until(rig, va, lambda v: v.output_us == _us(0.5, 0.9)), node.output

            for offset, key, reason in ((-10.0, 'stale_overrides', 'override_stale_stamp'),
                                        (10.0, 'future_overrides', 'override_future_stamp')):
                rig.human.send(0.5, 0.9, offset_s=offset)
                assert va.wait_for(lambda v: v.output_us == NEUTRAL, 20.0), node.output
                seen = int(rig.diag(key) or 0)
                mark = len(va.received())
                assert probe.wait_for(lambda: int(rig.diag(key) or 0) >= seen + 25
                                      and len(va.received()) >= mark + 25, 30.0), node.output
                # Neutral all along: neither the teleop nor the model (the human has priority).
                assert {(f.message.steering, f.message.throttle) for _, _, f in
                        va.received()[mark:] if isinstance(f.message, Command)} == {(0, 0)}
                assert va.mode is Mode.ARMED
                assert probe.wait_for(lambda: int(rig.diag(f'neutral_{reason}') or 0) > 0, 20.0)
                rig.human.send(0.5, 0.9)
                assert va.wait_for(lambda v: v.output_us == _us(0.5, 0.9), 20.0), node.output

            # Let go: disarmed, the model does not take over.
            rig.human.pause()
            assert va.wait_for(lambda v: v.mode is Mode.DISARMED, 20.0), node.output
            assert va.output_us == NEUTRAL
        finally:
            rig.close()


def _repoint(link, target):
    tmp = f'{link}.new'
    os.symlink(target, tmp)
    os.replace(tmp, link)


def test_a_board_with_another_id_on_the_port_is_not_armed(boards, tmp_path):
    """Issue 20, item 4: board A's pty goes away and board B answers on the same path; the
    bridge (armed, streaming) armed B and drove it at 1650/1800 us. Now B only gets DISARM and
    heartbeats, one log line and an ERROR say why, until a /vehicle/arm that comes after B."""
    a, b = boards
    link = tmp_path / 'ttyBOARD'
    os.symlink(a.pts_path, link)
    port = str(link)
    with Probe('bridge_rules_board') as probe, NodeProcess('serial_bridge', params={
            'port': port, 'arm_on_start': True, **FAST}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.3, 0.6)
            assert a.wait_for(lambda v: v.output_us == (1650, 1800), 30.0), node.output
            a.unplug()
            _repoint(link, b.pts_path)
            # Witness: B was opened, said HELLO and has heard the bridge for a while.
            assert b.wait_for(lambda v: v.host_opens >= 1 and len(v.received()) >= 50, 60.0), \
                node.output
            assert b.mode is Mode.DISARMED and b.output_us == NEUTRAL
            assert _drive_frames(b) == []
            assert probe.wait_for(lambda: int(rig.diag('neutral_board_mismatch') or 0) >= 25
                                  and rig.diag('foreign_board_id') == f'0x{BOARD_B:08x}'
                                  and rig.diag('pinned_board_id') == f'0x{BOARD_A:08x}',
                                  20.0), node.output
            assert probe.wait_for(lambda: _status(probe)[0] is not None
                                  and _level(_status(probe)[0]) == ERROR
                                  and 'b0b0b0b0' in _status(probe)[0].message, 20.0), \
                (_status(probe), node.output)
            assert len(_lines(node.output, '0xb0b0b0b0', 'not arming')) == 1, node.output

            # An arm after B appeared accepts B: it drives, and B is now the pinned board.
            assert _arm_until(rig, b, lambda v: v.output_us == (1650, 1800)), node.output
            assert probe.wait_for(lambda: rig.diag('pinned_board_id') == f'0x{BOARD_B:08x}'
                                  and rig.diag('foreign_board_id') == '', 20.0)
            assert probe.wait_for(lambda: _level(_status(probe)[0]) != ERROR, 20.0)
            assert int(rig.diag('board_mismatches')) == 1
        finally:
            rig.close()


def test_a_configured_board_id_refuses_another_board(boards):
    """board_id set to B's id: board A is never armed, whatever arm_on_start says."""
    a, _ = boards
    with Probe('bridge_rules_board_id') as probe, NodeProcess('serial_bridge', params={
            'port': a.port, 'arm_on_start': True, 'board_id': BOARD_B, **FAST}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.3, 0.6)
            assert a.wait_for(lambda v: v.host_opens >= 1 and len(v.received()) >= 50, 60.0), \
                node.output
            assert a.mode is Mode.DISARMED and _drive_frames(a) == []
            assert probe.wait_for(lambda: int(rig.diag('neutral_board_mismatch') or 0) > 0,
                                  20.0), node.output
            assert rig.diag('pinned_board_id') == f'0x{BOARD_B:08x}'
        finally:
            rig.close()


def test_a_second_publisher_of_the_command_topic_disarms_until_it_goes(arduino):
    """Issue 20, item 5: another node publishing /monet/command (a second stack's monet):
    DISARM, an ERROR and one log line; it goes: the bridge drives again. A subscriber of the
    topic (``ros2 topic echo``) is no conflict."""
    va = arduino
    with Probe('bridge_rules_pub') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, 'arm_on_start': True, **FAST}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.4, 0.2)
            assert va.wait_for(lambda v: v.output_us == _us(0.4, 0.2), 30.0), node.output
            with Probe('bridge_rules_intruder') as intruder:
                intruder.publisher(TwistStamped, '/monet/command', qos.COMMAND)
                assert va.wait_for(lambda v: v.mode is Mode.DISARMED, 60.0), node.output
                assert va.output_us == NEUTRAL
                assert probe.wait_for(lambda: rig.diag('conflict') == 'second_publisher'
                                      and int(rig.diag('neutral_second_publisher') or 0) > 0
                                      and _level(_status(probe)[0]) == ERROR, 20.0)
                # DDS tells the intruder's endpoint a moment before its node's name: the status
                # names it by a later graph check (polled: a loaded host is late with both).
                assert probe.wait_for(
                    lambda: 'bridge_rules_intruder' in _status(probe)[0].message, 20.0), \
                    _status(probe)[0].message
            assert va.wait_for(lambda v: v.output_us == _us(0.4, 0.2), 60.0), node.output
            assert len(_lines(node.output, 'second publisher', 'not arming')) == 1, node.output
            assert probe.wait_for(lambda: rig.diag('conflict') == '', 20.0)
            refusals = len(_lines(node.output, 'not arming:'))

            with Probe('bridge_rules_echo') as echo:
                echo.subscribe(TwistStamped, '/monet/command', qos.COMMAND)
                # Witness: the bridge's own view of the graph has the echo in it.
                assert probe.wait_for(lambda: rig.diag('command_subscribers') == '2', 60.0), \
                    node.output
                # The echo is no conflict: the board stays driven. On a loaded host a starved
                # bridge can miss the board's 250 ms watchdog (FAILSAFE, seen in CI with two
                # trainings beside it); the bridge re-arms it by itself, while a conflict would
                # hold it disarmed with a new 'not arming' line.
                assert va.wait_for(lambda v: v.mode is Mode.ARMED
                                   and v.output_us == _us(0.4, 0.2), 30.0), node.output
                assert len(_lines(node.output, 'not arming:')) == refusals, node.output
                assert rig.diag('conflict') == ''
        finally:
            rig.close()


def test_a_second_bridge_disarms_both_and_another_namespace_does_not(boards):
    """Two /serial_bridge nodes on one domain (two stacks): each refuses to arm; the second
    gone, the first drives again. A bridge in another namespace (another car) is only listed."""
    a, b = boards
    with Probe('bridge_rules_bridges') as probe, NodeProcess('serial_bridge', params={
            'port': a.port, 'arm_on_start': True, **FAST}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.4, 0.2)
            assert a.wait_for(lambda v: v.output_us == _us(0.4, 0.2), 30.0), node.output
            with NodeProcess('serial_bridge', params={
                    'port': b.port, 'arm_on_start': True, **FAST}) as second:
                assert a.wait_for(lambda v: v.mode is Mode.DISARMED, 60.0), node.output
                assert b.wait_for(lambda v: v.host_opens >= 1 and len(v.received()) >= 50,
                                  60.0), second.output
                assert b.wait_for(lambda v: v.mode is Mode.DISARMED
                                  and v.output_us == NEUTRAL, 30.0), second.output
                for port, out in ((a.port, node), (b.port, second)):
                    assert probe.wait_for(
                        lambda: _status(probe, port)[1].get('conflict') == 'second_bridge'
                        and _level(_status(probe, port)[0]) == ERROR, 30.0), out.output
            assert a.wait_for(lambda v: v.output_us == _us(0.4, 0.2), 60.0), node.output
            assert len(_lines(node.output, 'second bridge', 'not arming')) == 1, node.output
            refusals = len(_lines(node.output, 'not arming:'))

            with NodeProcess('serial_bridge', params={'port': b.port, **FAST},
                             ros_args=('-r', '__ns:=/car2')) as other_car:
                # Witness: the first bridge sees the other car's bridge (the second's /diagnostics
                # is the same topic: the first one's status is told apart by its port).
                assert probe.wait_for(lambda: '/car2/serial_bridge' in _status(probe, a.port)[1]
                                      .get('other_bridges', ''), 60.0), \
                    node.output + other_car.output
                assert _status(probe, a.port)[1].get('conflict') == ''
                # The other car's bridge is no conflict: board a stays driven. On a loaded host
                # a starved bridge can miss the board's 250 ms watchdog (FAILSAFE, once seen in
                # CI); the bridge re-arms it by itself, while a conflict would hold it disarmed
                # with a new 'not arming' line.
                assert a.wait_for(lambda v: v.mode is Mode.ARMED
                                  and v.output_us == _us(0.4, 0.2), 30.0), node.output
                assert len(_lines(node.output, 'not arming:')) == refusals, node.output
                assert _status(probe, a.port)[1].get('conflict') == ''
        finally:
            rig.close()


def test_the_graph_check_follows_a_remapped_command_topic():
    """up --hybrid remaps the bridge onto /hybrid/command: publishers of /monet/command (the
    monet node and the arbiter's inputs) are no conflict there, a second one of /hybrid/command
    is. Dry-run: no board is needed to see the verdict."""
    with Probe('bridge_rules_hybrid') as probe, NodeProcess('serial_bridge', params={
            'dry_run': True, 'arm_on_start': True},
            ros_args=('-r', 'monet/command:=hybrid/command')) as node:
        rig = Rig(probe)                    # rig.model publishes /monet/command
        probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)    # a second one
        probe.publisher(TwistStamped, '/hybrid/command', qos.COMMAND)   # the arbiter
        try:
            assert probe.wait_for(lambda: rig.diag('command_publishers') == '1'
                                  and rig.diag('conflict') == '', 60.0), node.output
            with Probe('bridge_rules_hybrid_intruder') as intruder:
                intruder.publisher(TwistStamped, '/hybrid/command', qos.COMMAND)
                assert probe.wait_for(lambda: rig.diag('conflict') == 'second_publisher',
                                      60.0), node.output
                assert '/hybrid/command' in _status(probe)[0].message
            assert probe.wait_for(lambda: rig.diag('conflict') == '', 60.0), node.output
        finally:
            rig.close()

"""serial_bridge node contract: the real node over loopback DDS, a virtual Arduino on a pty."""
import math
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
import pytest
from ros_harness import fifo_permitted, NodeProcess, Probe
from std_msgs.msg import Bool, String

from monet_ros import realtime
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes import runner
from monet_ros.vehicle.protocol import Command, command_to_us, Mode
from monet_ros.vehicle.virtual_arduino import VirtualArduino, VirtualArduinoConfig

NEUTRAL = (1500, 1500)
# Short link timeouts so that unplug and reconnect take a fraction of a second.
FAST = {'hello_timeout_s': 1.0, 'silence_timeout_s': 0.5, 'backoff_initial_s': 0.05,
        'backoff_max_s': 0.2}
# A teleop stream from the test process can pause for longer than the car's 0.2 s on a loaded
# machine (CI: 2 cores, 4 workers, nodes beside), and a pause reads as the human letting go,
# which disarms the car: the tests that stream /teleop/command give it 2 s.
STEADY_TELEOP = {'override_timeout_s': 2.0}


def _us(steering, throttle):
    return (command_to_us(round(steering * 1000)), command_to_us(round(throttle * 1000)))


class Streamer:
    """Publishes one command again and again at 50 Hz, fresh stamp each time, until told."""

    def __init__(self, probe, topic):
        self._probe = probe
        self._pub = probe.publisher(TwistStamped, topic, qos.COMMAND)
        self._value = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, steering, throttle, offset_s=0.0):
        """Stream this command, stamped ``offset_s`` from now (-10: 10 s old, +10: future)."""
        self._value = (steering, throttle, int(offset_s * 1e9))

    def pause(self):
        self._value = None

    @property
    def publisher(self):
        """The stream's publisher, to publish on it by hand while the stream is paused."""
        return self._pub

    def _run(self):
        while not self._stop.wait(0.02):
            value = self._value
            if value is not None:
                steering, throttle, offset_ns = value
                stamp = self._probe.node.get_clock().now().nanoseconds + offset_ns
                self._pub.publish(conv.command_to_msg(steering, throttle, stamp_ns=stamp))

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)


class Rig:
    """The probe's side of the bridge: command streams, arm switch, what the bridge reports."""

    def __init__(self, probe):
        self.probe = probe
        probe.subscribe(TwistStamped, '/rc/command', qos.COMMAND)
        probe.subscribe(String, '/vehicle/mode', qos.LATCHED)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        self.model = Streamer(probe, '/monet/command')
        self.human = Streamer(probe, '/teleop/command')
        self.arm_pub = probe.publisher(Bool, '/vehicle/arm', qos.COMMAND)

    def mode(self):
        msgs = self.probe.messages('/vehicle/mode')
        return msgs[-1].data if msgs else None

    def wait_mode(self, mode, timeout=20.0):
        return self.probe.wait_for(lambda: self.mode() == mode, timeout)

    def diag(self, key):
        for msg in reversed(self.probe.messages('/diagnostics')):
            for status in msg.status:
                if status.name == 'serial_bridge':
                    values = {kv.key: kv.value for kv in status.values}
                    if key in values:
                        return values[key]
        return None

    def close(self):
        self.model.close()
        self.human.close()


@pytest.fixture
def arduino():
    va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.03))
    va.start()
    try:
        yield va
    finally:
        va.stop()


@pytest.mark.slow
def test_bridge_drives_the_board_and_falls_back_to_neutral(arduino):
    """Commands reach PWM; stale, NaN and out-of-range commands give neutral (board still armed).

    Then: RC readings come back on /rc/command, the mode on /vehicle/mode; the human override
    wins and, released, leaves the car disarmed until /vehicle/arm; unplug is reported and the
    bridge reconnects and drives again; a second bridge on the same port exits with one line.
    """
    va = arduino
    with Probe('bridge_probe') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, 'arm_on_start': True, **FAST, **STEADY_TELEOP}) as node:
        rig = Rig(probe)
        try:
            assert va.wait_for(lambda v: v.mode is Mode.ARMED, 20.0), node.output
            assert rig.wait_mode('armed')
            rig.model.send(0.5, 0.2)
            assert va.wait_for(lambda v: v.output_us == _us(0.5, 0.2), 20.0), node.output
            rig.model.send(-1.0, 1.0)
            assert va.wait_for(lambda v: v.output_us == (1000, 2000), 5.0)
            # Each new command is also written as it arrives (send_on_command, the default).
            assert probe.wait_for(lambda: int(rig.diag('immediate_frames') or 0) > 0, 20.0)

            # Stall: the bridge itself sends neutral; the board stays armed (no watchdog trip).
            rig.model.pause()
            t0 = time.monotonic()
            assert va.wait_for(lambda v: v.output_us == NEUTRAL, 5.0)
            assert time.monotonic() - t0 >= 0.1
            assert va.mode is Mode.ARMED and va.counters()['watchdog_trips'] == 0
            # With no command arriving, one frame per tick at 50 Hz all the same (loose bounds:
            # the machine is shared; the exact schedule is BridgeCore's own test).
            t0 = time.monotonic()
            time.sleep(1.0)
            t1 = time.monotonic()
            frames = [t for t, _, _ in va.received() if t0 <= t <= t1]
            assert 25 <= len(frames) <= 60, len(frames)

            # Non-finite and out-of-range commands: neutral while they keep coming, not clipped.
            for bad in ((math.nan, 0.3), (0.2, math.inf), (1.5, 0.0)):
                rig.model.send(0.3, 0.3)
                assert va.wait_for(lambda v: v.output_us == _us(0.3, 0.3), 5.0)
                rig.model.send(*bad)
                assert va.wait_for(lambda v: v.output_us == NEUTRAL, 5.0), bad
                time.sleep(0.2)
                assert va.output_us == NEUTRAL and va.mode is Mode.ARMED, bad
            assert probe.wait_for(lambda: int(rig.diag('invalid_commands') or 0) >= 3
                                  and int(rig.diag('neutral_non_finite') or 0) > 0
                                  and int(rig.diag('neutral_out_of_range') or 0) > 0, 20.0)

            # The RC receiver's sticks, as the board reports them, come back normalised.
            va.set_rc(steering_us=1600, throttle_us=1400)
            assert probe.wait_for(lambda: any(
                abs(m.twist.angular.z - 0.2) < 1e-9 and abs(m.twist.linear.x + 0.2) < 1e-9
                for m in probe.messages('/rc/command')), 20.0)
            rc = probe.messages('/rc/command')[-1]
            now = probe.node.get_clock().now().nanoseconds
            assert rc.header.frame_id == 'base_link'
            assert 0 <= now - conv.stamp_to_ns(rc.header.stamp) < 5_000_000_000

            # The human override wins over the model ...
            rig.model.send(0.5, 0.2)
            rig.human.send(-0.4, 0.1)
            assert va.wait_for(lambda v: v.output_us == _us(-0.4, 0.1), 5.0)
            # ... and when it is released the car is disarmed, whatever the model says.
            rig.human.pause()
            assert va.wait_for(lambda v: v.mode is Mode.DISARMED, 20.0)
            assert rig.wait_mode('disarmed')
            time.sleep(0.3)
            assert va.output_us == NEUTRAL
            rig.arm_pub.publish(Bool(data=True))
            assert va.wait_for(lambda v: v.output_us == _us(0.5, 0.2), 20.0)

            # Unplug: reported; replug: the board resets, the bridge re-arms and drives again.
            va.unplug()
            assert rig.wait_mode('disconnected')
            assert va.wait_for(lambda v: v.output_us == NEUTRAL, 5.0)
            hellos = va.hellos_sent
            va.replug()
            assert va.wait_for(lambda v: v.hellos_sent > hellos, 20.0)
            assert va.wait_for(lambda v: v.output_us == _us(0.5, 0.2), 20.0), node.output
            assert rig.wait_mode('armed')

            with NodeProcess('serial_bridge', params={'port': va.port}) as second:
                assert second.wait(timeout=30.0) == 1
            fatal = [line for line in second.output.splitlines() if line.startswith('[FATAL]')]
            assert len(fatal) == 1 and va.port in fatal[0] and 'already open' in fatal[0]
            # The second bridge was on the graph for a moment: the first may have seen it and
            # disarmed the board meanwhile (one stack per domain); it drives again without it.
            assert node.alive()
            assert va.wait_for(lambda v: v.output_us == _us(0.5, 0.2), 30.0), node.output
            assert va.counters()['err_crc'] == 0
        finally:
            rig.close()
    # Stopping the node disarms the board at once rather than leaving it to the watchdog.
    assert va.wait_for(lambda v: v.mode is Mode.DISARMED, 5.0)
    assert va.counters()['watchdog_trips'] == 0


@pytest.mark.slow
def test_dry_run_never_opens_the_port(arduino):
    """Dry-run: decisions are made and counted, the port is never opened, zero bytes written."""
    va = arduino
    with Probe('bridge_probe_dry') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, 'dry_run': True, 'arm_on_start': True}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.5, 0.5)
            assert rig.wait_mode('dry_run'), node.output
            assert probe.wait_for(lambda: int(rig.diag('commands_in') or 0) > 10
                                  and int(rig.diag('action_command') or 0) > 10, 20.0)
            assert rig.diag('bytes_written') == '0' and rig.diag('dry_run') == 'True'
            assert va.host_opens == 0 and va.received() == []
        finally:
            rig.close()


@pytest.mark.slow
def test_realtime_priority_puts_every_thread_on_fifo(arduino):
    """realtime_priority: every thread of the node (the link's reader too) on SCHED_FIFO, and
    /diagnostics says so; where the system refuses it the node drives on, saying why."""
    va = arduino
    permitted = fifo_permitted(7)
    with Probe('bridge_probe_rt') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, 'arm_on_start': True, 'realtime_priority': 7}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.25, 0.5)
            assert va.wait_for(lambda v: v.output_us == _us(0.25, 0.5), 20.0), node.output
            assert probe.wait_for(lambda: rig.diag('realtime') is not None, 10.0), node.output
            policies = realtime.policies(node.proc.pid)
            if permitted:
                assert rig.diag('realtime').startswith('SCHED_FIFO 7 on '), rig.diag('realtime')
                assert len(policies) > 1 and set(policies.values()) == {(os.SCHED_FIFO, 7)}, \
                    policies
            else:
                assert rig.diag('realtime').startswith('SCHED_FIFO 7 refused'), node.output
                assert 'running on the normal scheduler' in node.output
                assert set(policies.values()) == {(os.SCHED_OTHER, 0)}, policies
        finally:
            rig.close()


def _read_trace(path):
    """{event: {stamp_ns: [t_ns, ...]}} of a node's trace_file (nodes/trace.py)."""
    events = {}
    for line in path.read_text().splitlines():
        kind, stamp, t = line.split()
        events.setdefault(kind, {}).setdefault(int(stamp), []).append(int(t))
    return events


@pytest.mark.slow
@pytest.mark.parametrize('send_on_command', [True, False])
def test_trace_and_writing_a_new_command_at_once(arduino, tmp_path, send_on_command):
    """trace_file records each command's arrival and every frame that carried it.

    With send_on_command a new command is written as it arrives (``immediate_frames``), besides
    the ticks; without it only the ticks write, one frame per tick while commands stream in.
    """
    va = arduino
    trace = tmp_path / 'bridge.trace'
    with Probe('bridge_probe_trace') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, 'arm_on_start': True, 'send_on_command': send_on_command,
            'trace_file': str(trace), **FAST}) as node:
        rig = Rig(probe)
        try:
            rig.model.send(0.4, 0.1)
            assert va.wait_for(lambda v: v.output_us == _us(0.4, 0.1), 20.0), node.output
            assert probe.wait_for(lambda: int(rig.diag('commands_in') or 0) > 25, 20.0)
            if send_on_command:
                assert probe.wait_for(lambda: int(rig.diag('immediate_frames') or 0) > 0, 20.0)
            else:
                t0 = time.monotonic()
                time.sleep(1.0)
                frames = [t for t, _, _ in va.received() if t0 <= t <= time.monotonic()]
                assert 25 <= len(frames) <= 60, len(frames)
                assert rig.diag('immediate_frames') == '0'

        finally:
            rig.close()
        assert node.stop() == 0
    events = _read_trace(trace)
    received, written = events['receive'], events['write']
    assert len(received) > 10 and written
    # A frame carries a command that arrived before it, under that command's stamp.
    assert set(written) <= set(received)
    assert all(min(written[s]) >= min(received[s]) for s in written)


@pytest.mark.slow
@pytest.mark.parametrize('params, expect', [
    ({'port': '/dev/does-not-exist-monet', 'fail_if_absent': True}, '/dev/does-not-exist-monet'),
    ({'use_sim_time': True}, 'dry_run'),
    ({'rate_hz': 0.0}, 'rate_hz'),
    # LinkConfig's own check, now at start-up whatever port_topic says.
    ({'backoff_initial_s': 1.0, 'backoff_max_s': 0.5, 'port_topic': '/test/port'},
     'link.backoff_max_s must be >= link.backoff_initial_s'),
    ({'port': '/dev/null', 'require_pty': True}, 'not a pseudo-terminal'),
    ({'prot': '/dev/ttyACM0'}, "unknown parameter 'prot' (did you mean 'port'?)"),
])
def test_start_up_errors_are_one_line(params, expect):
    """An absent port (when told to fail), sim time on hardware, a bad rate: exit 1, one line."""
    with NodeProcess('serial_bridge', params=params) as node:
        assert node.wait(timeout=30.0) == 1
    fatal = [line for line in node.output.splitlines() if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and expect in fatal[0] and 'Traceback' not in node.output, node.output


@pytest.mark.slow
def test_the_executor_is_chosen_by_environment():
    """MONET_ROS_EXECUTOR: events (the default) or single; anything else stops with one line."""
    assert runner.executor_name({}) == (runner.DEFAULT_EXECUTOR, False) == ('events', False)
    assert runner.executor_name({'MONET_ROS_EXECUTOR': ' Single '}) == ('single', True)
    with pytest.raises(ValueError, match='choose one of single, events'):
        runner.executor_name({'MONET_ROS_EXECUTOR': 'multi'})
    with NodeProcess('serial_bridge', params={'dry_run': True},
                     env={'MONET_ROS_EXECUTOR': 'multi'}) as node:
        assert node.wait(timeout=30.0) == 1
    fatal = [line for line in node.output.splitlines() if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and 'MONET_ROS_EXECUTOR' in fatal[0], node.output


def _commands(va, t0=-math.inf, t1=math.inf):
    """The (steering, throttle) of every COMMAND frame the board accepted between t0 and t1."""
    return [(f.message.steering, f.message.throttle) for t, _, f in va.received()
            if t0 <= t <= t1 and isinstance(f.message, Command)]


@pytest.mark.slow
def test_stale_and_future_stamped_commands_drive_neutral(arduino):
    """Commands stamped 10 s in the past or the future keep the board's PWM neutral; counted.

    They arrive at 50 Hz, so only their stamps are wrong. Until the first fresh command the
    board receives COMMAND frames, all neutral; a fresh command then drives it; after the switch
    to future stamps every frame is neutral again, and a fresh command drives once more.
    """
    va = arduino
    with Probe('bridge_probe_stamps') as probe, NodeProcess('serial_bridge', params={
            'port': va.port, 'arm_on_start': True}) as node:
        rig = Rig(probe)
        try:
            assert va.wait_for(lambda v: v.mode is Mode.ARMED, 20.0), node.output
            rig.model.send(0.5, 0.2, offset_s=-10.0)
            assert probe.wait_for(lambda: int(rig.diag('stale_commands') or 0) >= 25
                                  and int(rig.diag('neutral_stale_stamp') or 0) >= 25,
                                  30.0), node.output
            # No fresh command was ever sent: every frame so far commanded neutral.
            sent = _commands(va)
            assert len(sent) >= 20 and set(sent) == {(0, 0)}, set(sent)
            assert va.output_us == NEUTRAL and va.mode is Mode.ARMED

            rig.model.send(0.5, 0.2)
            assert va.wait_for(lambda v: v.output_us == _us(0.5, 0.2), 20.0), node.output

            rig.model.send(0.5, 0.2, offset_s=10.0)
            assert va.wait_for(lambda v: v.output_us == NEUTRAL, 20.0), node.output
            t0 = time.monotonic()
            future = int(rig.diag('future_commands') or 0)
            assert probe.wait_for(lambda: int(rig.diag('future_commands') or 0) >= future + 25,
                                  30.0), node.output
            t1 = time.monotonic()
            sent = _commands(va, t0, t1)
            assert len(sent) >= 20 and set(sent) == {(0, 0)}, set(sent)
            assert va.output_us == NEUTRAL and va.mode is Mode.ARMED
            assert int(rig.diag('neutral_future_stamp') or 0) > 0

            rig.model.send(-0.3, 0.4)
            assert va.wait_for(lambda v: v.output_us == _us(-0.3, 0.4), 20.0), node.output
            # No watchdog-trip assertion here: a loaded CI machine may pause the bridge past
            # the board's 250 ms (that path is the stall test's); the stamps are this test's.
        finally:
            rig.close()


@pytest.mark.slow
def test_port_from_the_sim_topic_pseudo_terminals_only(arduino):
    """port_topic: the bridge opens the latched announced port; require_pty refuses the rest.

    A bridge told /dev/null (a character device, not a pty) never opens it and reports an
    ERROR; one told the virtual Arduino's pty (a link to /dev/pts/N) opens it and drives.
    """
    va = arduino
    params = {'port_topic': '/test/serial_port', 'require_pty': True, 'arm_on_start': True,
              'port': '/dev/ttyACM-never-opened'}
    with Probe('bridge_probe_port') as probe:
        rig = Rig(probe)
        port_pub = probe.publisher(String, '/test/serial_port', qos.LATCHED)
        try:
            port_pub.publish(String(data='/dev/null'))
            with NodeProcess('serial_bridge', params=params) as node:
                assert probe.wait_for(lambda: 'not a pseudo-terminal' in node.output, 30.0), \
                    node.output
                assert probe.wait_for(lambda: any(
                    s.name == 'serial_bridge' and s.level in (2, b'\x02')
                    and 'not a pseudo' in s.message
                    for m in probe.messages('/diagnostics') for s in m.status), 20.0)
                assert rig.wait_mode('disconnected') and node.alive()
            assert va.host_opens == 0
            port_pub.publish(String(data=va.port))
            with NodeProcess('serial_bridge', params=params) as node:
                assert va.wait_for(lambda v: v.mode is Mode.ARMED, 30.0), node.output
                rig.model.send(0.25, 0.1)
                assert va.wait_for(lambda v: v.output_us == _us(0.25, 0.1), 20.0), node.output
                assert probe.wait_for(lambda: rig.diag('port') == va.port, 20.0)
        finally:
            rig.close()


@pytest.mark.slow
def test_with_sim_time_stamps_are_judged_against_sim_time():
    """Dry-run on use_sim_time: fresh by /clock drives (reason ok), 10 s behind /clock does not.

    /clock starts at 1000 s and commands are stamped from it: by the wall clock every one of
    them is decades old, so only a bridge on sim time lets the fresh ones drive.
    """
    from rosgraph_msgs.msg import Clock
    with Probe('bridge_probe_simtime') as probe, NodeProcess('serial_bridge', params={
            'dry_run': True, 'use_sim_time': True, 'arm_on_start': True}) as node:
        rig = Rig(probe)
        clock_pub = probe.publisher(Clock, '/clock', qos.LATCHED)
        # The rig's own publisher: a second publisher of /monet/command keeps the bridge from
        # arming (one stack per domain).
        pub = rig.model.publisher
        stop = threading.Event()
        offset = {'s': 0.0}

        def run():
            t0 = time.monotonic()
            while not stop.wait(0.02):
                sim_ns = int((1000.0 + time.monotonic() - t0) * 1e9)
                clock_pub.publish(Clock(clock=conv.ns_to_stamp(sim_ns)))
                pub.publish(conv.command_to_msg(0.4, 0.2,
                                                stamp_ns=sim_ns + int(offset['s'] * 1e9)))
        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        try:
            assert probe.wait_for(lambda: rig.diag('last_reason') == 'ok', 30.0), node.output
            offset['s'] = -10.0
            assert probe.wait_for(lambda: rig.diag('last_reason') == 'stale_stamp'
                                  and int(rig.diag('stale_commands') or 0) > 0, 30.0), \
                node.output
            offset['s'] = 10.0
            assert probe.wait_for(lambda: rig.diag('last_reason') == 'future_stamp'
                                  and int(rig.diag('future_commands') or 0) > 0, 30.0), \
                node.output
            assert rig.diag('bytes_written') == '0'
        finally:
            stop.set()
            thread.join(timeout=2.0)
            rig.close()

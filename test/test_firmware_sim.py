"""Firmware in the loop: the real serial_bridge node drives the Nano firmware running in simavr.

firmware/sim/monet_sim.c runs build output monet_nano.elf with its UART on a pty and reports, in
simulated time, every frame on the wire and every OCR1A/OCR1B value (and the pin pulses they
give). All timing assertions are on those simulated-time stamps, never on wall-clock durations.
"""
import os
import signal
import threading

from diagnostic_msgs.msg import DiagnosticArray
import firmware_harness as fh
from geometry_msgs.msg import TwistStamped
import pytest
from ros_harness import diagnostic_value, NodeProcess, Probe
from std_msgs.msg import Bool
from test_node_serial_bridge import FAST, STEADY_TELEOP

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.vehicle import protocol as p

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

NEUTRAL = (1500, 1500)


@pytest.fixture(scope='module')
def sim_build(tmp_path_factory):
    fh.require_tools()
    out = tmp_path_factory.mktemp('fitl')
    elf, _, _ = fh.build_firmware(out / 'obj')
    return fh.build_sim(out), elf


class Streamer:
    """Publishes one command at 50 Hz, stamped ``stamp_offset_s`` from now (0: fresh)."""

    def __init__(self, probe, topic='/monet/command'):
        self._probe = probe
        self._pub = probe.publisher(TwistStamped, topic, qos.COMMAND)
        self.value = None
        self.stamp_offset_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.02):
            if self.value is not None:
                stamp = (self._probe.node.get_clock().now().nanoseconds
                         + int(self.stamp_offset_s * 1e9))
                self._pub.publish(conv.command_to_msg(*self.value, stamp_ns=stamp))

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)


def _frames(event):
    return p.FrameDecoder().feed(bytes.fromhex(event[2][0])) if event[2] else []


def _us(steering, throttle):
    return p.command_to_us(round(steering * 1000)), p.command_to_us(round(throttle * 1000))


def _pwm(e):
    return int(e[2][0]), int(e[2][1])


def test_bridge_drives_the_emulated_nano(sim_build, tmp_path):
    """Commands -> documented pulse widths; a stall -> neutral within 250 ms (simulated);
    unplug/replug -> HELLO and re-arming before anything non-neutral; RC override wins, and
    handing back leaves the car disarmed until /vehicle/arm."""
    sim_exe, elf = sim_build
    link = tmp_path / 'ttyNANO'
    with fh.SimBoard(sim_exe, elf, link) as board, Probe('fitl_probe') as probe, \
            NodeProcess('serial_bridge', params={'port': str(link), 'arm_on_start': True,
                                                 'require_pty': True, **FAST}) as node:
        model = Streamer(probe)
        arm = probe.publisher(Bool, '/vehicle/arm', qos.COMMAND)
        try:
            # Timer1 as the firmware sets it: fast PWM mode 14, prescaler 8, TOP 39999 (50 Hz),
            # OC1A/OC1B non-inverting, D9 and D10 outputs.
            timer = board.wait_event(lambda e: e[0] == 'TIMER1' and e[2][2] == '39999', 20.0)
            assert timer is not None, board.output()
            tccr1a, tccr1b, _, ddrb = map(int, timer[2])
            assert tccr1a == 0b10100010 and tccr1b == 0b00011010 and ddrb & 0b110 == 0b110

            # Commands map to the documented pulse widths (OCR1A/OCR1B, in microseconds).
            for value in ((0.5, -0.25), (-1.0, 1.0), (1.0, -1.0), (0.003, -0.003)):
                model.value = value
                want = _us(*value)
                hit = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == want, 30.0)
                assert hit is not None, (value, board.output(), node.output)

            # Stall: the bridge process stops dead (SIGSTOP), the port stays open.
            model.value = (0.5, 0.5)
            assert board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == (1750, 1750), 20.0)
            mark = len(board.snapshot())
            os.killpg(node.proc.pid, signal.SIGSTOP)
            try:
                neutral = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == NEUTRAL,
                                           30.0, start=mark)
            finally:
                os.killpg(node.proc.pid, signal.SIGCONT)
            assert neutral is not None, board.output()
            events = board.snapshot()
            last_rx = max(e[1] for e in events if e[0] == 'RX' and e[1] < neutral[1])
            stall_ms = (neutral[1] - last_rx) / 1000
            print(f'\nFITL stall: last host frame at {last_rx} us, neutral at {neutral[1]} us: '
                  f'{stall_ms:.3f} ms (simulated)')
            # 250 ms on the board's clock from the moment its main loop took the frame in;
            # measured from the moment the harness put the frame's last byte into the emulated
            # UART. That adds simavr's receive latency (about 0.5 ms), the whole-millisecond
            # tick, and the loop's own delay when it was writing a HELLO/STATUS frame at that
            # moment (at most one 65-byte frame at 115200 baud: 5.6 ms). Measured here 250.3 to
            # 252.3 ms; never earlier than 249 ms.
            assert 249.0 <= stall_ms <= 256.0, stall_ms
            # A gap is a new board session: the bridge re-arms echoing its HELLO, then drives.
            back = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == (1750, 1750), 30.0,
                                    start=mark)
            assert back is not None, (board.output(), node.output)
            seg = [e for e in board.snapshot() if neutral[1] <= e[1] <= back[1]]
            hellos = [f.message for e in seg if e[0] == 'TX' for f in _frames(e)
                      if f.type is p.FrameType.HELLO]
            arms = [f.message for e in seg if e[0] == 'RX' for f in _frames(e)
                    if f.type is p.FrameType.ARM]
            assert hellos and arms and arms[-1].session == hellos[-1].session

            # Unplug (the board runs on, on battery) and replug.
            mark = len(board.snapshot())
            board.command('unplug')
            assert board.wait_event(lambda e: e[0] == 'UNPLUG', 30.0, start=mark) is not None
            # Unplugged, the board runs on (on battery) until its watchdog goes neutral.
            mark = len(board.snapshot())
            assert board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == NEUTRAL, 30.0,
                                    start=mark) is not None
            mark = len(board.snapshot())
            board.command('replug')
            model.value = (-0.5, 0.25)
            want = _us(-0.5, 0.25)
            drive = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == want, 60.0,
                                     start=mark)
            assert drive is not None, (board.output(), node.output)
            seq = [e for e in board.snapshot()[mark:] if e[1] <= drive[1]]
            kinds = [e[0] for e in seq]
            assert kinds.index('PLUG') < kinds.index('OPEN') < kinds.index('RESET')
            reset = kinds.index('RESET')
            after = seq[reset:]
            # Nothing drives away from neutral between the plug and the drive, except the drive
            # itself: each channel is neutral, or 0 (Timer1 in its reset state: no pulse at all)
            # while the reset firmware sets up.
            assert all(e is drive or all(us in (1500, 0) for us in _pwm(e))
                       for e in seq if e[0] == 'PWM'), \
                [(e[0], e[1], e[2][:2]) for e in seq if e[0] in ('PWM', 'PLUG', 'OPEN', 'RESET')]
            tx = [(e[1], f) for e in after if e[0] == 'TX' for f in _frames(e)]
            rx = [(e[1], f) for e in after if e[0] == 'RX' for f in _frames(e)]
            assert tx[0][1].type is p.FrameType.HELLO
            hello_t, hello = tx[0][0], tx[0][1].message
            assert hello.reset_cause is p.ResetCause.EXTERNAL
            assert rx and rx[0][0] > hello_t
            arm_i = next(i for i, (_, f) in enumerate(rx) if f.type is p.FrameType.ARM)
            # The first ARM echoes the session of the newest HELLO before it: on a loaded host
            # the board may start another session (a gap while it waited) before the bridge
            # answers, and an ARM of the older session would be refused.
            latest = [f.message for t, f in tx
                      if f.type is p.FrameType.HELLO and t < rx[arm_i][0]][-1]
            assert rx[arm_i][1].message.session == latest.session
            assert len(rx) - arm_i > hello.arm_frames
            t0 = seq[kinds.index('OPEN')][1]
            trail = [f'{(t - t0) / 1000:.1f} ms {f.type.name}' for t, f in
                     sorted([(t, f) for t, f in tx[:2]] + rx[:arm_i + hello.arm_frames + 2],
                            key=lambda x: x[0])]
            print(f'FITL replug (from the host opening the port): reset at '
                  f'{(seq[reset][1] - t0) / 1000:.1f} ms, ' + ', '.join(trail)
                  + f', first non-neutral PWM at {(drive[1] - t0) / 1000:.1f} ms')

            # The RC receiver (pin-change interrupts) with the mode switch on wins.
            board.command('rc 1200 1700 2000')
            assert board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == (1200, 1700),
                                    30.0) is not None, board.output()
            # Handing back never resumes autonomy: the board is DISARMED (neutral) and the
            # bridge does not re-arm it until /vehicle/arm says so.
            mark = len(board.snapshot())
            board.command('rc 1200 1700 1000')
            assert board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == NEUTRAL, 30.0,
                                    start=mark) is not None, board.output()
            assert board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == want, 3.0,
                                    start=mark) is None, 'autonomy resumed after hand-back'
            # Arm again, resending until it drives: a message sent before DDS matched the
            # bridge's subscription would be lost, not late.
            mark = len(board.snapshot())
            driving = None
            for _ in range(60):
                arm.publish(Bool(data=True))
                driving = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == want, 0.5,
                                           start=mark)
                if driving is not None:
                    break
            assert driving is not None, (board.output(), node.output)
            assert node.alive()
        finally:
            model.close()


# ---------------------------------------------------------------- issue 20: arming rules

BOARD_B = 0xB0B0B0B0


class Diag:
    """The serial_bridge's /diagnostics values, as the probe last received them."""

    def __init__(self, probe):
        self._probe = probe
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)

    def __call__(self, key):
        return diagnostic_value(self._probe, 'serial_bridge', key)

    def count(self, key):
        return int(self(key) or 0)


def _host_frames(board, start=0):
    """(t_us, Frame) of every frame the host sent the board, from event ``start`` on."""
    return [(e[1], f) for e in board.snapshot()[start:] if e[0] == 'RX' for f in _frames(e)]


def _driving(board, start=0):
    """ARM frames and non-neutral COMMAND frames the board was sent from event ``start`` on."""
    return [f for _, f in _host_frames(board, start)
            if f.type is p.FrameType.ARM
            or (f.type is p.FrameType.COMMAND and (f.message.steering, f.message.throttle)
                != (0, 0))]


def _pwms(board, start=0):
    return {_pwm(e) for e in board.snapshot()[start:] if e[0] == 'PWM'}


def _arm_until(arm, board, want, start):
    for _ in range(60):
        arm.publish(Bool(data=True))
        hit = board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == want, 0.5, start=start)
        if hit is not None:
            return hit
    return None


def with_board_id(elf, board_id, out_dir):
    """A copy of ``elf`` whose EEPROM holds ``board_id`` in bytes 0-3, as a programmed board's
    would (monet_nano.ino reads it at boot; simavr loads the .eeprom section)."""
    data = out_dir / 'board_id.eep.bin'
    data.write_bytes(board_id.to_bytes(4, 'little'))
    out = out_dir / f'monet_nano_{board_id:08x}.elf'
    fh.run(['avr-objcopy', '--add-section', f'.eeprom={data}', '--set-section-flags',
            '.eeprom=contents,alloc,load,data', '--change-section-address', '.eeprom=0x810000',
            str(elf), str(out)])
    return out


def test_bytes_written_before_the_port_closed_reach_the_board(sim_build, tmp_path):
    """A host that opens the port, writes a DISARM and closes it while the emulator is not
    scheduled: the board still receives the frame (a UART receives every byte sent). Before,
    monet_sim saw the hang-up first and dropped the pending bytes, as the virtual Arduino did
    when a loaded CI run starved it (the bridge's last DISARM lost, the board FAILSAFE)."""
    sim_exe, elf = sim_build
    link = tmp_path / 'ttyNANO'
    frame = p.encode_frame(p.Disarm(), 7)
    with fh.SimBoard(sim_exe, elf, link) as board:
        # Stopped, it cannot poll between the open, the write and the close: it finds the
        # hang-up and the bytes together when it runs again.
        os.kill(board.proc.pid, signal.SIGSTOP)
        try:
            fd = os.open(str(link), os.O_RDWR | os.O_NOCTTY)
            try:
                assert os.write(fd, frame) == len(frame)
            finally:
                os.close(fd)
        finally:
            os.kill(board.proc.pid, signal.SIGCONT)
        received = board.wait_event(lambda e: e[0] == 'RX' and any(
            f.type is p.FrameType.DISARM for f in _frames(e)), 30.0)
        assert received is not None, board.output()
        assert board.wait_event(lambda e: e[0] == 'OPEN', 1.0) is not None, board.output()
        assert board.wait_event(lambda e: e[0] == 'CLOSE', 30.0) is not None, board.output()


def test_teleop_does_not_arm_the_emulated_nano(sim_build, tmp_path):
    """Issue 20, item 3 on the firmware: fresh /teleop/command without /vehicle/arm drove the
    Nano at 1750/1950 us. Now no ARM and no command leave the host; armed, teleop drives; stamped
    10 s old it drives neutral."""
    sim_exe, elf = sim_build
    link = tmp_path / 'ttyNANO'
    with fh.SimBoard(sim_exe, elf, link) as board, Probe('fitl_teleop') as probe, \
            NodeProcess('serial_bridge', params={'port': str(link), 'require_pty': True,
                                                 **FAST, **STEADY_TELEOP}) as node:
        diag = Diag(probe)
        human = Streamer(probe, '/teleop/command')
        arm = probe.publisher(Bool, '/vehicle/arm', qos.COMMAND)
        try:
            human.value = (0.5, 0.9)
            # Witness: the teleop stream reaches the bridge, the board hears the bridge.
            assert probe.wait_for(lambda: diag.count('overrides_in') >= 50, 60.0), node.output
            assert probe.wait_for(lambda: len(_host_frames(board)) >= 50, 60.0), \
                (board.output(), node.output)
            assert _driving(board) == [], board.output()
            assert _pwms(board) <= {NEUTRAL, (0, 0), (1500, 0), (0, 1500)}, board.output()
            assert diag.count('neutral_not_armed') > 0

            mark = len(board.snapshot())
            assert _arm_until(arm, board, (1750, 1950), mark) is not None, \
                (board.output(), node.output)
            human.stamp_offset_s = -10.0
            mark = len(board.snapshot())
            assert board.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == NEUTRAL, 30.0,
                                    start=mark) is not None, board.output()
            stale = diag.count('stale_overrides')
            assert probe.wait_for(lambda: diag.count('stale_overrides') >= stale + 25, 30.0)
            assert diag.count('neutral_override_stale_stamp') > 0
        finally:
            human.close()


def test_another_board_on_the_port_is_not_armed_on_the_firmware(sim_build, tmp_path):
    """Issue 20, item 4 on the firmware: Nano A (erased EEPROM: id 'MONE') ends, Nano B (EEPROM
    id 0xB0B0B0B0) comes up on the same port path; the bridge armed B and drove it at 1650/1800
    us. Now B is sent only DISARM and heartbeats until a /vehicle/arm after it appeared."""
    sim_exe, elf = sim_build
    elf_b = with_board_id(elf, BOARD_B, tmp_path)
    link = tmp_path / 'ttyNANO'
    with Probe('fitl_board') as probe, NodeProcess('serial_bridge', params={
            'port': str(link), 'arm_on_start': True, 'require_pty': True, **FAST}) as node:
        diag = Diag(probe)
        model = Streamer(probe)
        arm = probe.publisher(Bool, '/vehicle/arm', qos.COMMAND)
        try:
            model.value = (0.3, 0.6)
            with fh.SimBoard(sim_exe, elf, link) as board_a:
                assert board_a.wait_event(lambda e: e[0] == 'PWM' and _pwm(e) == (1650, 1800),
                                          60.0) is not None, (board_a.output(), node.output)
            # A has quit (its link is gone); B comes up on the same path.
            with fh.SimBoard(sim_exe, elf_b, link) as board_b:
                hello = board_b.wait_event(lambda e: e[0] == 'TX' and any(
                    f.type is p.FrameType.HELLO for f in _frames(e)), 60.0)
                assert hello is not None, (board_b.output(), node.output)
                assert [f.message.board_id for f in _frames(hello)
                        if f.type is p.FrameType.HELLO] == [BOARD_B]
                # Witness: B has heard the bridge for a while.
                assert probe.wait_for(lambda: len(_host_frames(board_b)) >= 50, 60.0), \
                    (board_b.output(), node.output)
                assert _driving(board_b) == [], board_b.output()
                assert _pwms(board_b) <= {NEUTRAL, (0, 0), (1500, 0), (0, 1500)}
                assert probe.wait_for(lambda: diag.count('neutral_board_mismatch') > 0
                                      and diag('foreign_board_id') == f'0x{BOARD_B:08x}'
                                      and diag('pinned_board_id') == '0x4d4f4e45', 20.0)
                mark = len(board_b.snapshot())
                assert _arm_until(arm, board_b, (1650, 1800), mark) is not None, \
                    (board_b.output(), node.output)
                assert probe.wait_for(lambda: diag('pinned_board_id') == f'0x{BOARD_B:08x}',
                                      20.0)
        finally:
            model.close()

"""The virtual Arduino: the firmware model on a fake clock, then the real thing over a pty."""
import os
import threading
import time

import pytest
import serial

from monet_ros.vehicle import protocol as p
from monet_ros.vehicle.protocol import Mode, ResetCause
from monet_ros.vehicle.virtual_arduino import FirmwareModel, VirtualArduino, VirtualArduinoConfig


class FakeClock:
    """Time that moves only when told to."""

    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


class Host:
    """Drives a FirmwareModel as a host would: numbered frames in, decoded frames out."""

    def __init__(self, cfg=None):
        self.clock = FakeClock()
        self.board = FirmwareModel(cfg or VirtualArduinoConfig(), clock=self.clock)
        self.decoder = p.FrameDecoder(accept=p.BOARD_TO_HOST)
        self.seq = 0
        self.rx = []

    def advance(self, dt, step=0.005):
        """Move time forward, stepping the firmware as its loop would."""
        end = self.clock.t + dt
        while self.clock.t < end - 1e-9:
            self.clock.t = min(end, self.clock.t + step)
            self.rx += self.decoder.feed(self.board.step())

    def send(self, message, seq=None):
        self.board.receive(p.encode_frame(message, self.seq if seq is None else seq))
        if seq is None:
            self.seq = (self.seq + 1) % 65536
        self.rx += self.decoder.feed(self.board.step())

    def boot(self):
        self.advance(0.06)
        assert [f.type for f in self.rx][:1] == [p.FrameType.HELLO]

    def session(self):
        """The session number of the board's last HELLO."""
        return [f.message for f in self.rx if f.type is p.FrameType.HELLO][-1].session

    def arm_msg(self):
        """ARM echoing the board's session, as the bridge sends it."""
        return p.Arm(session=self.session())

    def arm(self):
        self.send(self.arm_msg())
        for _ in range(self.board.cfg.arm_frames):
            self.send(p.Heartbeat())
        assert self.board.mode is Mode.ARMED


def test_hello_after_boot_delay_then_periodic_status():
    """Nothing during the bootloader, then HELLO (with the config), then STATUS at 20 Hz."""
    h = Host()
    h.advance(0.04)
    assert h.rx == []
    h.advance(0.02)
    hello = h.rx[0].message
    assert isinstance(hello, p.Hello)
    assert (hello.protocol_version, hello.watchdog_ms, hello.arm_frames) == (1, 250, 5)
    assert hello.reset_cause is ResetCause.POWER_ON
    h.rx.clear()
    h.advance(1.0)
    statuses = [f.message for f in h.rx if f.type is p.FrameType.STATUS]
    assert len(statuses) == 20
    assert all(s.mode is Mode.DISARMED and (s.steering_us, s.throttle_us) == (1500, 1500)
               for s in statuses)
    seqs = [f.seq for f in h.rx]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_input_during_bootloader_is_ignored():
    """Frames sent before HELLO never reach the firmware."""
    h = Host()
    h.send(p.Arm(session=h.board.session))
    h.advance(0.06)
    assert h.board.counters['frames_ok'] == 0 and not h.board.arming


def test_arming_needs_n_consecutive_valid_frames_after_arm():
    """ARM + (N-1) frames is not enough; N is; commands before that do not move anything."""
    h = Host()
    h.boot()
    h.send(h.arm_msg())
    for _ in range(4):
        h.send(p.Command(800, 800))
        assert h.board.mode is Mode.DISARMED
        assert h.board.output_us == (1500, 1500)
    h.send(p.Heartbeat())
    assert h.board.mode is Mode.ARMED
    # The commands sent while arming are forgotten: only commands received armed count.
    assert h.board.output_us == (1500, 1500)
    h.send(p.Command(500, -250))
    assert h.board.output_us == (1750, 1375)


def test_corrupt_or_repeated_frame_restarts_arming():
    """A CRC error or a repeated sequence number during arming starts the count again."""
    h = Host()
    h.boot()
    h.send(h.arm_msg())
    for _ in range(3):
        h.send(p.Heartbeat())
    bad = bytearray(p.encode_frame(p.Heartbeat(), h.seq))
    bad[2] ^= 0x01
    h.board.receive(bytes(bad))
    assert h.board.counters['err_crc'] == 1 and not h.board.arming
    for _ in range(5):
        h.send(p.Heartbeat())
    assert h.board.mode is Mode.DISARMED  # no ARM since the error
    h.send(h.arm_msg())
    for _ in range(2):
        h.send(p.Heartbeat())
    h.send(p.Heartbeat(), seq=h.seq - 1)  # repeat
    assert h.board.counters['err_seq'] == 1 and not h.board.arming
    h.arm()


def test_watchdog_goes_neutral_and_failsafe_needs_rearming():
    """250 ms without a valid frame: FAILSAFE, 1500 us, and commands alone do not re-arm."""
    h = Host()
    h.boot()
    h.arm()
    h.send(p.Command(1000, 1000))
    assert h.board.output_us == (2000, 2000)
    h.advance(0.24)
    assert h.board.mode is Mode.ARMED and h.board.output_us == (2000, 2000)
    h.advance(0.02)
    assert h.board.mode is Mode.FAILSAFE
    assert h.board.output_us == (1500, 1500)
    assert h.board.counters['watchdog_trips'] == 1
    for _ in range(10):
        h.send(p.Command(1000, 1000))
    assert h.board.mode is Mode.FAILSAFE and h.board.output_us == (1500, 1500)
    h.arm()
    h.send(p.Command(-1000, 0))
    assert h.board.output_us == (1000, 1500)


def test_heartbeats_alone_do_not_hold_a_command():
    """Armed and fed by heartbeats, the last COMMAND expires after the watchdog time."""
    h = Host()
    h.boot()
    h.arm()
    h.send(p.Command(400, 400))
    for _ in range(14):
        h.advance(0.02)
        h.send(p.Heartbeat())
    assert h.board.mode is Mode.ARMED
    assert h.board.output_us == (1500, 1500)


def test_rc_override_wins_and_hands_back_disarmed():
    """Override switch on: the RC pulses are output whatever the host sends; off: DISARMED."""
    h = Host()
    h.boot()
    h.arm()
    h.send(p.Command(1000, 1000))
    h.board.set_rc(steering_us=1200, throttle_us=1650, override=True)
    h.advance(0.01)
    assert h.board.mode is Mode.RC_OVERRIDE
    for _ in range(5):
        h.send(p.Command(-1000, -1000))
        h.send(h.arm_msg())
    assert h.board.output_us == (1200, 1650)
    h.board.set_rc(steering_us=2050, throttle_us=0)  # a lost channel: no signal, no override
    h.advance(0.01)
    assert h.board.mode is Mode.DISARMED and h.board.output_us == (1500, 1500)
    h.board.set_rc(steering_us=2050, throttle_us=950)
    h.advance(0.01)
    assert h.board.mode is Mode.RC_OVERRIDE and h.board.output_us == (2000, 1000)
    statuses = [f.message for f in h.rx if f.type is p.FrameType.STATUS]
    h.advance(0.06)
    last = [f.message for f in h.rx if f.type is p.FrameType.STATUS][-1]
    assert len(statuses) >= 1
    assert (last.mode, last.rc_steering_us, last.rc_throttle_us) == (Mode.RC_OVERRIDE, 2050, 950)
    h.board.set_rc(override=False)
    h.advance(0.01)
    assert h.board.mode is Mode.DISARMED


def test_disarm_and_reversed_channels():
    """DISARM goes neutral at once; reversed channels flip the pulse around 1500 us."""
    cfg = VirtualArduinoConfig(steering_reversed=True)
    h = Host(cfg)
    h.boot()
    assert h.rx[0].message.flags == p.FLAG_STEERING_REVERSED
    h.arm()
    h.send(p.Command(1000, 1000))
    assert h.board.output_us == (1000, 2000)
    h.send(p.Disarm())
    assert h.board.mode is Mode.DISARMED and h.board.output_us == (1500, 1500)


def test_reset_loses_everything_and_says_hello_again():
    """A reset while armed: neutral at once, DISARMED, a new HELLO with the cause."""
    h = Host()
    h.boot()
    h.arm()
    h.send(p.Command(1000, 1000))
    h.board.reset(ResetCause.BROWN_OUT)
    h.rx.clear()
    h.advance(0.001)
    assert h.board.output_us == (1500, 1500) and h.board.mode is Mode.DISARMED
    h.advance(0.06)
    assert h.rx[0].message.reset_cause is ResetCause.BROWN_OUT
    assert h.board.hellos_sent == 2


def test_sequence_restarts_after_a_watchdog_gap():
    """A host that restarts its numbering after a gap is heard again (no lock-out)."""
    h = Host()
    h.boot()
    h.seq = 40000
    h.arm()
    h.advance(0.3)
    h.seq = 0
    h.arm()
    assert h.board.counters['err_seq'] == 0


def test_recorded_session_cannot_re_arm_after_a_gap_or_a_reset():
    """Frames recorded in one board session (ARM with its number) arm nothing in the next."""
    h = Host(VirtualArduinoConfig(first_session=0xFFFF))
    h.boot()
    assert h.session() == 0xFFFF
    recording = [h.arm_msg()] + [p.Heartbeat()] * 5 + [p.Command(1000, 1000)]
    for m in recording:
        h.send(m)
    assert h.board.output_us == (2000, 2000)
    # A gap: FAILSAFE, and a new HELLO with the next session number (wrapping to 0).
    h.rx.clear()
    h.advance(0.26)
    assert h.board.mode is Mode.FAILSAFE
    assert p.FrameType.HELLO in [f.type for f in h.rx] and h.session() == 0
    errors = h.board.counters['err_value']
    for _ in range(3):  # the recording, replayed with its own fresh sequence numbers
        for m in recording:
            h.send(m)
    assert h.board.mode is Mode.FAILSAFE and h.board.output_us == (1500, 1500)
    assert h.board.counters['err_value'] == errors + 3
    # After a reset, likewise; a host that echoes the new number arms at once.
    h.board.reset(ResetCause.EXTERNAL)
    h.advance(0.06)
    assert h.session() == 1
    for m in recording:
        h.send(m)
    assert h.board.mode is Mode.DISARMED and h.board.output_us == (1500, 1500)
    h.arm()
    h.send(p.Command(-1000, 0))
    assert h.board.output_us == (1000, 1500)


def test_watchdog_trips_at_exactly_watchdog_ms():
    """No valid frame for 250 ms: neutral at 250 ms, not one tick later."""
    h = Host()
    h.boot()
    h.arm()
    h.send(p.Command(500, 500))
    h.advance(0.249, step=0.001)
    assert h.board.output_us == (1750, 1750)
    h.advance(0.001, step=0.001)
    assert h.board.mode is Mode.FAILSAFE and h.board.output_us == (1500, 1500)


def test_config_validation():
    """Nonsense firmware settings are refused with the setting's name."""
    with pytest.raises(ValueError, match='arm_frames'):
        VirtualArduinoConfig(arm_frames=0)
    with pytest.raises(ValueError, match='firmware_version'):
        VirtualArduinoConfig(firmware_version=(1, 2))


# ---------------------------------------------------------------- over the pty

def _read_frames(ser, decoder, until, timeout=1.0):
    deadline = time.monotonic() + timeout
    got = []
    while time.monotonic() < deadline:
        got += decoder.feed(ser.read(ser.in_waiting or 1))
        if until(got):
            break
    return got


@pytest.fixture
def board():
    va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.02))
    va.start()
    try:
        yield va
    finally:
        va.stop()


def test_pty_hello_on_open_commands_and_clean_stop():
    """Opening the port resets the board (DTR) and HELLO comes; commands move the outputs."""
    va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.02))
    with va:
        port = va.port
        assert os.path.islink(port) and os.path.realpath(port) == va.pts_path
        with serial.Serial(port, 115200, timeout=0.02, exclusive=True) as ser:
            dec = p.FrameDecoder(accept=p.BOARD_TO_HOST)
            got = _read_frames(ser, dec, lambda fs: any(f.type is p.FrameType.HELLO for f in fs))
            hello = [f for f in got if f.type is p.FrameType.HELLO][0].message
            assert hello.reset_cause is ResetCause.EXTERNAL
            frames = [p.Arm(session=hello.session)] + [p.Heartbeat()] * 5 + [p.Command(-500, 250)]
            ser.write(b''.join(p.encode_frame(m, i) for i, m in enumerate(frames)))
            assert va.wait_for(lambda b: b.output_us == (1250, 1625), 1.0)
            assert va.mode is Mode.ARMED
        assert va.host_opens == 1
        thread = va._thread
    assert not thread.is_alive()
    assert not os.path.lexists(port)


def test_pty_watchdog_when_host_goes_quiet(board):
    """The host stops writing: within 250 ms (+ one loop) the pulses are back at 1500 us."""
    with serial.Serial(board.port, 115200, timeout=0.02) as ser:
        got = _read_frames(ser, p.FrameDecoder(),
                           lambda fs: any(f.type is p.FrameType.HELLO for f in fs))
        hello = [f for f in got if f.type is p.FrameType.HELLO][0].message
        frames = [p.Arm(session=hello.session)] + [p.Heartbeat()] * 5 + [p.Command(1000, 1000)]
        ser.write(b''.join(p.encode_frame(m, i) for i, m in enumerate(frames)))
        assert board.wait_for(lambda b: b.output_us == (2000, 2000), 1.0)
        t0 = time.monotonic()
        assert board.wait_for(lambda b: b.mode is Mode.FAILSAFE, 1.0)
        assert time.monotonic() - t0 >= 0.2
        assert board.output_us == (1500, 1500)


def test_pty_unplug_and_replug(board):
    """Unplug: the host's port fails and the path vanishes; replug: same path, new HELLO."""
    ser = serial.Serial(board.port, 115200, timeout=0.02)
    try:
        _read_frames(ser, p.FrameDecoder(), lambda fs: bool(fs))
        board.unplug()
        assert not os.path.lexists(board.port)
        # What a real unplug gives pyserial: SerialException from read, OSError from ioctl.
        with pytest.raises((serial.SerialException, OSError)):
            for _ in range(50):
                ser.read(ser.in_waiting or 1)
    finally:
        ser.close()
    board.replug()
    with serial.Serial(board.port, 115200, timeout=0.02) as ser:
        got = _read_frames(ser, p.FrameDecoder(),
                           lambda fs: any(f.type is p.FrameType.HELLO for f in fs))
        assert any(f.type is p.FrameType.HELLO for f in got)
    assert board.host_opens == 2


class _GatedPoller:
    """The board thread's poller, held before its next poll while ``gate`` is clear."""

    def __init__(self, real):
        self._real = real
        self.gate = threading.Event()
        self.gate.set()
        self.parked = threading.Event()

    def poll(self, timeout_ms):
        if not self.gate.is_set():
            self.parked.set()
            self.gate.wait()
        return self._real.poll(timeout_ms)

    def register(self, *args):
        return self._real.register(*args)

    def unregister(self, *args):
        return self._real.unregister(*args)


def test_pty_bytes_written_before_the_host_closed_are_received(board):
    """The host writes a DISARM and closes the port while the board's thread is not polling:
    the board still receives it (a UART receives every byte sent). The thread read the
    hang-up first and dropped the bytes, so a loaded CI run lost a stopping bridge's last
    DISARM and the board went FAILSAFE (test_supervisor_death)."""
    ser = serial.Serial(board.port, 115200, timeout=0.02)
    gated = _GatedPoller(board._poller)
    try:
        got = _read_frames(ser, p.FrameDecoder(),
                           lambda fs: any(f.type is p.FrameType.HELLO for f in fs))
        assert any(f.type is p.FrameType.HELLO for f in got)
        board._poller = gated
        gated.gate.clear()
        assert gated.parked.wait(2.0)
        ser.write(p.encode_frame(p.Disarm(), 1))
        ser.flush()
    finally:
        ser.close()
        gated.gate.set()
    assert board.wait_for(lambda b: any(f.type is p.FrameType.DISARM
                                        for _, _, f in b.received()), 2.0), board.received()
    assert board.wait_for(lambda b: not b.host_open, 2.0)

"""The serial bridge's logic on a fake clock and link, then end to end over a pty."""
import math
import os
import threading
import time
import tty

import pytest

from monet_ros.vehicle import protocol as p
from monet_ros.vehicle.bridge_core import BridgeConfig, BridgeCore, classify_values
from monet_ros.vehicle.link import LinkConfig, LinkState, PortBusyError, PortOpenError, SerialLink
from monet_ros.vehicle.protocol import Mode, ResetCause
from monet_ros.vehicle.virtual_arduino import VirtualArduino, VirtualArduinoConfig


class FakeClock:
    """Time that moves only when told to."""

    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t


class FakeLink:
    """Records what the bridge sends; the test plays the board through ``board_*``."""

    def __init__(self):
        self.ready = False
        self.sent = []
        self.counters = {'bytes_tx': 0}
        self.on_frame = None
        self.on_state = None
        self._seq = 0

    def send(self, message):
        if not self.ready:
            return False
        self.sent.append(message)
        self.counters['bytes_tx'] += len(p.encode_frame(message, 0))
        return True

    def _frame(self, message):
        self._seq += 1
        self.on_frame(p.Frame(seq=self._seq, message=message))

    def board_hello(self, flags=0, session=0x0777, board_id=7):
        self._frame(p.Hello(protocol_version=1, fw_major=0, fw_minor=1, fw_patch=0,
                            board_id=board_id, reset_cause=ResetCause.EXTERNAL, watchdog_ms=250,
                            arm_frames=5, flags=flags, session=session))
        self.ready = True
        self.on_state(LinkState.READY)

    def board_status(self, mode, rc=(0, 0)):
        self._frame(p.Status(mode=mode, arm_progress=0, steering_us=1500, throttle_us=1500,
                             rc_steering_us=rc[0], rc_throttle_us=rc[1], last_host_seq=0,
                             frames_ok=0, err_cobs=0, err_length=0, err_crc=0, err_type=0,
                             err_value=0, err_seq=0, watchdog_trips=0, uptime_ms=0))

    def unplug(self):
        self.ready = False
        self.on_state(LinkState.CONNECTING)


def make_core(**cfg):
    clock = FakeClock()
    link = FakeLink()
    core = BridgeCore(BridgeConfig(**cfg), link=link, clock=clock)
    return core, link, clock


def armed_core(**cfg):
    core, link, clock = make_core(**cfg)
    core.arm()
    link.board_hello()
    link.board_status(Mode.ARMED)
    return core, link, clock


def run_for(core, clock, seconds, step=0.001, each=None):
    """Advance the fake clock in ``step`` increments, polling; return the decisions made."""
    decisions = []
    n = int(round(seconds / step))
    for _ in range(n):
        if each is not None:
            each(clock.t)
        d = core.poll()
        if d is not None:
            decisions.append(d)
        clock.t += step
    return decisions


# ---------------------------------------------------------------- rate and staleness

@pytest.mark.parametrize('step', [0.001, 0.007, 0.0005])
def test_fixed_rate_even_when_the_command_does_not_change(step):
    """50 frames per second whatever the polling interval, with one unchanging command."""
    core, link, clock = armed_core()

    def each(t):
        core.set_command(0.3, 0.1)
        link.board_status(Mode.ARMED)  # the board keeps reporting, as it does at 20 Hz
    decisions = run_for(core, clock, 2.0, step=step, each=each)
    assert abs(len(decisions) - 100) <= 1
    assert len(link.sent) == len(decisions)
    gaps = [b.t - a.t for a, b in zip(decisions, decisions[1:])]
    assert max(gaps) < 0.02 + step + 1e-9
    assert all(isinstance(m, p.Command) and m == p.Command(300, 100) for m in link.sent)


def test_command_stall_goes_neutral_after_200_ms():
    """One command, then silence: model values until 200 ms, neutral from then on."""
    core, link, clock = armed_core()
    core.set_command(0.5, 0.5)
    t_cmd = clock.t
    decisions = run_for(core, clock, 0.5)
    for d, m in zip(decisions, link.sent):
        age = d.t - t_cmd
        if age <= 0.2 - 1e-9:
            assert (m, d.reason) == (p.Command(500, 500), 'ok')
        elif age > 0.2 + 1e-9:
            assert (m, d.reason) == (p.NEUTRAL_COMMAND, 'stale')
    assert core.reasons['stale'] >= 14


def test_send_now_writes_a_new_command_at_once_and_the_ticks_go_on():
    """send_now sends the model's command through the tick's checks; the schedule is unchanged.

    Tagged commands come back in the Decision; anything but a model COMMAND (not armed, a
    stale or bad command, a board not ARMED, an override) sends nothing from send_now.
    """
    core, link, clock = armed_core()
    run_for(core, clock, 0.09)           # the schedule is running: 5 ticks, the next at 0.1 s
    ticks, sent, due = core.counters['ticks'], len(link.sent), core.next_due()
    assert clock.t < due - 0.005
    clock.t = due - 0.005                # between two ticks
    core.set_command(0.4, -0.2, stamp_age_s=0.01, tag=123)
    d = core.send_now()
    assert (d.sent, d.immediate, d.tag, d.source, d.reason) == (True, True, 123, 'model', 'ok')
    assert link.sent[-1] == p.Command(400, -200) and len(link.sent) == sent + 1
    assert core.counters['ticks'] == ticks and core.counters['immediate_frames'] == 1
    # The fixed-rate ticks carry on, on their schedule, with the same command and its tag.
    assert core.next_due() == due
    decisions = run_for(core, clock, 0.1)
    assert len(decisions) == 5 and core.counters['ticks'] == ticks + 5
    assert abs(decisions[0].t - due) < 0.0011
    assert all(d.tag == 123 and not d.immediate for d in decisions)
    # Nothing but a model COMMAND goes out at once.
    for bad in ((math.nan, 0.0, {}), (1.5, 0.0, {}), (0.1, 0.1, {'stamp_age_s': 5.0})):
        core.set_command(bad[0], bad[1], tag=7, **bad[2])
        assert core.send_now() is None
    clock.t += 0.3                       # the last good command is now stale by arrival
    assert core.send_now() is None
    core.set_command(0.2, 0.2, tag=8)
    core.set_override(0.0, 0.5)
    assert core.send_now() is None       # the human has it: the tick sends the override
    assert core.tick().source == 'override'
    clock.t += 0.3
    core.tick()                          # override released: the bridge disarms itself
    core.set_command(0.2, 0.2, tag=9)
    assert not core.armed and core.send_now() is None
    core.arm()
    link.board_status(Mode.DISARMED)
    core.set_command(0.2, 0.2, tag=10)
    assert core.send_now() is None       # armed, but the board is not ARMED yet: ARM is a tick's
    assert core.counters['immediate_frames'] == 1
    off, off_link, off_clock = armed_core(send_on_command=False)
    off.set_command(0.4, 0.4)
    assert off.send_now() is None and off_link.sent == []


def test_dry_run_sends_nothing_at_once():
    """A dry-run bridge has no port: send_now never sends (the ticks count the decisions)."""
    core = BridgeCore(BridgeConfig(dry_run=True, arm_on_start=True), link=None,
                      clock=FakeClock())
    core.set_command(0.3, 0.3, tag=1)
    assert core.send_now() is None and core.tick().tag == 1


@pytest.mark.parametrize('steering,throttle,reason', [
    (float('nan'), 0.2, 'non_finite'), (0.2, float('inf'), 'non_finite'),
    (float('-inf'), 0.0, 'non_finite'), (None, 0.0, 'non_finite'),
    (1.5, 0.2, 'out_of_range'), (0.2, -1.0001, 'out_of_range'), (1e9, 1e9, 'out_of_range'),
])
def test_bad_values_send_neutral_not_clipped(steering, throttle, reason):
    """NaN, inf and out-of-range commands become Command(0, 0), never a clipped 1000."""
    core, link, clock = armed_core()
    core.set_command(steering, throttle)
    d = core.tick()
    assert d.reason == reason and d.is_neutral
    assert link.sent == [p.NEUTRAL_COMMAND]


def test_classify_values():
    """The edges of the valid range are valid."""
    assert classify_values(1.0, -1.0) == 'ok'
    assert classify_values(math.nextafter(1.0, 2.0), 0.0) == 'out_of_range'
    assert classify_values(True, 0.0) == 'non_finite'


# ---------------------------------------------------------------- arming and override

def test_not_armed_sends_neutral_and_disarms_the_board():
    """Disarmed: a fresh command still gives heartbeats (or DISARM to an armed board)."""
    core, link, clock = make_core()
    link.board_hello()
    link.board_status(Mode.DISARMED)
    core.set_command(0.5, 0.5)
    d = core.tick()
    assert (d.action, d.reason, d.is_neutral) == ('heartbeat', 'not_armed', True)
    link.board_status(Mode.ARMED)
    d = core.tick()
    assert d.action == 'disarm'
    assert not any(isinstance(m, p.Command) for m in link.sent)


def test_human_override_wins_then_autonomy_stays_off():
    """Override beats the model; when it goes stale: neutral, and disarmed until arm()."""
    core, link, clock = armed_core()
    for _ in range(3):
        core.set_command(0.8, 0.8)
        core.set_override(-0.3, 0.1)
        d = core.tick()
        assert (d.source, d.steering, d.throttle) == ('override', -0.3, 0.1)
        clock.t += 0.02
    assert link.sent[-1] == p.Command(-300, 100)
    core.set_override(float('nan'), 0.0)
    core.set_command(0.8, 0.8)
    d = core.tick()
    assert (d.reason, link.sent[-1]) == ('override_non_finite', p.NEUTRAL_COMMAND)
    clock.t += 0.25
    core.set_command(0.8, 0.8)
    d = core.tick()
    assert d.reason == 'not_armed' and not core.armed
    assert core.counters['override_releases'] == 1
    core.arm()
    link.board_status(Mode.ARMED)
    assert core.tick().reason == 'ok' and link.sent[-1] == p.Command(800, 800)


def test_override_drives_only_when_armed():
    """Teleop is under the model's rule: not armed, it never arms the board; armed, it drives.

    (Only the RC transmitter, on the board, needs no arm.)
    """
    core, link, clock = make_core()
    link.board_hello()
    for _ in range(20):
        link.board_status(Mode.DISARMED)
        core.set_override(0.2, 0.2)
        d = core.tick()
        assert (d.action, d.reason, d.is_neutral) == ('heartbeat', 'not_armed', True)
        clock.t += 0.02
    assert not any(isinstance(m, (p.Arm, p.Command)) for m in link.sent)
    core.arm()
    core.set_override(0.2, 0.2)
    assert core.tick().action == 'arm'
    link.board_status(Mode.ARMED)
    core.set_override(0.2, 0.2)
    assert core.tick().action == 'command' and link.sent[-1] == p.Command(200, 200)


def test_nothing_until_hello_and_no_command_until_board_armed():
    """Before HELLO nothing is sent; after it, ARM until a fresh STATUS says ARMED."""
    core, link, clock = make_core(arm_on_start=True)
    core.set_command(0.5, 0.5)
    d = core.tick()
    assert (d.action, d.reason, d.sent) == ('none', 'not_ready', False) and link.sent == []
    link.board_hello()
    assert core.tick().action == 'arm'
    link.board_status(Mode.DISARMED)
    assert core.tick().action == 'arm'
    link.board_status(Mode.ARMED)
    core.set_command(0.5, 0.5)
    assert core.tick().action == 'command'
    # A board reset (a new HELLO) voids the old STATUS: back to ARM.
    link.board_hello()
    core.set_command(0.5, 0.5)
    assert core.tick().action == 'arm'
    # A STATUS older than status_timeout_s is not believed either.
    link.board_status(Mode.ARMED)
    clock.t += 0.6
    core.set_command(0.5, 0.5)
    assert core.tick().action == 'arm'
    assert [type(m).__name__ for m in link.sent] == ['Arm', 'Arm', 'Command', 'Arm', 'Arm']
    # Every ARM echoes the session number of the board's last HELLO.
    assert {m.session for m in link.sent if isinstance(m, p.Arm)} == {0x0777}


def test_unplug_forgets_the_board_and_rc_override_is_respected():
    """Leaving READY clears the mode; an RC_OVERRIDE board gets heartbeats, not commands."""
    core, link, clock = armed_core()
    core.set_command(0.5, 0.5)
    link.unplug()
    assert core.vehicle_mode() == 'disconnected' and core.board_mode() is None
    assert core.tick().action == 'none'
    link.board_hello()
    link.board_status(Mode.RC_OVERRIDE, rc=(1250, 1750))
    d = core.tick()
    assert (d.action, d.reason) == ('heartbeat', 'rc_override')
    assert core.vehicle_mode() == 'rc_override'


def test_handing_back_from_rc_never_resumes_autonomy():
    """RC override drops the bridge's armed state: after hand-back it waits for arm() again."""
    core, link, clock = armed_core()
    core.set_command(0.5, 0.5)
    assert core.tick().action == 'command'
    link.board_status(Mode.RC_OVERRIDE, rc=(1250, 1750))
    assert (core.tick().action, core.armed) == ('heartbeat', False)
    assert core.counters['rc_override_releases'] == 1
    # The human hands back: the board reports DISARMED, and the bridge does not re-arm it.
    for _ in range(20):
        clock.t += 0.02
        link.board_status(Mode.DISARMED)
        core.set_command(0.5, 0.5)
        d = core.tick()
        assert (d.action, d.reason) == ('heartbeat', 'not_armed'), d
    assert not any(isinstance(m, p.Arm) for m in link.sent[-20:])
    # Only an explicit arm (/vehicle/arm) asks the board to arm again.
    core.arm()
    assert core.tick().action == 'arm'
    link.board_status(Mode.ARMED)
    assert core.tick().action == 'command'


def test_an_override_in_a_new_board_session_still_never_resumes_autonomy():
    """The human takes the car, the host stalls (the board's watchdog starts a new session and
    HELLO), the human hands back: DISARMED in a session the board was never armed in is still
    a hand-back, because the bridge saw the override; it does not re-arm."""
    core, link, clock = armed_core()
    core.set_command(0.5, 0.5)
    assert core.tick().action == 'command'
    link.board_hello(session=0x0999)          # the gap's new session, override held through it
    link.board_status(Mode.RC_OVERRIDE, rc=(1250, 1750))
    assert (core.tick().action, core.armed) == ('heartbeat', False)
    assert core.counters['rc_override_releases'] == 1
    for _ in range(20):
        clock.t += 0.02
        link.board_status(Mode.DISARMED)
        core.set_command(0.5, 0.5)
        assert core.tick().action == 'heartbeat'
    assert not any(isinstance(m, p.Arm) for m in link.sent[-20:])


def test_a_hand_back_the_bridge_saw_no_rc_status_of_still_disarms():
    """ARMED -> DISARMED in one board session without our DISARM is a hand-back: disarm."""
    core, link, clock = armed_core()
    core.set_command(0.5, 0.5)
    assert core.tick().action == 'command'
    link.board_status(Mode.DISARMED)  # the RC_OVERRIDE STATUS frames were never seen
    assert (core.tick().action, core.armed) == ('heartbeat', False)
    # A new session (reset, watchdog gap) is not a hand-back: an armed bridge re-arms it.
    core.arm()
    link.board_hello(session=0x0999)
    link.board_status(Mode.DISARMED)
    assert (core.tick().action, core.armed) == ('arm', True)


def test_rc_reading_normalised_with_the_board_reversal():
    """RC pulses become normalised commands, undoing the board's reversal; 0 means no signal."""
    core, link, clock = make_core()
    link.board_hello(flags=p.FLAG_STEERING_REVERSED)
    link.board_status(Mode.DISARMED, rc=(1250, 1750))
    rc = core.rc_reading()
    assert (rc.steering, rc.throttle, rc.steering_us) == (0.5, 0.5, 1250)
    link.board_status(Mode.DISARMED, rc=(0, 1500))
    rc = core.rc_reading()
    assert rc.steering is None and rc.throttle == 0.0
    clock.t += 1.0
    assert core.rc_reading() is None


def test_dry_run_has_no_port_and_writes_nothing():
    """Dry-run: no link object at all, decisions still computed, zero bytes written."""
    clock = FakeClock()
    core = BridgeCore.from_config(BridgeConfig(dry_run=True, arm_on_start=True), clock=clock)
    assert core.link is None and not core.port_opened
    core.start()
    decisions = run_for(core, clock, 1.0, each=lambda t: core.set_command(0.4, 0.2))
    assert len(decisions) == 50
    assert all(d.sent is False and (d.steering, d.throttle) == (0.4, 0.2) for d in decisions)
    assert core.bytes_written == 0 and core.counters['frames_sent'] == 0
    assert core.vehicle_mode() == 'dry_run' and core.snapshot()['dry_run'] is True
    core.stop()
    with pytest.raises(ValueError, match='dry-run'):
        BridgeCore(BridgeConfig(dry_run=True), link=FakeLink())
    with pytest.raises(ValueError, match='needs a link'):
        BridgeCore(BridgeConfig())


def test_config_is_validated():
    """Rates and timeouts must be positive and finite."""
    for bad in ({'rate_hz': 0}, {'command_timeout_s': float('nan')}, {'status_timeout_s': -1}):
        with pytest.raises(ValueError):
            BridgeConfig(**bad)


# ---------------------------------------------------------------- the link on a bare pty

HELLO = p.Hello(protocol_version=1, fw_major=0, fw_minor=1, fw_patch=0, board_id=7,
                reset_cause=ResetCause.EXTERNAL, watchdog_ms=250, arm_frames=5, flags=0,
                session=0x0777)


class BarePty:
    """A pty whose master the test drives by hand, playing a board byte by byte."""

    def __init__(self):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)
        os.set_blocking(self.master, False)

    def read_all(self, wait=0.05):
        time.sleep(wait)
        out = b''
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return out
            if not chunk:
                return out
            out += chunk

    def read_at_least(self, n, timeout=10.0):
        """Poll until ``n`` bytes came (or the deadline), then take whatever else is there."""
        out = b''
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            out += self.read_all(wait=0.005)
        return out + self.read_all()

    def write(self, data):
        os.write(self.master, data)

    def close(self):
        os.close(self.master)


@pytest.fixture
def bare():
    pty = BarePty()
    try:
        yield pty
    finally:
        pty.close()


def _wait(predicate, timeout=1.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


@pytest.mark.timeout(10)
def test_link_writes_nothing_before_hello(bare):
    """Open but no HELLO: send() refuses and not a byte goes out; after HELLO frames flow."""
    frames = []
    link = SerialLink(LinkConfig(port=bare.path, **FAST_LINK), on_frame=frames.append)
    try:
        link.start()
        assert link.state is LinkState.WAITING_HELLO
        assert link.send(p.Command(500, 500)) is False
        status = p.Status(mode=Mode.ARMED, arm_progress=5, steering_us=1500, throttle_us=1500,
                          rc_steering_us=0, rc_throttle_us=0, last_host_seq=0, frames_ok=0,
                          err_cobs=0, err_length=0, err_crc=0, err_type=0, err_value=0,
                          err_seq=0, watchdog_trips=0, uptime_ms=0)
        bare.write(p.encode_frame(status, 0))  # before HELLO: not delivered
        assert bare.read_all() == b''
        assert link.counters['tx_not_ready'] == 1 and frames == []
        bare.write(b'\x00' + p.encode_frame(HELLO, 0))
        assert link.wait_ready(1.0)
        assert [f.type for f in frames] == [p.FrameType.HELLO]
        assert link.counters['dropped_not_ready'] == 1
        assert link.send(p.Command(500, 500)) and link.send(p.Heartbeat())
        # A leading delimiter once after HELLO, then frames numbered from 0.
        sent = b'\x00' + p.encode_frame(p.Command(500, 500), 0) + p.encode_frame(p.Heartbeat(), 1)
        assert bare.read_at_least(len(sent)) == sent
        bare.write(p.encode_frame(status, 1) + p.encode_frame(status, 1))
        assert _wait(lambda: len(frames) == 2)
        time.sleep(0.05)
        assert len(frames) == 2 and link.counters['seq_rejects'] == 1
    finally:
        link.stop()
    assert link.state is LinkState.CLOSED


@pytest.mark.timeout(10)
def test_link_hello_timeout_silence_and_incompatible_board(bare):
    """No HELLO -> reopen; wrong protocol version -> never ready; silence -> reopen."""
    cfg = LinkConfig(port=bare.path, hello_timeout_s=0.1, silence_timeout_s=0.15,
                     backoff_initial_s=0.02, backoff_max_s=0.05)
    link = SerialLink(cfg)
    try:
        link.start()
        assert _wait(lambda: link.counters['hello_timeouts'] >= 1 and link.counters['opens'] >= 2)
        assert 'no HELLO' in link.last_error and bare.path in link.last_error
        import dataclasses
        _wait(lambda: link.state is LinkState.WAITING_HELLO)
        bare.write(p.encode_frame(dataclasses.replace(HELLO, protocol_version=2), 0))
        assert _wait(lambda: link.counters['incompatible_hellos'] == 1)
        assert not link.ready and 'protocol version 2' in link.last_error
        assert _wait(lambda: link.state is LinkState.WAITING_HELLO)
        bare.write(p.encode_frame(HELLO, 0))
        assert link.wait_ready(1.0)
        assert _wait(lambda: link.counters['silences'] == 1)
        assert not link.ready
    finally:
        link.stop()


def test_link_absent_port():
    """An absent port: a clear error naming it with fail_if_absent, else retried quietly."""
    missing = '/dev/does-not-exist-monet'
    with pytest.raises(PortOpenError, match=missing):
        SerialLink(LinkConfig(port=missing, fail_if_absent=True)).start()
    link = SerialLink(LinkConfig(port=missing, backoff_initial_s=0.01, backoff_max_s=0.02))
    try:
        link.start()
        assert _wait(lambda: link.counters['open_failures'] >= 3)
        assert link.state is LinkState.CONNECTING and missing in link.last_error
    finally:
        link.stop()


# ---------------------------------------------------------------- end to end over the pty

FAST_LINK = dict(hello_timeout_s=1.0, silence_timeout_s=0.5, backoff_initial_s=0.02,
                 backoff_max_s=0.1)


class Bench:
    """A virtual Arduino, a SerialLink on it and a BridgeCore ticking in its own thread."""

    def __init__(self):
        self.va = VirtualArduino(VirtualArduinoConfig(boot_delay_s=0.03))
        self.va.start()
        self.cfg = BridgeConfig(arm_on_start=True, link=LinkConfig(port=self.va.port, **FAST_LINK))
        self.core = BridgeCore.from_config(self.cfg)
        self.link = self.core.link
        # (board session before, decision, board session after) for every tick of the bridge.
        self.log = []
        tick = self.core.tick

        def logged_tick():
            before = self.link.counters['hellos']
            decision = tick()
            self.log.append((before, decision, self.link.counters['hellos']))
            return decision
        self.core.tick = logged_tick
        self._stop = threading.Event()
        self._thread = None

    def start(self):
        self.core.start()
        self._thread = threading.Thread(target=self.core.run, args=(self._stop,), daemon=True)
        self._thread.start()
        return self

    def stop_bridge(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            assert not self._thread.is_alive()
            self._thread = None

    def close(self):
        self.stop_bridge()
        self.core.stop()
        self.va.stop()

    def drive(self, steering, throttle, until, timeout=2.0):
        """Keep the command fresh until ``until(va)`` holds; return whether it did."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.core.set_command(steering, throttle)
            if until(self.va):
                return True
            time.sleep(0.01)
        return False


@pytest.fixture
def bench():
    b = Bench()
    try:
        yield b.start()
    finally:
        b.close()


@pytest.mark.timeout(20)
def test_end_to_end_arm_follow_stall_and_watchdog(bench):
    """HELLO -> armed -> PWM follows; a stalled command goes neutral; a silent host trips it."""
    assert bench.link.wait_ready(2.0)
    assert bench.drive(0.5, 0.2, lambda va: va.output_us == (1750, 1600))
    assert bench.va.mode is Mode.ARMED
    assert bench.drive(-1.0, 1.0, lambda va: va.output_us == (1000, 2000))
    assert bench.core.vehicle_mode() == 'armed'
    # Stall: the model stops publishing; the bridge keeps sending, now neutral.
    t0 = time.monotonic()
    assert bench.va.wait_for(lambda va: va.output_us == (1500, 1500), 1.0)
    assert time.monotonic() - t0 >= 0.15
    assert bench.va.mode is Mode.ARMED and bench.core.reasons['stale'] > 0
    # The host stops sending altogether with a fresh command: only the watchdog can stop it.
    assert bench.drive(0.5, 0.5, lambda va: va.output_us == (1750, 1750))
    bench.core.set_command(0.5, 0.5)
    bench.stop_bridge()
    assert bench.va.wait_for(lambda va: va.mode is Mode.FAILSAFE, 1.0)
    assert bench.va.output_us == (1500, 1500)
    assert bench.va.counters()['watchdog_trips'] == 1
    # Nothing was written before HELLO; commands only while the board reported ARMED.
    assert bench.log and all(d.action == 'none' for before, d, _ in bench.log if before == 0)
    assert all(d.board_mode is Mode.ARMED for _, d, _ in bench.log if d.action == 'command')
    assert bench.va.counters()['err_crc'] == 0 and bench.va.counters()['err_seq'] == 0


@pytest.mark.timeout(20)
def test_second_exclusive_open_fails_clearly(bench):
    """A second bridge on the same port stops at start() with a message naming the port."""
    assert bench.link.wait_ready(2.0)
    other = BridgeCore.from_config(BridgeConfig(link=LinkConfig(port=bench.va.port)))
    with pytest.raises(PortBusyError) as info:
        other.start()
    assert bench.va.port in str(info.value) and 'already open' in str(info.value)
    other.stop()
    # The first bridge is untouched and still drives.
    assert bench.link.ready
    assert bench.drive(0.2, 0.2, lambda va: va.output_us == (1600, 1600))


@pytest.mark.timeout(30)
def test_unplug_and_reset_reconnect_with_hello_before_driving(bench):
    """Unplug -> reported, retried, reconnected; HELLO and ARMED before any non-neutral frame."""
    assert bench.link.wait_ready(2.0)
    assert bench.drive(0.5, 0.5, lambda va: va.output_us == (1750, 1750))
    bench.va.unplug()
    assert bench.drive(0.5, 0.5, lambda va: not bench.link.ready, timeout=1.0)
    assert bench.core.vehicle_mode() == 'disconnected'
    # Failed reopen attempts while the cable is out.
    assert _wait(lambda: bench.link.counters['open_failures'] >= 1, 10.0)
    assert bench.link.counters['disconnects'] == 1
    assert bench.va.wait_for(lambda va: va.output_us == (1500, 1500), 1.0)
    bench.va.replug()
    assert bench.link.wait_ready(2.0)
    assert bench.drive(-0.5, 0.5, lambda va: va.output_us == (1250, 1750))
    assert bench.link.counters['hellos'] == 2
    # A reset with the cable in: a new HELLO, the board is disarmed, the bridge re-arms.
    bench.va.reset(ResetCause.BROWN_OUT)
    assert bench.drive(0.0, 0.0, lambda va: bench.link.counters['hellos'] == 3)
    assert bench.drive(0.5, -0.5, lambda va: va.output_us == (1750, 1250))
    assert bench.link.counters['board_resets'] == 1
    assert bench.core.hello.reset_cause is ResetCause.BROWN_OUT
    # While unplugged nothing was sent; in every board session an ARM came before the first
    # non-neutral command, and every command relied on a STATUS that said ARMED.
    assert bench.core.actions['none'] > 0
    assert all(not d.sent for _, d, _ in bench.log if d.action == 'none')
    assert all(d.board_mode is Mode.ARMED for _, d, _ in bench.log if d.action == 'command')
    for session in (1, 2, 3):
        # Ticks that straddled a HELLO belong to neither session.
        ticks = [d for before, d, after in bench.log if before == after == session]
        first_drive = next(i for i, d in enumerate(ticks)
                           if d.action == 'command' and not d.is_neutral)
        assert any(d.action == 'arm' for d in ticks[:first_drive]), session

"""A virtual Arduino: the firmware's behaviour (docs/protocol.md) on a pseudo-terminal.

FirmwareModel is the firmware's logic clocked from outside (unit-testable with a fake clock);
VirtualArduino runs it in a thread behind a pty whose stable symlink pyserial can open, and can
simulate a reset, an unplug and the DTR reset that opening a real Arduino's port causes.

The symlink leads to the pty through this process's own descriptor of it (/proc/PID/fd/N), not
to /dev/pts/N directly: once the process is gone, however it ended (SIGKILL included), the link
leads nowhere, whereas /dev/pts/N is soon another pty's (the kernel hands out the lowest free
number), and a bridge still retrying the old path would open whatever board that is.
"""
import collections
from dataclasses import dataclass
import os
import queue
import random
import select
import tempfile
import threading
import time
import tty
from typing import Optional

from . import protocol
from .protocol import Mode, ResetCause

# RC pulses outside this band are no signal; inside it they are limited to the servo range.
# This is the only limiting anywhere: a human's stick endpoints vary with the receiver's trim,
# whereas a host command outside [-1000, 1000] is a bug and is refused.
RC_VALID_US = (900, 2100)
SERVO_US = (1000, 2000)


@dataclass
class VirtualArduinoConfig:
    """The firmware's configuration (compile-time constants on the real board)."""

    watchdog_s: float = 0.25
    arm_frames: int = 5
    status_period_s: float = 0.05
    # Time from reset to HELLO (the bootloader); a real Uno takes ~1-2 s, tests want less.
    boot_delay_s: float = 0.05
    firmware_version: tuple = (0, 1, 0)
    # HELLO's board_id (a programmed EEPROM on the real board; erased: 0x4D4F4E45, 'MONE').
    # None: a random one, so that two virtual boards are never taken for one another.
    board_id: Optional[int] = None
    steering_reversed: bool = False
    throttle_reversed: bool = False
    # Opening the port pulses DTR, which resets the board (the Uno/Nano auto-reset circuit).
    reset_on_open: bool = True
    seq_window: int = 1024
    poll_interval_s: float = 0.005
    # The first board session number (HELLO ``session``; +1 at every reset and watchdog gap).
    # None: a random one, as a real board's EEPROM counter is unknown to the host.
    first_session: Optional[int] = None

    def __post_init__(self):
        self.firmware_version = tuple(int(v) for v in self.firmware_version)
        if len(self.firmware_version) != 3:
            raise ValueError('virtual_arduino.firmware_version must be (major, minor, patch)')
        if not 0.001 <= self.watchdog_s <= 65.535:
            raise ValueError('virtual_arduino.watchdog_s must be in [0.001, 65.535] s')
        if not 1 <= self.arm_frames <= 255:
            raise ValueError('virtual_arduino.arm_frames must be in [1, 255]')
        for name in ('status_period_s', 'poll_interval_s'):
            if not getattr(self, name) > 0:
                raise ValueError(f'virtual_arduino.{name} must be > 0')
        if self.boot_delay_s < 0:
            raise ValueError('virtual_arduino.boot_delay_s must be >= 0')
        if self.first_session is not None and not 0 <= self.first_session <= 0xFFFF:
            raise ValueError('virtual_arduino.first_session must be in [0, 65535]')
        if self.board_id is None:
            self.board_id = random.randrange(1, 0xFFFFFFFF)
        if not 0 <= self.board_id <= 0xFFFFFFFF:
            raise ValueError('virtual_arduino.board_id must be in [0, 0xFFFFFFFF]')


def _rc_to_servo(pulse_us):
    lo, hi = RC_VALID_US
    if not lo <= pulse_us <= hi:
        return protocol.NEUTRAL_US
    return min(max(pulse_us, SERVO_US[0]), SERVO_US[1])


class FirmwareModel:
    """The firmware's state machine: bytes in through ``receive``, time through ``step``.

    ``step()`` returns the bytes the board transmits (HELLO, STATUS) and updates the outputs.
    Not thread-safe by itself; VirtualArduino serialises access.
    """

    COUNTERS = ('frames_ok', 'err_cobs', 'err_length', 'err_crc', 'err_type', 'err_value',
                'err_seq', 'watchdog_trips')

    def __init__(self, cfg=None, *, clock=time.monotonic):
        self.cfg = cfg or VirtualArduinoConfig()
        self.clock = clock
        self.hellos_sent = 0
        self.resets = 0
        # Accepted frames as (time, reset count, Frame), for tests and debugging.
        self.received = collections.deque(maxlen=4096)
        self.rc_steering_us = 0
        self.rc_throttle_us = 0
        self.rc_override_switch = False
        first = self.cfg.first_session
        # reset() moves to the next session number; start one before the first.
        self.session = ((random.getrandbits(16) if first is None else first) - 1) % 0x10000
        self.reset(ResetCause.POWER_ON)

    # ------------------------------------------------------------ inputs

    def reset(self, cause=ResetCause.SOFTWARE):
        """Restart the firmware: all state lost, neutral, HELLO after the boot delay."""
        now = self.clock()
        self.resets += 1
        self.reset_cause = ResetCause(cause)
        # A new board session: a number not used before (an EEPROM counter on the real board).
        self.session = (self.session + 1) % 0x10000
        self._hello_pending = True
        self._reset_at = now
        self._boot_until = now + self.cfg.boot_delay_s
        self.booting = True
        self.mode = Mode.DISARMED
        self.arming = False
        self.arm_progress = 0
        self.command = None
        self._last_command_t = None
        self._last_valid_t = None
        self.last_host_seq = 0
        self.counters = dict.fromkeys(self.COUNTERS, 0)
        self._rx_seq = protocol.SequenceTracker(window=self.cfg.seq_window)
        self._decoder = protocol.FrameDecoder(accept=protocol.HOST_TO_BOARD,
                                              on_frame=self._on_frame, on_error=self._on_error)
        self._tx_seq = 0
        self._next_status_t = None
        self.steering_us = protocol.NEUTRAL_US
        self.throttle_us = protocol.NEUTRAL_US

    def set_rc(self, *, steering_us=None, throttle_us=None, override=None):
        """Set what the RC receiver reads (0 = no pulse) and the override switch."""
        if steering_us is not None:
            self.rc_steering_us = int(steering_us)
        if throttle_us is not None:
            self.rc_throttle_us = int(throttle_us)
        if override is not None:
            self.rc_override_switch = bool(override)

    def receive(self, data):
        """Bytes from the host's serial line (ignored while the bootloader runs)."""
        if self.booting and self.clock() < self._boot_until:
            return
        self._decoder.feed(data)

    # ------------------------------------------------------------ outputs

    @property
    def output_us(self):
        """The ``(steering, throttle)`` pulse widths being output, in microseconds."""
        return self.steering_us, self.throttle_us

    @property
    def rc_override_active(self):
        """The override switch is on and the receiver has a valid signal on both channels."""
        lo, hi = RC_VALID_US
        return (self.rc_override_switch and lo <= self.rc_steering_us <= hi
                and lo <= self.rc_throttle_us <= hi)

    def hello(self):
        """Return the HELLO message this board sends after a reset."""
        major, minor, patch = self.cfg.firmware_version
        flags = ((protocol.FLAG_STEERING_REVERSED if self.cfg.steering_reversed else 0)
                 | (protocol.FLAG_THROTTLE_REVERSED if self.cfg.throttle_reversed else 0))
        return protocol.Hello(
            protocol_version=protocol.PROTOCOL_VERSION, fw_major=major, fw_minor=minor,
            fw_patch=patch, board_id=self.cfg.board_id, reset_cause=self.reset_cause,
            watchdog_ms=int(round(self.cfg.watchdog_s * 1000)), arm_frames=self.cfg.arm_frames,
            flags=flags, session=self.session)

    def status(self):
        """Return the STATUS message describing the board right now."""
        c = {k: v & 0xFFFF for k, v in self.counters.items()}
        return protocol.Status(
            mode=self.mode, arm_progress=min(self._arm_progress_report(), 255),
            steering_us=self.steering_us, throttle_us=self.throttle_us,
            rc_steering_us=self.rc_steering_us & 0xFFFF,
            rc_throttle_us=self.rc_throttle_us & 0xFFFF, last_host_seq=self.last_host_seq,
            uptime_ms=int((self.clock() - self._reset_at) * 1000) & 0xFFFFFFFF, **c)

    def _arm_progress_report(self):
        if self.mode is Mode.ARMED:
            return self.cfg.arm_frames
        return self.arm_progress if self.arming else 0

    # ------------------------------------------------------------ the state machine

    def _break_arming(self):
        self.arming = False
        self.arm_progress = 0

    def _on_error(self, err):
        self.counters[f'err_{err.kind}'] += 1
        # "N consecutive valid frames": any rejected frame restarts arming.
        self._break_arming()

    def _count_towards_arming(self):
        if not self.arming:
            return
        self.arm_progress += 1
        if self.arm_progress >= self.cfg.arm_frames:
            self.mode = Mode.ARMED
            self._break_arming()
            # Only commands received while armed may move the car.
            self.command = None

    def _on_frame(self, frame):
        if frame.type is protocol.FrameType.ARM and frame.message.session != self.session:
            # An ARM from another board session (a recording, a host that missed a HELLO).
            self.counters['err_value'] += 1
            self._break_arming()
            return
        if not self._rx_seq.accept(frame.seq):
            self.counters['err_seq'] += 1
            self._break_arming()
            return
        now = self.clock()
        self.counters['frames_ok'] += 1
        self._last_valid_t = now
        self.last_host_seq = frame.seq
        self.received.append((now, self.resets, frame))
        ftype = frame.type
        if self.mode is Mode.RC_OVERRIDE:
            return  # the human has the car: the host is heard (watchdog fed) but not obeyed
        if ftype is protocol.FrameType.DISARM:
            self.mode = Mode.DISARMED
            self._break_arming()
            self.command = None
            return
        if ftype is protocol.FrameType.ARM and self.mode is not Mode.ARMED and not self.arming:
            self.arming = True
            self.arm_progress = 0
            return
        if ftype is protocol.FrameType.COMMAND:
            self.command = frame.message
            self._last_command_t = now
        self._count_towards_arming()

    def step(self):
        """Advance to the clock's time; return the bytes to transmit."""
        now = self.clock()
        out = bytearray()
        if self.booting:
            if now < self._boot_until:
                return b''
            self.booting = False
            self._next_status_t = now
        if self.rc_override_active:
            if self.mode is not Mode.RC_OVERRIDE:
                self.mode = Mode.RC_OVERRIDE
                self._break_arming()
                self.command = None
        elif self.mode is Mode.RC_OVERRIDE:
            # Handing back from the human never resumes autonomy by itself.
            self.mode = Mode.DISARMED
        if self._last_valid_t is not None and now - self._last_valid_t >= self.cfg.watchdog_s:
            if self.mode is Mode.ARMED:
                self.mode = Mode.FAILSAFE
                self.counters['watchdog_trips'] += 1
            self._break_arming()
            # A gap this long ends the host's session; its next frame may start anywhere. It
            # starts a new board session too, announced by HELLO: frames recorded before the
            # gap (an ARM with the old number) cannot arm the board again.
            self._rx_seq.reset()
            self._last_valid_t = None
            self.session = (self.session + 1) % 0x10000
            self._hello_pending = True
        self._update_outputs(now)
        if self._hello_pending:
            self._hello_pending = False
            # A leading delimiter ends any partial frame left in the host's decoder.
            out += bytes([protocol.DELIMITER])
            out += self._encode(self.hello())
            self.hellos_sent += 1
        if now >= self._next_status_t:
            out += self._encode(self.status())
            period = self.cfg.status_period_s
            self._next_status_t += period
            if self._next_status_t <= now:
                self._next_status_t = now + period
        return bytes(out)

    def _update_outputs(self, now):
        if self.mode is Mode.RC_OVERRIDE:
            self.steering_us = _rc_to_servo(self.rc_steering_us)
            self.throttle_us = _rc_to_servo(self.rc_throttle_us)
        elif (self.mode is Mode.ARMED and self.command is not None
              and now - self._last_command_t < self.cfg.watchdog_s):
            self.steering_us = protocol.command_to_us(
                self.command.steering, reversed_=self.cfg.steering_reversed)
            self.throttle_us = protocol.command_to_us(
                self.command.throttle, reversed_=self.cfg.throttle_reversed)
        else:
            self.steering_us = protocol.NEUTRAL_US
            self.throttle_us = protocol.NEUTRAL_US

    def _encode(self, message):
        data = protocol.encode_frame(message, self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) % protocol.SEQ_MODULUS
        return data


class VirtualArduino:
    """FirmwareModel behind a pseudo-terminal, in a thread; use as a context manager.

    ``port`` is a symlink that stays the same across ``unplug()``/``replug()`` (like
    /dev/serial/by-id/...); ``pts_path`` is the current slave device it leads to (through
    /proc/PID/fd/N of this process, see the module docstring).
    """

    def __init__(self, cfg=None, *, clock=time.monotonic):
        self.cfg = cfg or VirtualArduinoConfig()
        self.clock = clock
        self.model = FirmwareModel(self.cfg, clock=clock)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._requests = queue.Queue()
        self._thread = None
        self._dir = None
        self._master = None
        self._poller = None
        self._slave_path_fd = None
        self.pts_path = None
        self.port = None
        self.host_open = False
        self.host_opens = 0
        self.tx_dropped = 0

    # ------------------------------------------------------------ lifecycle

    def start(self):
        """Create the pty and its symlink and start the firmware thread."""
        if self._thread is not None:
            raise RuntimeError('VirtualArduino.start() called twice')
        self._dir = tempfile.mkdtemp(prefix='monet-virtual-arduino-')
        self.port = os.path.join(self._dir, 'ttyVIRTUAL0')
        self._plug()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='virtual-arduino', daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stop the thread, close the pty and remove the symlink; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                raise RuntimeError('virtual Arduino thread did not stop within 5 s')
            self._thread = None
        self._unplug()
        if self._dir is not None:
            try:
                os.rmdir(self._dir)
            except OSError:
                pass
            self._dir = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------ simulated events

    def reset(self, cause=ResetCause.SOFTWARE):
        """Reset the board while the cable stays in (reset button, brown-out, watchdog)."""
        with self._lock:
            self.model.reset(cause)

    def unplug(self):
        """Pull the USB cable: the host's port goes away; the board keeps running on battery."""
        self._request('unplug')

    def replug(self):
        """Plug it back in: a new pty behind the same ``port`` symlink."""
        self._request('replug')

    def set_rc(self, *, steering_us=None, throttle_us=None, override=None):
        """Set the RC receiver's pulses (0 = none) and the override switch."""
        with self._lock:
            self.model.set_rc(steering_us=steering_us, throttle_us=throttle_us,
                              override=override)

    # ------------------------------------------------------------ observation

    @property
    def mode(self):
        """The board's Mode."""
        with self._lock:
            return self.model.mode

    @property
    def output_us(self):
        """The ``(steering, throttle)`` pulse widths being output, in microseconds."""
        with self._lock:
            return self.model.output_us

    @property
    def hellos_sent(self):
        """How many HELLO frames the board has transmitted."""
        with self._lock:
            return self.model.hellos_sent

    def received(self):
        """Return a copy of the accepted frames as (time, reset count, Frame)."""
        with self._lock:
            return list(self.model.received)

    def counters(self):
        """Return a copy of the firmware's counters."""
        with self._lock:
            return dict(self.model.counters)

    def wait_for(self, predicate, timeout):
        """Poll ``predicate(self)`` every 5 ms until true or ``timeout`` s; return the result."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate(self):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    # ------------------------------------------------------------ the pty

    def _plug(self):
        master, slave = os.openpty()
        # Raw before anyone opens it: a pty echoes and translates newlines by default.
        tty.setraw(slave)
        self.pts_path = os.ttyname(slave)
        # A path-only descriptor names the slave without opening it: nobody holds the slave
        # until the host opens it, so POLLHUP still tells us when it does.
        self._slave_path_fd = os.open(self.pts_path, os.O_PATH | os.O_CLOEXEC)
        os.close(slave)
        os.set_blocking(master, False)
        self._master = master
        self._poller = select.poll()
        self._poller.register(master, select.POLLIN | select.POLLHUP | select.POLLERR)
        self.host_open = False
        tmp = self.port + '.new'
        os.symlink(f'/proc/{os.getpid()}/fd/{self._slave_path_fd}', tmp)
        os.replace(tmp, self.port)

    def _unplug(self):
        if self.port is not None and os.path.lexists(self.port):
            os.unlink(self.port)
        if self._slave_path_fd is not None:
            # After the link: the descriptor's number may be reused once it is closed.
            os.close(self._slave_path_fd)
            self._slave_path_fd = None
        if self._master is not None:
            os.close(self._master)
            self._master = None
            self._poller = None
        self.host_open = False

    def _request(self, what):
        if self._thread is None:
            raise RuntimeError('VirtualArduino is not running')
        done = threading.Event()
        self._requests.put((what, done))
        if not done.wait(timeout=2.0):
            raise RuntimeError(f'virtual Arduino did not {what} within 2 s')

    def _serve_requests(self):
        # Only this thread opens and closes the master, so no read can hit a reused fd.
        while True:
            try:
                what, done = self._requests.get_nowait()
            except queue.Empty:
                return
            if what == 'unplug':
                self._unplug()
            elif what == 'replug' and self._master is None:
                self._plug()
            done.set()

    def _run(self):
        interval = self.cfg.poll_interval_s
        while not self._stop.is_set():
            self._serve_requests()
            if self._master is None:
                with self._lock:
                    self.model.step()  # unplugged: it runs on, its bytes go nowhere
                self._stop.wait(interval)
                continue
            events = self._poller.poll(interval * 1000.0)
            mask = 0
            for _, ev in events:
                mask |= ev
            hangup = bool(mask & (select.POLLHUP | select.POLLERR))
            data = b''
            if mask & select.POLLIN:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    pass
                except OSError:     # EIO: the host closed the port and nothing is left
                    if not hangup:
                        self.host_open = False
                        continue
            if data and not self.host_open:
                self._host_opened()
            if hangup:
                # What the host wrote before it closed the port is still received, as a UART
                # receives every byte sent: the DISARM a stopping bridge writes as it exits
                # (a loaded fresh-clone run read the hang-up first and left the board to its
                # watchdog, FAILSAFE).
                with self._lock:
                    if data:
                        self.model.receive(data)
                    out = self.model.step()
                if out and data:    # while it drains; a closed port's bytes go nowhere
                    self._write(out)
                if not data:
                    # Drained: the port is closed. POLLHUP stays set while it is: sleep rather
                    # than spin.
                    self.host_open = False
                    self._stop.wait(interval)
                continue
            if not self.host_open:
                self._host_opened()
            with self._lock:
                if data:
                    self.model.receive(data)
                out = self.model.step()
            if out:
                self._write(out)

    def _host_opened(self):
        self.host_open = True
        self.host_opens += 1
        if self.cfg.reset_on_open:
            with self._lock:
                self.model.reset(ResetCause.EXTERNAL)

    def _write(self, data):
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, OSError):
            written = 0
        if written < len(data):
            # A UART does not wait for a listener: what does not fit is lost.
            self.tx_dropped += 1

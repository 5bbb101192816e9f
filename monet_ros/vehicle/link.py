"""The serial port to the Arduino: exclusive open, a reader thread, reconnect with backoff.

SerialLink owns the port and the framing state; it reports READY only after the board's HELLO
(opening the port resets an Arduino through DTR) and refuses to write anything before that.
"""
from dataclasses import dataclass, field
import enum
import errno
import os
import stat
import threading
import time

import serial

from monet_ros.configio import field_internal as _internal, field_param as _param
from . import protocol


class LinkError(RuntimeError):
    """A serial port problem worth one clear line to the operator."""


class PortBusyError(LinkError):
    """The port is already held (exclusively) by another process."""


class PortOpenError(LinkError):
    """The port could not be opened (absent, no permission, not a serial device)."""


class PortRefusedError(LinkError):
    """The port is not a pseudo-terminal and the link may open only one (``require_pty``)."""


class LinkState(str, enum.Enum):
    """Where the link stands; only READY carries frames to and from the board."""

    CLOSED = 'closed'
    CONNECTING = 'connecting'  # port not open: waiting out the backoff before the next try
    WAITING_HELLO = 'waiting_hello'  # port open, board resetting: nothing is sent yet
    READY = 'ready'


@dataclass
class LinkConfig:
    """Port settings and the link's timeouts (docs/protocol.md, "Host behaviour").

    The serial_bridge node declares every field but the ``field_internal`` ones as a parameter
    of the same name: the defaults, descriptions and ranges here are the parameters' own.
    """

    port: str = field(default='/dev/ttyACM0', metadata=_param(
        'Serial device of the Arduino (a /dev/serial/by-id/... path survives re-enumeration)'))
    # Open only a pseudo-terminal (the simulator's virtual Arduino), never a real device:
    # checked, links resolved, before every open (a reconnect too).
    require_pty: bool = field(default=False, metadata=_param(
        'Refuse any port that is not a pseudo-terminal (up sim sets it: only the virtual '
        'Arduino, never a real board)'))
    baudrate: int = field(default=115200, metadata=_param(
        'Serial baud rate', (1200, 2000000)))
    # An Uno/Nano bootloader waits up to ~2 s after the DTR reset before the sketch says HELLO.
    hello_timeout_s: float = field(default=3.0, metadata=_param(
        'Reopen the port (resetting the board) when no HELLO comes within this', (0.1, 60.0)))
    # A ready board sends STATUS at 20 Hz; this long without a valid frame means it is gone or
    # hung, and reopening the port resets it.
    silence_timeout_s: float = field(default=1.0, metadata=_param(
        'Reopen the port when the board sends no valid frame for this long', (0.05, 60.0)))
    backoff_initial_s: float = field(default=0.1, metadata=_param(
        'First retry delay after an open failure or unplug (doubles up to backoff_max_s)',
        (0.001, 60.0)))
    backoff_max_s: float = field(default=5.0, metadata=_param(
        'Longest retry delay', (0.001, 600.0)))
    # At start-up, fail instead of retrying in the background when the port does not exist.
    fail_if_absent: bool = field(default=False, metadata=_param(
        'Exit at start-up when the port does not exist (else retry in the background)'))
    read_timeout_s: float = field(default=0.02, metadata=_internal(
        "pyserial's read timeout: how often the reader thread looks at the link's timeouts"))
    write_timeout_s: float = field(default=0.05, metadata=_internal(
        "pyserial's write timeout: a write that blocks longer fails (tx_timeouts)"))
    seq_window: int = field(default=1024, metadata=_internal(
        'The largest forward step of a received sequence number that is accepted '
        '(protocol.SequenceTracker)'))

    def __post_init__(self):
        for name in ('hello_timeout_s', 'silence_timeout_s', 'backoff_initial_s',
                     'backoff_max_s', 'read_timeout_s', 'write_timeout_s'):
            if not getattr(self, name) > 0:
                raise ValueError(f'link.{name} must be > 0, got {getattr(self, name)!r}')
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError('link.backoff_max_s must be >= link.backoff_initial_s')
        if not self.port:
            raise ValueError('link.port must name a serial device')


def is_pty(path):
    """Whether ``path`` (symbolic links resolved) is a pseudo-terminal slave, /dev/pts/N."""
    real = os.path.realpath(path)
    try:
        mode = os.stat(real).st_mode
    except OSError:
        return False
    return real.startswith('/dev/pts/') and stat.S_ISCHR(mode)


def check_port_allowed(cfg):
    """Raise PortRefusedError if ``cfg.require_pty`` and ``cfg.port`` is not a pseudo-terminal."""
    if cfg.require_pty and not is_pty(cfg.port):
        raise PortRefusedError(
            f'{cfg.port}: refused: not a pseudo-terminal ({os.path.realpath(cfg.port)}); with '
            'require_pty only the virtual Arduino of the simulator may be opened, never a real '
            'board')


def open_exclusive(cfg, serial_factory=serial.Serial):
    """Open ``cfg.port`` with an exclusive lock; PortBusyError / PortOpenError name the port.

    With ``cfg.require_pty`` a port that is not a pseudo-terminal is refused (PortRefusedError)
    before anything opens it.
    """
    check_port_allowed(cfg)
    try:
        return serial_factory(port=cfg.port, baudrate=cfg.baudrate, timeout=cfg.read_timeout_s,
                              write_timeout=cfg.write_timeout_s, exclusive=True)
    except serial.SerialException as exc:
        # pyserial reports a held flock() as errno EAGAIN/EWOULDBLOCK ("Could not exclusively
        # lock port ...").
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK) or 'exclusively lock' in str(exc):
            raise PortBusyError(
                f'{cfg.port}: port is already open in another process (exclusive lock held); '
                'is a second serial_bridge running on it?') from None
        raise PortOpenError(f'{cfg.port}: cannot open serial port: {exc}') from None
    except (OSError, ValueError) as exc:
        raise PortOpenError(f'{cfg.port}: cannot open serial port: {exc}') from None


class SerialLink:
    """The port, its reader thread and the frame sequence numbers of one host.

    ``on_frame(Frame)`` is called from the reader thread for the board's HELLO and, once READY,
    for every accepted frame; ``on_state(LinkState)`` on every state change. Neither is called
    with a lock held, so both may call ``send``.
    """

    COUNTERS = ('opens', 'open_failures', 'disconnects', 'hello_timeouts', 'silences', 'hellos',
                'board_resets', 'incompatible_hellos', 'frames_rx', 'dropped_not_ready',
                'seq_rejects', 'bytes_rx', 'frames_tx', 'bytes_tx', 'tx_not_ready', 'tx_errors',
                'tx_timeouts')

    def __init__(self, cfg, *, on_frame=None, on_state=None, clock=time.monotonic,
                 serial_factory=serial.Serial):
        self.cfg = cfg
        self.on_frame = on_frame
        self.on_state = on_state
        self.clock = clock
        self._serial_factory = serial_factory
        self._lock = threading.Lock()  # guards _serial, _state, _tx_seq, counters
        self._ready_cv = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread = None
        self._serial = None
        self._state = LinkState.CLOSED
        self._decoder = protocol.FrameDecoder(accept=protocol.BOARD_TO_HOST)
        self._rx_seq = protocol.SequenceTracker(window=cfg.seq_window)
        self._tx_seq = 0
        self._sync_pending = False
        self._opened_at = None
        self._last_rx = None
        self._backoff = cfg.backoff_initial_s
        self.counters = dict.fromkeys(self.COUNTERS, 0)
        self.hello = None
        self.last_error = None

    # ------------------------------------------------------------ public API

    @property
    def state(self):
        """The current ``LinkState``."""
        return self._state

    @property
    def ready(self):
        """Whether the board has said HELLO on the open port (frames may be sent)."""
        return self._state is LinkState.READY

    @property
    def port(self):
        """The configured port path."""
        return self.cfg.port

    def rx_errors(self):
        """Rejected received frames by kind (a copy)."""
        return dict(self._decoder.errors)

    def stats(self):
        """Counters, decoder errors and state as one flat dict, for diagnostics."""
        with self._lock:
            out = dict(self.counters)
        out.update({f'rx_err_{k}': v for k, v in self._decoder.errors.items()})
        out['state'] = self._state.value
        out['last_error'] = self.last_error or ''
        return out

    def start(self):
        """Open the port (PortBusyError at once if it is held) and start the reader thread.

        A port that cannot be opened for another reason is retried in the background with
        backoff, unless ``cfg.fail_if_absent``.
        """
        if self._thread is not None:
            raise RuntimeError('SerialLink.start() called twice')
        self._stop.clear()
        try:
            self._open()
        except (PortBusyError, PortRefusedError):
            raise
        except PortOpenError as exc:
            if self.cfg.fail_if_absent:
                raise
            self._note_open_failure(exc)
        self._thread = threading.Thread(target=self._run, name=f'serial-link {self.cfg.port}',
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self):
        """Stop the reader thread and close the port; safe to call more than once."""
        self._stop.set()
        with self._lock:
            ser = self._serial
        if ser is not None:
            try:
                ser.cancel_read()  # wakes a read blocked in select()
            except Exception:  # a port that is already broken needs no wake-up
                pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close()
        self._set_state(LinkState.CLOSED)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def wait_ready(self, timeout):
        """Block until READY or ``timeout`` seconds pass; return whether READY."""
        with self._ready_cv:
            return self._ready_cv.wait_for(lambda: self._state is LinkState.READY, timeout)

    def send(self, message):
        """Encode ``message`` with the next sequence number and write it; return success.

        Returns False without writing unless READY: nothing reaches a board that has not said
        HELLO since the port was (re)opened.
        """
        with self._lock:
            ser = self._serial
            if self._state is not LinkState.READY or ser is None:
                self.counters['tx_not_ready'] += 1
                return False
            data = protocol.encode_frame(message, self._tx_seq)
            # A sequence number is spent even if the write fails, so it never names two frames.
            self._tx_seq = (self._tx_seq + 1) % protocol.SEQ_MODULUS
            if self._sync_pending:
                # A leading delimiter ends whatever partial frame the board may hold.
                data = bytes([protocol.DELIMITER]) + data
                self._sync_pending = False
            try:
                ser.write(data)
            except serial.SerialTimeoutException:
                self.counters['tx_timeouts'] += 1
                return False
            except (serial.SerialException, OSError) as exc:
                # The reader thread sees the same fault on its next read and reconnects.
                self.counters['tx_errors'] += 1
                self.last_error = f'{self.cfg.port}: write failed: {exc}'
                return False
            self.counters['frames_tx'] += 1
            self.counters['bytes_tx'] += len(data)
            return True

    # ------------------------------------------------------------ internals

    def _set_state(self, state):
        with self._lock:
            if state is self._state:
                return
            self._state = state
            self._ready_cv.notify_all()
        if self.on_state is not None:
            self.on_state(state)

    def _open(self):
        ser = open_exclusive(self.cfg, self._serial_factory)
        try:
            # Bytes from before the reset (old session, bootloader) are not ours to parse.
            ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        with self._lock:
            self._serial = ser
            self._decoder.reset()
            self._rx_seq.reset()
            self._opened_at = self.clock()
            self._last_rx = None
            self.counters['opens'] += 1
        self._set_state(LinkState.WAITING_HELLO)

    def _close(self):
        with self._lock:
            ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _note_open_failure(self, exc):
        # The error and the state first, the counter last (here, in _drop and on HELLO): whoever
        # sees a count change sees what it counts.
        self.last_error = str(exc)
        self._set_state(LinkState.CONNECTING)
        with self._lock:
            self.counters['open_failures'] += 1

    def _drop(self, counter, why):
        """Close the port after a fault and go back to CONNECTING (the backoff applies)."""
        self.last_error = f'{self.cfg.port}: {why}'
        self._close()
        self._set_state(LinkState.CONNECTING)
        with self._lock:
            self.counters[counter] += 1

    def _run(self):
        while not self._stop.is_set():
            with self._lock:
                ser = self._serial
            if ser is None:
                if self._stop.wait(self._backoff):
                    break
                self._backoff = min(self._backoff * 2.0, self.cfg.backoff_max_s)
                try:
                    self._open()
                except LinkError as exc:
                    self._note_open_failure(exc)
                continue
            try:
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial reading a port closed under it by stop().
                if self._stop.is_set():
                    break
                self._drop('disconnects', f'device lost ({exc})')
                continue
            if data:
                with self._lock:
                    self.counters['bytes_rx'] += len(data)
                self._handle_bytes(ser, data)
            self._check_timeouts()

    def _check_timeouts(self):
        now = self.clock()
        state = self._state
        if state is LinkState.WAITING_HELLO and self._opened_at is not None \
                and now - self._opened_at > self.cfg.hello_timeout_s:
            # Reopening pulses DTR again, which resets a board that missed the first one.
            self._drop('hello_timeouts',
                       f'no HELLO within {self.cfg.hello_timeout_s:g} s of opening the port')
        elif state is LinkState.READY and self._last_rx is not None \
                and now - self._last_rx > self.cfg.silence_timeout_s:
            self._drop('silences',
                       f'no valid frame from the board for {self.cfg.silence_timeout_s:g} s')

    def _handle_bytes(self, ser, data):
        for frame in self._decoder.feed(data):
            if frame.type is protocol.FrameType.HELLO:
                if self._handle_hello(ser, frame):
                    # The rest of this chunk was flushed along with the input buffer.
                    return
                continue
            if self._state is not LinkState.READY:
                with self._lock:
                    self.counters['dropped_not_ready'] += 1
                continue
            if not self._rx_seq.accept(frame.seq):
                with self._lock:
                    self.counters['seq_rejects'] += 1
                continue
            with self._lock:
                self.counters['frames_rx'] += 1
                self._last_rx = self.clock()
            if self.on_frame is not None:
                self.on_frame(frame)

    def _handle_hello(self, ser, frame):
        hello = frame.message
        if hello.protocol_version != protocol.PROTOCOL_VERSION:
            self.last_error = (f'{self.cfg.port}: board speaks protocol version '
                               f'{hello.protocol_version}, this host speaks '
                               f'{protocol.PROTOCOL_VERSION}; not arming (reflash the firmware)')
            with self._lock:
                self.counters['incompatible_hellos'] += 1
            return False
        was_ready = self._state is LinkState.READY
        try:
            ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        with self._lock:
            # Not resync: that would drop the first whole frame whenever the flush fell between
            # frames. A frame cut by the flush is counted once as an error instead.
            self._decoder.reset()
            # HELLO opens a new board session: its sequence numbers start again.
            self._rx_seq.reset()
            self._rx_seq.accept(frame.seq)
            self._sync_pending = True
            self._last_rx = self.clock()
            self._backoff = self.cfg.backoff_initial_s
            self.hello = hello
        self.last_error = None
        if self.on_frame is not None:
            self.on_frame(frame)
        self._set_state(LinkState.READY)
        with self._lock:
            self.counters['hellos'] += 1
            if was_ready:
                self.counters['board_resets'] += 1
        return True

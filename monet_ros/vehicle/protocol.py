"""The host <-> Arduino wire protocol: bytes in, values out (no I/O). Spec: docs/protocol.md.

A frame is ``COBS(type u8 | seq u16 LE | payload | crc u16 LE) + 0x00``; the CRC is
CRC-16/CCITT-FALSE over type, seq and payload. Every multi-byte field is little-endian.
"""
import dataclasses
from dataclasses import dataclass
import enum
import math
import numbers
import struct
from typing import ClassVar

PROTOCOL_VERSION = 1
DELIMITER = 0x00
HEADER_LEN = 3  # type u8 + seq u16
CRC_LEN = 2
# Largest decoded frame any version-1 type can have, with room for growth; anything longer
# between two delimiters is line noise and is dropped without buffering it.
MAX_FRAME_LEN = 64
# COBS adds one code byte per started block of 254: 64 -> 65 (docs/protocol.md, section 2).
MAX_ENCODED_LEN = MAX_FRAME_LEN + MAX_FRAME_LEN // 254 + 1

COMMAND_SCALE = 1000  # a normalised command of 1.0 travels as 1000
NEUTRAL_US = 1500
HALF_RANGE_US = 500

# The decoder's error kinds, in the order the checks run (docs/protocol.md, "Receiving").
ERROR_KINDS = ('cobs', 'length', 'crc', 'type', 'value')


class ProtocolError(ValueError):
    """Base class of every protocol error."""


class EncodeError(ProtocolError):
    """A value that may not be put on the wire (non-finite, out of range, wrong type)."""


class CobsError(ProtocolError):
    """Bytes that are not a valid COBS encoding."""


class FrameError(ProtocolError):
    """A received frame that was rejected; ``kind`` is one of ``ERROR_KINDS``."""

    def __init__(self, kind, message):
        super().__init__(f'{kind}: {message}')
        self.kind = kind


class FrameType(enum.IntEnum):
    """Frame type byte; the high bit says the direction (0 host->board, 1 board->host)."""

    COMMAND = 0x01
    ARM = 0x02
    DISARM = 0x03
    HEARTBEAT = 0x04
    HELLO = 0x81
    STATUS = 0x82


class Mode(enum.IntEnum):
    """The board's mode as reported in STATUS."""

    DISARMED = 0
    ARMED = 1
    RC_OVERRIDE = 2
    FAILSAFE = 3


class ResetCause(enum.IntEnum):
    """Why the board last reset (from the AVR's MCUSR), as reported in HELLO."""

    UNKNOWN = 0
    POWER_ON = 1
    EXTERNAL = 2  # reset pin, which is what the host's DTR pulse drives
    BROWN_OUT = 3
    WATCHDOG = 4  # the MCU's hardware watchdog, not the link watchdog
    SOFTWARE = 5


# HELLO flag bits: how the board maps commands to pulse widths, so the host can read RC pulses.
FLAG_STEERING_REVERSED = 0x01
FLAG_THROTTLE_REVERSED = 0x02

HOST_TO_BOARD = frozenset({FrameType.COMMAND, FrameType.ARM, FrameType.DISARM,
                           FrameType.HEARTBEAT})
BOARD_TO_HOST = frozenset({FrameType.HELLO, FrameType.STATUS})

_INT_RANGES = {'B': (0, 0xFF), 'H': (0, 0xFFFF), 'I': (0, 0xFFFFFFFF), 'h': (-0x8000, 0x7FFF)}


def _check_int(name, value, lo, hi):
    # bool is an int in Python, but True as a PWM width is always a bug.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise EncodeError(f'{name} must be an integer, got {value!r}')
    if not lo <= value <= hi:
        raise EncodeError(f'{name} = {value} is outside [{lo}, {hi}]')


class _Message:
    """Common behaviour: a fixed little-endian struct layout checked on construction."""

    TYPE: ClassVar[FrameType]
    # (field name, struct code) in wire order; the struct is '<' + codes.
    LAYOUT: ClassVar[tuple] = ()

    def __post_init__(self):
        for name, code in self.LAYOUT:
            lo, hi = _INT_RANGES[code]
            _check_int(f'{type(self).__name__}.{name}', getattr(self, name), lo, hi)
        self._check()

    def _check(self):
        """Type-specific range checks beyond the struct's own limits."""

    @classmethod
    def struct(cls):
        """Return the ``struct.Struct`` of this type's payload."""
        return struct.Struct('<' + ''.join(code for _, code in cls.LAYOUT))

    def pack(self):
        """Return the payload bytes (no header, no CRC)."""
        return self.struct().pack(*(getattr(self, name) for name, _ in self.LAYOUT))

    @classmethod
    def unpack(cls, payload):
        """Build the message from its payload bytes; raises EncodeError on invalid values."""
        return cls(*cls.struct().unpack(payload))

    def fields(self):
        """Field values as a plain dict (enums as their names), for JSON and logs."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.name if isinstance(v, enum.Enum) else v
        return out


@dataclass(frozen=True)
class Command(_Message):
    """Host -> board: steering and throttle in thousandths of full scale, each in [-1000, 1000].

    Steering + = left (REP-103), throttle + = forward. The board maps them to pulse widths
    (``command_to_us``); an out-of-range value is refused, never clipped.
    """

    TYPE: ClassVar[FrameType] = FrameType.COMMAND
    LAYOUT: ClassVar[tuple] = (('steering', 'h'), ('throttle', 'h'))

    steering: int
    throttle: int

    def _check(self):
        for name in ('steering', 'throttle'):
            _check_int(f'Command.{name}', getattr(self, name), -COMMAND_SCALE, COMMAND_SCALE)

    @classmethod
    def from_normalised(cls, steering, throttle):
        """Build the command for normalised values; EncodeError if non-finite or outside [-1, 1].

        Rounds to the nearest thousandth (ties to even); 1.0000001 is refused, not clipped.
        """
        for name, v in (('steering', steering), ('throttle', throttle)):
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise EncodeError(f'{name} must be a real number, got {v!r}')
            if not math.isfinite(v):
                raise EncodeError(f'{name} is not finite ({v!r})')
            if not -1.0 <= v <= 1.0:
                raise EncodeError(f'{name} = {v!r} is outside [-1, 1]')
        return cls(int(round(float(steering) * COMMAND_SCALE)),
                   int(round(float(throttle) * COMMAND_SCALE)))

    @property
    def normalised(self):
        """``(steering, throttle)`` as floats in [-1, 1]."""
        return self.steering / COMMAND_SCALE, self.throttle / COMMAND_SCALE

    @property
    def is_neutral(self):
        """Whether both channels are zero."""
        return self.steering == 0 and self.throttle == 0


NEUTRAL_COMMAND = Command(0, 0)


@dataclass(frozen=True)
class Arm(_Message):
    """Host -> board: start arming; the board arms after N further consecutive valid frames.

    ``session`` echoes the board session number of the board's last HELLO: an ARM from
    another session (a recording, a host that missed a HELLO) is rejected as a ``value`` error.
    """

    TYPE: ClassVar[FrameType] = FrameType.ARM
    LAYOUT: ClassVar[tuple] = (('session', 'H'),)

    session: int


@dataclass(frozen=True)
class Disarm(_Message):
    """Host -> board: disarm now (neutral output until armed again)."""

    TYPE: ClassVar[FrameType] = FrameType.DISARM


@dataclass(frozen=True)
class Heartbeat(_Message):
    """Host -> board: keeps the link watchdog fed without commanding anything."""

    TYPE: ClassVar[FrameType] = FrameType.HEARTBEAT


@dataclass(frozen=True)
class Hello(_Message):
    """Board -> host, at every board session start (reset, watchdog gap): who and how it is."""

    TYPE: ClassVar[FrameType] = FrameType.HELLO
    LAYOUT: ClassVar[tuple] = (
        ('protocol_version', 'B'), ('fw_major', 'B'), ('fw_minor', 'B'), ('fw_patch', 'B'),
        ('board_id', 'I'), ('reset_cause', 'B'), ('watchdog_ms', 'H'), ('arm_frames', 'B'),
        ('flags', 'B'), ('session', 'H'))

    protocol_version: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    board_id: int
    reset_cause: ResetCause
    watchdog_ms: int
    arm_frames: int
    flags: int
    # A number the board has not used before, new at every reset and every watchdog gap.
    session: int

    def _check(self):
        try:
            object.__setattr__(self, 'reset_cause', ResetCause(self.reset_cause))
        except ValueError:
            raise EncodeError(
                f'Hello.reset_cause {self.reset_cause} is not a known cause') from None
        if self.flags & ~(FLAG_STEERING_REVERSED | FLAG_THROTTLE_REVERSED):
            raise EncodeError(f'Hello.flags 0x{self.flags:02x} has undefined bits set')
        if self.arm_frames < 1 or self.watchdog_ms < 1:
            raise EncodeError('Hello.arm_frames and Hello.watchdog_ms must be >= 1')

    @property
    def firmware_version(self):
        """``'major.minor.patch'``."""
        return f'{self.fw_major}.{self.fw_minor}.{self.fw_patch}'


@dataclass(frozen=True)
class Status(_Message):
    """Board -> host, periodically: mode, the pulses being output, the RC receiver, counters.

    Pulse widths are microseconds; an RC width of 0 means no valid pulse from the receiver.
    Counters are u16 and wrap; the host computes differences modulo 2**16.
    """

    TYPE: ClassVar[FrameType] = FrameType.STATUS
    LAYOUT: ClassVar[tuple] = (
        ('mode', 'B'), ('arm_progress', 'B'), ('steering_us', 'H'), ('throttle_us', 'H'),
        ('rc_steering_us', 'H'), ('rc_throttle_us', 'H'), ('last_host_seq', 'H'),
        ('frames_ok', 'H'), ('err_cobs', 'H'), ('err_length', 'H'), ('err_crc', 'H'),
        ('err_type', 'H'), ('err_value', 'H'), ('err_seq', 'H'), ('watchdog_trips', 'H'),
        ('uptime_ms', 'I'))

    mode: Mode
    arm_progress: int
    steering_us: int
    throttle_us: int
    rc_steering_us: int
    rc_throttle_us: int
    last_host_seq: int
    frames_ok: int
    err_cobs: int
    err_length: int
    err_crc: int
    err_type: int
    err_value: int
    err_seq: int
    watchdog_trips: int
    uptime_ms: int

    def _check(self):
        try:
            object.__setattr__(self, 'mode', Mode(self.mode))
        except ValueError:
            raise EncodeError(f'Status.mode {self.mode} is not a known mode') from None


MESSAGE_TYPES = {cls.TYPE: cls for cls in (Command, Arm, Disarm, Heartbeat, Hello, Status)}


@dataclass(frozen=True)
class Frame:
    """One accepted frame: its sequence number and decoded message."""

    seq: int
    message: _Message

    @property
    def type(self):
        """The frame's ``FrameType``."""
        return self.message.TYPE


# ---------------------------------------------------------------- CRC-16/CCITT-FALSE

def _crc_table():
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data, crc=0xFFFF):
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0.

    ``crc16_ccitt_false(b'123456789') == 0x29B1``. ``crc`` continues a running CRC.
    """
    for byte in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]
    return crc


# ---------------------------------------------------------------- COBS

def cobs_encode(data):
    """COBS-encode ``data``: the result has no 0x00 byte and is 1 + len//254 bytes longer at most.

    Canonical form: a block of 254 data bytes at the very end gets no empty block after it.
    """
    data = bytes(data)
    out = bytearray([0])
    code_at = 0
    code = 1
    for i, byte in enumerate(data):
        if byte:
            out.append(byte)
            code += 1
        if not byte or code == 0xFF:
            out[code_at] = code
            code = 1
            # A full block that ends the input needs no further (empty) block.
            if not byte or i + 1 < len(data):
                code_at = len(out)
                out.append(0)
            else:
                code_at = None
    if code_at is not None:
        out[code_at] = code
    return bytes(out)


def cobs_decode(data):
    """Decode one COBS block sequence (without the delimiter); CobsError if it is malformed."""
    data = bytes(data)
    if not data:
        raise CobsError('empty input')
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError(f'zero byte at offset {i}')
        end = i + code
        if end > n:
            raise CobsError(f'block at offset {i} claims {code - 1} bytes, only {n - i - 1} left')
        block = data[i + 1:end]
        if 0 in block:
            raise CobsError(f'zero byte inside the block at offset {i}')
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------- frames

def _check_seq(seq):
    _check_int('seq', seq, 0, 0xFFFF)


def frame_body(message, seq):
    """Return the unencoded frame ``type | seq | payload | crc`` (what COBS encodes)."""
    if not isinstance(message, _Message):
        raise EncodeError(f'not a protocol message: {message!r}')
    _check_seq(seq)
    body = struct.pack('<BH', int(message.TYPE), seq) + message.pack()
    return body + struct.pack('<H', crc16_ccitt_false(body))


def encode_frame(message, seq):
    """Return the bytes to write for ``message`` with sequence ``seq``, delimiter included."""
    return cobs_encode(frame_body(message, seq)) + bytes([DELIMITER])


def parse_body(body, accept=None):
    """Check and parse an unencoded frame body; FrameError(kind) on any problem."""
    if len(body) < HEADER_LEN + CRC_LEN:
        raise FrameError('length', f'{len(body)} bytes, a frame has at least '
                                   f'{HEADER_LEN + CRC_LEN}')
    if len(body) > MAX_FRAME_LEN:
        raise FrameError('length', f'{len(body)} bytes, the limit is {MAX_FRAME_LEN}')
    (crc,) = struct.unpack_from('<H', body, len(body) - CRC_LEN)
    expected = crc16_ccitt_false(body[:-CRC_LEN])
    if crc != expected:
        raise FrameError('crc', f'received 0x{crc:04x}, computed 0x{expected:04x}')
    type_code, seq = struct.unpack_from('<BH', body, 0)
    try:
        ftype = FrameType(type_code)
    except ValueError:
        raise FrameError('type', f'unknown frame type 0x{type_code:02x}') from None
    if accept is not None and ftype not in accept:
        raise FrameError('type', f'{ftype.name} is not accepted in this direction')
    cls = MESSAGE_TYPES[ftype]
    payload = body[HEADER_LEN:-CRC_LEN]
    if len(payload) != cls.struct().size:
        raise FrameError('length', f'{ftype.name} payload is {len(payload)} bytes, '
                                   f'expected {cls.struct().size}')
    try:
        message = cls.unpack(payload)
    except EncodeError as exc:
        raise FrameError('value', str(exc)) from None
    return Frame(seq=seq, message=message)


def decode_frame(encoded, accept=None):
    """Decode one encoded frame (no trailing delimiter); FrameError(kind) on any problem."""
    if len(encoded) > MAX_ENCODED_LEN:
        raise FrameError('length', f'{len(encoded)} encoded bytes, the limit is '
                                   f'{MAX_ENCODED_LEN}')
    try:
        body = cobs_decode(encoded)
    except CobsError as exc:
        raise FrameError('cobs', str(exc)) from None
    return parse_body(body, accept)


class FrameDecoder:
    """Streaming receiver: feed it arbitrary byte chunks, get back whole valid frames.

    Rejected frames are counted in ``errors`` by kind and never raise. The optional callbacks
    ``on_frame(Frame)`` and ``on_error(FrameError)`` see frames and rejections interleaved in
    stream order (arming on the board depends on that order). Empty frames (two delimiters in a
    row) are how a sender resynchronises a receiver; they are counted in ``empty``, not as errors.
    """

    def __init__(self, *, accept=None, on_frame=None, on_error=None):
        self.accept = frozenset(accept) if accept is not None else None
        self.on_frame = on_frame
        self.on_error = on_error
        self.errors = dict.fromkeys(ERROR_KINDS, 0)
        self.frames_ok = 0
        self.empty = 0
        self._buf = bytearray()
        self._discarding = False

    @property
    def error_total(self):
        """Sum of all rejected frames."""
        return sum(self.errors.values())

    def reset(self, *, resync=False):
        """Drop any partial frame; with ``resync`` also drop bytes up to the next delimiter.

        Use ``resync`` after flushing a stream mid-frame, so the tail is not counted as noise.
        """
        self._buf.clear()
        self._discarding = bool(resync)

    def _reject(self, err):
        self.errors[err.kind] += 1
        if self.on_error is not None:
            self.on_error(err)

    def feed(self, chunk):
        """Consume ``chunk`` (bytes-like) and return the list of frames completed by it."""
        frames = []
        data = bytes(chunk)
        start = 0
        while start < len(data):
            end = data.find(DELIMITER, start)
            stop = len(data) if end < 0 else end
            if not self._discarding:
                if len(self._buf) + stop - start > MAX_ENCODED_LEN:
                    # Too long for any frame: count it once, skip to the next delimiter.
                    self._discarding = True
                    self._buf.clear()
                    self._reject(FrameError(
                        'length', f'no delimiter within {MAX_ENCODED_LEN} bytes'))
                else:
                    self._buf += data[start:stop]
            if end < 0:
                break
            start = end + 1
            if self._discarding:
                self._discarding = False
                continue
            encoded = bytes(self._buf)
            self._buf.clear()
            if not encoded:
                self.empty += 1
                continue
            try:
                frame = decode_frame(encoded, self.accept)
            except FrameError as err:
                self._reject(err)
                continue
            self.frames_ok += 1
            frames.append(frame)
            if self.on_frame is not None:
                self.on_frame(frame)
        return frames


# ---------------------------------------------------------------- sequence numbers

SEQ_MODULUS = 0x10000
SEQ_HALF = SEQ_MODULUS // 2


class SequenceTracker:
    """Accepts a frame's u16 sequence number only if it moves forward within ``window``.

    With ``d = (seq - last) mod 2**16``: ``1 <= d <= window`` is accepted (so 65535 -> 0 is a
    normal step); ``d == 0`` is a repeat; ``d >= 2**15`` is stale (behind); anything else is a
    jump too far ahead. The first number after ``reset()`` is always accepted. Receivers reset
    the tracker when the peer starts a new session (HELLO, or a watchdog gap), so a sender that
    restarted at 0 is never locked out for longer than that.
    """

    VERDICTS = ('ok', 'repeat', 'stale', 'jump')

    def __init__(self, *, window=1024):
        if not 1 <= int(window) < SEQ_HALF:
            raise ValueError(f'sequence window {window} must be in [1, {SEQ_HALF - 1}]')
        self.window = int(window)
        self.last = None
        self.counts = dict.fromkeys(self.VERDICTS, 0)

    def reset(self):
        """Forget the last number: the next one starts a new session."""
        self.last = None

    def classify(self, seq):
        """Return the verdict for ``seq`` without changing any state."""
        _check_seq(seq)
        if self.last is None:
            return 'ok'
        d = (seq - self.last) % SEQ_MODULUS
        if d == 0:
            return 'repeat'
        if d >= SEQ_HALF:
            return 'stale'
        if d > self.window:
            return 'jump'
        return 'ok'

    def accept(self, seq):
        """Record ``seq`` if it is acceptable; return whether it was."""
        verdict = self.classify(seq)
        self.counts[verdict] += 1
        if verdict == 'ok':
            self.last = seq
            return True
        return False

    @property
    def rejected(self):
        """How many numbers were rejected since construction."""
        return self.counts['repeat'] + self.counts['stale'] + self.counts['jump']


# ---------------------------------------------------------------- pulse widths

def command_to_us(value, *, reversed_=False):
    """Pulse width in microseconds for a command value in [-1000, 1000] (the firmware's map).

    ``1500 + value / 2`` with C integer division (truncation toward zero); reversed channels
    negate the value first. 1000 -> 2000 us, -1000 -> 1000 us, 0 -> 1500 us.
    """
    _check_int('command value', value, -COMMAND_SCALE, COMMAND_SCALE)
    if reversed_:
        value = -value
    magnitude = abs(value) * HALF_RANGE_US // COMMAND_SCALE
    return NEUTRAL_US + (magnitude if value >= 0 else -magnitude)


def us_to_normalised(pulse_us, *, reversed_=False):
    """Return a pulse width as a normalised value (1000 us -> -1, 2000 us -> +1); None for 0."""
    if pulse_us == 0:
        return None
    value = (pulse_us - NEUTRAL_US) / HALF_RANGE_US
    return -value if reversed_ else value


# ---------------------------------------------------------------- golden frames

def _golden_messages():
    """Return the fixed frames of test/data/golden_frames.json as (name, seq, message)."""
    hello = Hello(protocol_version=PROTOCOL_VERSION, fw_major=0, fw_minor=1, fw_patch=0,
                  board_id=0x4D4F4E45, reset_cause=ResetCause.EXTERNAL, watchdog_ms=250,
                  arm_frames=5, flags=0, session=0x1234)
    status = Status(mode=Mode.ARMED, arm_progress=5, steering_us=1750, throttle_us=1600,
                    rc_steering_us=1500, rc_throttle_us=1500, last_host_seq=0x1234,
                    frames_ok=65535, err_cobs=0, err_length=1, err_crc=2, err_type=3,
                    err_value=4, err_seq=5, watchdog_trips=6, uptime_ms=123456789)
    return [
        ('command_neutral_seq0', 0, Command(0, 0)),
        ('command_full_left_forward', 1, Command(1000, 1000)),
        ('command_full_right_reverse', 2, Command(-1000, -1000)),
        ('command_mixed', 0x0100, Command(500, -250)),
        ('command_seq_wrap', 0xFFFF, Command(1, -1)),
        ('arm', 3, Arm(session=0x1234)),
        ('arm_session_zero', 9, Arm(session=0)),
        ('disarm', 4, Disarm()),
        ('heartbeat', 5, Heartbeat()),
        ('hello', 0, hello),
        ('hello_reversed_power_on', 7, dataclasses.replace(
            hello, reset_cause=ResetCause.POWER_ON, board_id=1,
            flags=FLAG_STEERING_REVERSED | FLAG_THROTTLE_REVERSED, session=0xFFFF)),
        ('status_armed', 42, status),
        ('status_failsafe_no_rc', 0x8000, dataclasses.replace(
            status, mode=Mode.FAILSAFE, arm_progress=0, steering_us=1500, throttle_us=1500,
            rc_steering_us=0, rc_throttle_us=0, uptime_ms=0)),
        ('status_rc_override', 43, dataclasses.replace(
            status, mode=Mode.RC_OVERRIDE, steering_us=1000, throttle_us=2000,
            rc_steering_us=1000, rc_throttle_us=2000)),
    ]


def golden_frames():
    """Return the golden-frame records: name, type, code, seq, fields, body hex, crc, hex."""
    records = []
    for name, seq, message in _golden_messages():
        body = frame_body(message, seq)
        records.append({
            'name': name,
            'type': message.TYPE.name,
            'type_code': int(message.TYPE),
            'seq': seq,
            'fields': message.fields(),
            'body_hex': body.hex(),
            'crc': f'0x{struct.unpack_from("<H", body, len(body) - 2)[0]:04x}',
            'hex': encode_frame(message, seq).hex(),
        })
    return records


def message_from_fields(type_name, fields):
    """Rebuild a message from a golden record's ``type`` and ``fields`` (enum names allowed)."""
    cls = MESSAGE_TYPES[FrameType[type_name]]
    kwargs = dict(fields)
    if cls is Hello:
        kwargs['reset_cause'] = ResetCause[kwargs['reset_cause']]
    if cls is Status:
        kwargs['mode'] = Mode[kwargs['mode']]
    return cls(**kwargs)


if __name__ == '__main__':
    import json
    import sys

    # ``python -m monet_ros.vehicle.protocol > test/data/golden_frames.json`` regenerates it.
    json.dump(golden_frames(), sys.stdout, indent=1)
    sys.stdout.write('\n')

"""The firmware's C core (firmware/monet_nano), compiled for the host with the system C compiler.

It must speak test/data/golden_frames.json byte for byte, reject every single- and double-bit
flip of those frames, agree with protocol.py on 150,000 fuzzed inputs, and behave like the
virtual Arduino (monet_ros/vehicle/virtual_arduino.py): the same scenarios, driven into both on
the same millisecond clock, give the same outputs and the same transmitted bytes.
"""
import ctypes
from fractions import Fraction
import json
import pathlib
import random
import re
import struct

import firmware_harness as fh
import pytest

from monet_ros.vehicle import protocol as p
from monet_ros.vehicle.protocol import Mode, ResetCause
from monet_ros.vehicle.virtual_arduino import FirmwareModel, VirtualArduinoConfig

GOLDEN = pathlib.Path(__file__).resolve().parent / 'data' / 'golden_frames.json'
CALIBRATION = (fh.FIRMWARE / 'monet_nano' / 'calibration.h').read_text()
FW_VERSION = tuple(int(re.search(rf'#define MONET_FW_{part} (\d+)', CALIBRATION).group(1))
                   for part in ('MAJOR', 'MINOR', 'PATCH'))
KINDS = {1: 'cobs', 2: 'length', 3: 'crc', 4: 'type', 5: 'value'}
BOTH = 0x03


@pytest.fixture(scope='module')
def core(tmp_path_factory):
    fh.require_tools()
    return fh.build_core(tmp_path_factory.mktemp('fwcore'))


def _fields(message):
    """A message's fields in wire order as uint32 (signed as two's complement)."""
    return [int(getattr(message, name)) & 0xFFFFFFFF for name, _ in message.LAYOUT]


def c_encode(core, message, seq):
    fields = (ctypes.c_uint32 * 16)(*_fields(message))
    out = (ctypes.c_uint8 * 80)()
    n = core.monet_encode(int(message.TYPE), seq, fields, out)
    return bytes(out[:n])


def c_decode(core, encoded, accept=BOTH):
    """(kind, None) for a rejected frame, ('ok', Frame) for an accepted one."""
    buf = fh.u8_array(encoded)
    ftype = ctypes.c_uint8()
    seq = ctypes.c_uint16()
    fields = (ctypes.c_uint32 * 16)()
    err = core.monet_decode(buf, len(encoded), accept, ctypes.byref(ftype), ctypes.byref(seq),
                            fields)
    if err:
        return KINDS[err], None
    cls = p.MESSAGE_TYPES[p.FrameType(ftype.value)]
    values = [(v - (1 << 32)) if (code == 'h' and v >= 1 << 31) else v
              for v, (_, code) in zip(fields, cls.LAYOUT)]
    return 'ok', p.Frame(seq=seq.value, message=cls(*values))


def py_decode(encoded):
    try:
        return 'ok', p.decode_frame(encoded)
    except p.FrameError as err:
        return err.kind, None


def _golden():
    return json.loads(GOLDEN.read_text())


# ---------------------------------------------------------------- CRC, COBS, golden frames

@pytest.mark.slow
def test_crc_and_cobs_known_answers(core):
    """CRC check value 0x29B1; the published COBS examples, both ways."""
    data = b'123456789'
    assert core.monet_crc16(fh.u8_array(data), len(data)) == 0x29B1
    cases = [('00', '0101'), ('11220033', '0311220233'), ('11000000', '0211010101'),
             (bytes(range(1, 255)).hex(), 'ff' + bytes(range(1, 255)).hex()),
             (bytes(range(1, 256)).hex(), 'ff' + bytes(range(1, 255)).hex() + '02ff')]
    for raw, enc in cases:
        raw, enc = bytes.fromhex(raw), bytes.fromhex(enc)
        out = (ctypes.c_uint8 * 300)()
        n = core.monet_cobs_encode(fh.u8_array(raw), len(raw), out)
        assert bytes(out[:n]) == enc
        n = core.monet_cobs_decode(fh.u8_array(enc), len(enc), out)
        assert bytes(out[:n]) == raw
    for bad in ('', '00', '0311', '021100'):
        bad = bytes.fromhex(bad)
        assert core.monet_cobs_decode(fh.u8_array(bad), len(bad), (ctypes.c_uint8 * 8)()) == -1


def test_payload_sizes_match_protocol_py(core):
    """Every type's payload length is protocol.py's (and so the doc's table)."""
    for ftype, cls in p.MESSAGE_TYPES.items():
        assert core.monet_payload_len(int(ftype)) == cls.struct().size, ftype.name
    assert core.monet_payload_len(0x7E) == 0


def test_every_golden_frame_both_ways(core):
    """Fields -> the golden bytes, and the golden bytes -> the fields, in C."""
    records = _golden()
    assert {r['type'] for r in records} == {t.name for t in p.FrameType}
    for rec in records:
        message = p.message_from_fields(rec['type'], rec['fields'])
        assert c_encode(core, message, rec['seq']).hex() == rec['hex'], rec['name']
        kind, frame = c_decode(core, bytes.fromhex(rec['hex'])[:-1])
        assert kind == 'ok', rec['name']
        assert frame.seq == rec['seq'] and frame.message.fields() == rec['fields'], rec['name']


def test_encoder_refuses_what_protocol_py_refuses(core):
    """Out-of-range values give no bytes at all (never a clipped frame)."""
    fields = (ctypes.c_uint32 * 16)(1001 & 0xFFFFFFFF, 0)
    assert core.monet_encode(0x01, 1, fields, (ctypes.c_uint8 * 80)()) == 0
    fields = (ctypes.c_uint32 * 16)(*([9] + [0] * 15))
    assert core.monet_encode(0x82, 1, fields, (ctypes.c_uint8 * 80)()) == 0
    assert core.monet_encode(0x7E, 1, fields, (ctypes.c_uint8 * 80)()) == 0


def test_every_single_and_double_bit_flip_is_rejected(core):
    """All 1- and 2-bit errors of every golden frame (delimiter included) are rejected."""
    total = [0, 0, 0, 0]
    for rec in _golden():
        frame = bytes.fromhex(rec['hex'])
        counts = (ctypes.c_uint32 * 4)()
        core.mh_flips(fh.u8_array(frame), len(frame), counts)
        bits = 8 * len(frame)
        assert counts[0] == bits and counts[1] == bits * (bits - 1) // 2, rec['name']
        assert (counts[2], counts[3]) == (0, 0), rec['name']
        total = [a + b for a, b in zip(total, counts)]
    print(f'\nC core bit flips: {total[0]} single, {total[1]} double, all rejected')
    assert total[1] > 100_000


def _fuzz_inputs(rng):
    """100,000 random byte strings, then 50,000 frames with a valid CRC and random contents."""
    for _ in range(100_000):
        yield bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
    golden = [bytes.fromhex(r['hex'])[:-1] for r in _golden()]
    for i in range(50_000):
        if i % 2:
            ftype = rng.choice([0x01, 0x02, 0x03, 0x04, 0x81, 0x82, rng.randrange(256)])
            size = p.MESSAGE_TYPES[ftype].struct().size if ftype in p.MESSAGE_TYPES else 0
            size = max(0, size + rng.choice([0, 0, 0, -1, 1, rng.randrange(-5, 60)]))
            body = bytes([ftype]) + bytes(rng.randrange(256) for _ in range(2 + size))
            yield p.cobs_encode(body + struct.pack('<H', p.crc16_ccitt_false(body)))
        else:
            frame = bytearray(rng.choice(golden))
            for _ in range(rng.randrange(1, 4)):
                op = rng.randrange(3)
                at = rng.randrange(len(frame) + 1)
                if op == 0 and frame:
                    frame[min(at, len(frame) - 1)] = rng.randrange(256)
                elif op == 1:
                    frame.insert(at, rng.randrange(256))
                elif frame:
                    del frame[min(at, len(frame) - 1)]
            yield bytes(frame)


@pytest.mark.slow
def test_fuzz_c_core_agrees_with_protocol_py(core):
    """150,000 inputs: C and Python give the same verdict (and the same frame when valid)."""
    rng = random.Random(9)
    verdicts = dict.fromkeys(['ok', *KINDS.values()], 0)
    n = 0
    for data in _fuzz_inputs(rng):
        c = c_decode(core, data)
        assert c == py_decode(data), data.hex()
        verdicts[c[0]] += 1
        n += 1
    print(f'\nC core fuzz: {n} inputs, verdicts {verdicts}')
    assert n == 150_000
    assert all(verdicts[k] > 0 for k in KINDS.values())


@pytest.mark.slow
def test_random_stream_never_arms_and_counts_like_python(core):
    """100,000 random byte strings streamed into the board: nothing accepted, errors counted."""
    rng = random.Random(5)
    board = core.mh_new()
    try:
        core.mh_init(board, 1, 7, 0, 250, 5, 50, 0, 0, 0x4D4F4E45)
        decoder = p.FrameDecoder(accept=p.HOST_TO_BOARD)
        out = (ctypes.c_uint8 * 200)()
        for i in range(100_000):
            chunk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            core.mh_rx(board, fh.u8_array(chunk), len(chunk), i)
            decoder.feed(chunk)
            core.mh_step(board, i, out)
        state = (ctypes.c_uint32 * 16)()
        core.mh_state(board, state)
        assert state[0] == Mode.DISARMED and (state[3], state[4]) == (1500, 1500)
        assert state[8] == 0 == decoder.frames_ok
        assert list(state[9:14]) == [decoder.errors[k] & 0xFFFF for k in KINDS.values()]
        print(f'\nC board stream fuzz: 100000 chunks, errors {decoder.errors}')
    finally:
        core.mh_free(board)


# ---------------------------------------------------------------- C core vs virtual Arduino

class Twin:
    """The C core and FirmwareModel side by side on one millisecond clock, compared each step."""

    def __init__(self, core, *, session=0x4000, steering_reversed=False):
        self.core = core
        self.ms = 0
        self.cfg = VirtualArduinoConfig(
            watchdog_s=Fraction(1, 4), status_period_s=Fraction(1, 20), boot_delay_s=0,
            first_session=session, steering_reversed=steering_reversed,
            firmware_version=FW_VERSION)
        self.py = FirmwareModel(self.cfg, clock=lambda: Fraction(self.ms, 1000))
        self.c = core.mh_new()
        self.reversed = int(steering_reversed)
        core.mh_init(self.c, int(ResetCause.POWER_ON), session, 0, 250, 5, 50, self.reversed,
                     0, self.cfg.board_id)
        self.decoder = p.FrameDecoder(accept=p.BOARD_TO_HOST)
        self.rx = []
        self.seq = 0
        self.steps = 0
        self.rc = (0, 0, False)
        self.modes = set()
        self.step()

    def close(self):
        self.core.mh_free(self.c)

    def state(self):
        s = (ctypes.c_uint32 * 16)()
        self.core.mh_state(self.c, s)
        return list(s)

    def step(self):
        out = (ctypes.c_uint8 * 200)()
        n = self.core.mh_step(self.c, self.ms, out)
        c_bytes = bytes(out[:n])
        py_bytes = self.py.step()
        assert c_bytes == py_bytes, (self.ms, c_bytes.hex(), py_bytes.hex())
        s = self.state()
        assert (Mode(s[0]), s[3], s[4]) == (self.py.mode, *self.py.output_us), self.ms
        assert s[5] == self.py.session
        self.rx += self.decoder.feed(py_bytes)
        self.steps += 1
        self.modes.add(self.py.mode)

    def advance(self, ms, step=1):
        end = self.ms + ms
        while self.ms < end:
            self.ms = min(end, self.ms + step)
            self.step()

    def feed(self, data):
        self.core.mh_rx(self.c, fh.u8_array(data), len(data), self.ms)
        self.py.receive(data)
        self.step()

    def send(self, message, seq=None):
        self.feed(p.encode_frame(message, self.seq if seq is None else seq % 65536))
        if seq is None:
            self.seq = (self.seq + 1) % 65536

    def session(self):
        return [f.message for f in self.rx if f.type is p.FrameType.HELLO][-1].session

    def arm_msg(self, session=None):
        return p.Arm(session=(self.session() if session is None else session) % 65536)

    def set_rc(self, steering_us, throttle_us, switch):
        self.rc = (steering_us, throttle_us, switch)
        self.core.mh_set_rc(self.c, steering_us, throttle_us, 2000 if switch else 1000)
        self.py.set_rc(steering_us=steering_us, throttle_us=throttle_us, override=switch)
        self.step()

    def reset(self, cause):
        session = (self.state()[5] + 1) % 65536
        self.core.mh_init(self.c, int(cause), session, self.ms, 250, 5, 50, self.reversed, 0,
                          self.cfg.board_id)
        st, th, sw = self.rc
        self.core.mh_set_rc(self.c, st, th, 2000 if sw else 1000)
        self.py.reset(cause)
        self.step()


@pytest.fixture
def twin(core):
    twins = []

    def make(**kwargs):
        twins.append(Twin(core, **kwargs))
        return twins[-1]
    yield make
    for t in twins:
        t.close()


def test_scenario_arming_commands_and_watchdog(twin):
    """ARM + N frames, commands, a 250 ms gap (FAILSAFE, new HELLO), re-arming."""
    t = twin()
    t.send(t.arm_msg())
    for _ in range(4):
        t.send(p.Command(800, 800))
    t.send(p.Heartbeat())
    assert t.py.mode is Mode.ARMED
    t.send(p.Command(500, -250))
    assert t.py.output_us == (1750, 1375)
    t.advance(249)
    assert t.py.output_us == (1750, 1375)
    t.advance(1)
    assert t.py.mode is Mode.FAILSAFE and t.py.output_us == (1500, 1500)
    for _ in range(10):
        t.send(p.Command(1000, 1000))
    t.send(t.arm_msg(t.session() - 1))          # the old session: refused
    for _ in range(5):
        t.send(p.Heartbeat())
    assert t.py.mode is Mode.FAILSAFE
    t.send(t.arm_msg())
    for _ in range(5):
        t.advance(20)
        t.send(p.Heartbeat())
    t.send(p.Command(-1000, 0))
    assert t.py.output_us == (1000, 1500)
    t.advance(400, step=7)


def test_scenario_errors_break_arming_and_rc_override(twin):
    """CRC error, repeated seq and overlong input during arming; RC override wins, hands back."""
    t = twin(steering_reversed=True)
    t.send(t.arm_msg())
    t.send(p.Heartbeat())
    bad = bytearray(p.encode_frame(p.Heartbeat(), t.seq))
    bad[2] ^= 1
    t.feed(bytes(bad))
    t.send(t.arm_msg())
    t.send(p.Heartbeat(), seq=t.seq - 1)
    t.feed(b'\x55' * 200 + b'\x00')
    t.feed(b'\x00\x00')
    t.send(t.arm_msg())
    for _ in range(5):
        t.send(p.Heartbeat())
    t.send(p.Command(1000, 1000))
    assert t.py.output_us == (1000, 2000)
    t.set_rc(1200, 1650, True)
    for _ in range(3):
        t.send(p.Command(-1000, -1000))
        t.send(t.arm_msg())
    assert t.py.output_us == (1200, 1650)
    t.set_rc(2050, 0, True)
    t.set_rc(2050, 950, True)
    assert t.py.output_us == (2000, 1000)
    t.advance(120, step=3)
    t.set_rc(1500, 1500, False)
    assert t.py.mode is Mode.DISARMED
    t.send(p.Disarm())
    t.advance(300, step=5)


def test_scenario_reset_and_wraparounds(twin):
    """A reset while armed, seq wrap 65535 -> 0, session wrap, jumps and stale numbers."""
    t = twin(session=0xFFFF)
    t.seq = 65533
    t.send(t.arm_msg())
    for _ in range(5):
        t.send(p.Heartbeat())
    t.send(p.Command(3, -3))
    t.send(p.Command(1, 1), seq=t.seq + 2000)     # jump
    t.send(p.Command(1, 1), seq=t.seq - 5)        # stale
    t.reset(ResetCause.BROWN_OUT)
    assert t.py.mode is Mode.DISARMED and t.session() == 0
    t.send(t.arm_msg())
    for _ in range(5):
        t.send(p.Heartbeat())
    t.send(p.Command(-3, 3))
    t.advance(260, step=2)
    assert t.session() == 1


@pytest.mark.slow
def test_random_scenarios_agree(twin):
    """200 seeded random scenarios of frames, noise, gaps, RC and resets: same outputs."""
    steps = 0
    modes = set()
    for seed in range(200):
        rng = random.Random(seed)
        t = twin(session=rng.randrange(65536), steering_reversed=bool(seed % 2))
        for _ in range(60):
            r = rng.random()
            if r < 0.15:
                t.send(t.arm_msg() if rng.random() < 0.8 else t.arm_msg(rng.randrange(65536)))
            elif r < 0.45:
                t.send(p.Command(rng.randrange(-1000, 1001), rng.randrange(-1000, 1001)))
            elif r < 0.55:
                t.send(rng.choice([p.Heartbeat(), p.Disarm()]))
            elif r < 0.6:
                raw = bytearray(p.encode_frame(p.Command(rng.randrange(-1000, 1001), 0), t.seq))
                raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
                t.feed(bytes(raw))
            elif r < 0.65:
                t.feed(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 90))))
            elif r < 0.7:
                t.set_rc(rng.choice([0, 850, 1000, 1500, 2000, 2150]),
                         rng.choice([0, 1000, 1500, 2000]), rng.random() < 0.5)
            elif r < 0.72:
                t.reset(rng.choice(list(ResetCause)))
            elif r < 0.75:
                t.seq = rng.randrange(65536)
            else:
                t.advance(rng.choice([1, 5, 20, 60, 249, 250, 251, 400]), step=rng.randrange(1, 8))
        steps += t.steps
        modes |= t.modes
    assert modes == set(Mode)
    print(f'\nC core vs virtual Arduino: 200 scenarios, {steps} compared steps')

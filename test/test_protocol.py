"""The wire protocol: CRC and COBS known answers, golden frames, garbage rejection, sequences."""
import binascii
import json
import pathlib
import random
import struct

import pytest

from monet_ros.vehicle import protocol as p

GOLDEN = pathlib.Path(__file__).resolve().parent / 'data' / 'golden_frames.json'


def _crc_bitwise(data):
    # Independent reference: the textbook bit-at-a-time CRC-16/CCITT-FALSE.
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _body(type_code, seq, payload):
    """A frame body with a correct CRC, for frames protocol.py would refuse to build."""
    body = struct.pack('<BH', type_code, seq) + payload
    return body + struct.pack('<H', _crc_bitwise(body))


def _encoded(type_code, seq, payload):
    return p.cobs_encode(_body(type_code, seq, payload)) + b'\x00'


# ---------------------------------------------------------------- CRC

def test_crc_known_answer():
    """CRC-16/CCITT-FALSE of ASCII '123456789' is 0x29B1 (the catalogue check value)."""
    assert p.crc16_ccitt_false(b'123456789') == 0x29B1
    assert p.crc16_ccitt_false(b'') == 0xFFFF


def test_crc_matches_independent_implementations():
    """Table CRC == bitwise CRC == binascii.crc_hqx(init 0xFFFF) on random data; chaining works."""
    rng = random.Random(7)
    for n in (1, 2, 5, 31, 64, 300):
        data = bytes(rng.randrange(256) for _ in range(n))
        expected = _crc_bitwise(data)
        assert p.crc16_ccitt_false(data) == expected == binascii.crc_hqx(data, 0xFFFF)
        assert p.crc16_ccitt_false(data[n // 2:], p.crc16_ccitt_false(data[:n // 2])) == expected


# ---------------------------------------------------------------- COBS

WIKIPEDIA_COBS = [
    ('00', '0101'),
    ('0000', '010101'),
    ('001100', '01021101'),
    ('11220033', '0311220233'),
    ('11223344', '0511223344'),
    ('11000000', '0211010101'),
    (bytes(range(1, 255)).hex(), 'ff' + bytes(range(1, 255)).hex()),
    ('00' + bytes(range(1, 255)).hex(), '01ff' + bytes(range(1, 255)).hex()),
    (bytes(range(1, 256)).hex(), 'ff' + bytes(range(1, 255)).hex() + '02ff'),
    (bytes(range(2, 256)).hex() + '00', 'ff' + bytes(range(2, 256)).hex() + '0101'),
    (bytes(range(3, 256)).hex() + '0001', 'fe' + bytes(range(3, 256)).hex() + '0201'),
]


@pytest.mark.parametrize('raw,encoded', WIKIPEDIA_COBS)
def test_cobs_known_answers(raw, encoded):
    """The published COBS examples, including the 254- and 255-byte block edges."""
    assert p.cobs_encode(bytes.fromhex(raw)).hex() == encoded
    assert p.cobs_decode(bytes.fromhex(encoded)).hex() == raw


def test_cobs_round_trip_runs_and_block_edges():
    """Round trip for empty input, zero runs and every length around the 254-byte block size."""
    rng = random.Random(3)
    cases = [b'', b'\x00' * 600, b'\x01' * 600]
    for n in (1, 2, 252, 253, 254, 255, 256, 507, 508, 509, 1000):
        cases.append(bytes(rng.randrange(1, 256) for _ in range(n)))
        cases.append(bytes(rng.choice((0, 0, 0, rng.randrange(256))) for _ in range(n)))
        cases.append(bytes(rng.randrange(1, 256) for _ in range(n)) + b'\x00')
    for data in cases:
        enc = p.cobs_encode(data)
        assert 0 not in enc
        assert len(enc) <= len(data) + len(data) // 254 + 1
        assert p.cobs_decode(enc) == data


@pytest.mark.parametrize('bad', ['', '00', '0311', '021100', '05112233'])
def test_cobs_decode_refuses_malformed(bad):
    """Empty input, zero bytes and blocks that run past the end are errors, not guesses."""
    with pytest.raises(p.CobsError):
        p.cobs_decode(bytes.fromhex(bad))


# ---------------------------------------------------------------- frames and golden file

def test_frame_layout_by_hand():
    """A COMMAND frame laid out by hand: type, seq LE, int16 LE payload, CRC LE, COBS, 0x00."""
    body = bytes([0x01, 0x34, 0x12]) + struct.pack('<hh', 500, -250)
    body += struct.pack('<H', _crc_bitwise(body))
    assert p.frame_body(p.Command(500, -250), 0x1234) == body
    assert p.encode_frame(p.Command(500, -250), 0x1234) == p.cobs_encode(body) + b'\x00'


def test_golden_file_is_what_protocol_generates():
    """The golden file is current (regenerate: python -m monet_ros.vehicle.protocol)."""
    assert json.loads(GOLDEN.read_text()) == p.golden_frames()


def test_golden_frames_both_directions():
    """Fields -> bytes equals the stored hex, and the stored hex decodes back to the fields."""
    records = json.loads(GOLDEN.read_text())
    assert {r['type'] for r in records} == {t.name for t in p.FrameType}
    for rec in records:
        message = p.message_from_fields(rec['type'], rec['fields'])
        assert p.encode_frame(message, rec['seq']).hex() == rec['hex'], rec['name']
        body = bytes.fromhex(rec['body_hex'])
        assert body[0] == rec['type_code']
        assert _crc_bitwise(body[:-2]) == int(rec['crc'], 16) == struct.unpack('<H', body[-2:])[0]
        frames = p.FrameDecoder().feed(bytes.fromhex(rec['hex']))
        assert len(frames) == 1, rec['name']
        assert frames[0].seq == rec['seq']
        assert frames[0].type.name == rec['type']
        assert frames[0].message.fields() == rec['fields']


def _golden_bytes():
    return [bytes.fromhex(r['hex']) for r in json.loads(GOLDEN.read_text())]


def test_decoder_streams_arbitrary_chunks():
    """All golden frames back to back, fed in random chunk sizes and byte by byte."""
    stream = b''.join(_golden_bytes())
    expected = p.FrameDecoder().feed(stream)
    assert len(expected) == len(_golden_bytes())
    rng = random.Random(11)
    dec = p.FrameDecoder()
    got = []
    i = 0
    while i < len(stream):
        n = rng.randrange(1, 9)
        got += dec.feed(stream[i:i + n])
        i += n
    assert got == expected
    dec = p.FrameDecoder()
    assert [f for b in stream for f in dec.feed(bytes([b]))] == expected
    assert dec.error_total == 0


def test_garbage_in_nothing_out_random_bytes():
    """20 kB of seeded random bytes: no frame, no exception, errors counted; then it recovers."""
    rng = random.Random(20240721)
    garbage = bytes(rng.randrange(256) for _ in range(20000))
    dec = p.FrameDecoder()
    frames = []
    i = 0
    while i < len(garbage):
        n = rng.randrange(1, 64)
        frames += dec.feed(garbage[i:i + n])
        i += n
    assert frames == []
    assert dec.error_total > 50
    good = p.encode_frame(p.Heartbeat(), 9)
    # The garbage may end mid-frame: a leading delimiter (what senders emit) resynchronises.
    assert [f.seq for f in dec.feed(b'\x00' + good)] == [9]


def test_every_single_bit_flip_is_rejected():
    """Every single-bit flip of every golden frame: zero frames, >= 1 counted error each."""
    flips = 0
    for frame in _golden_bytes():
        for i in range(len(frame)):
            for bit in range(8):
                bad = bytearray(frame)
                bad[i] ^= 1 << bit
                dec = p.FrameDecoder()
                # The trailing delimiter ends the frame even when the flip hit the original one.
                assert dec.feed(bytes(bad) + b'\x00') == [], (frame.hex(), i, bit)
                assert dec.error_total >= 1, (frame.hex(), i, bit)
                flips += 1
    assert flips == 8 * sum(len(f) for f in _golden_bytes())


def test_flipped_frame_does_not_take_the_next_one_down():
    """After a corrupt frame the next valid frame is accepted (the delimiter resynchronises)."""
    first = p.encode_frame(p.Command(1000, 1000), 1)
    second = p.encode_frame(p.Command(-1000, -1000), 2)
    bad = bytearray(first)
    bad[4] ^= 0x10  # a payload byte, so the COBS structure survives and the CRC catches it
    dec = p.FrameDecoder()
    frames = dec.feed(bytes(bad) + second)
    assert [f.seq for f in frames] == [2]
    assert dec.errors == {'cobs': 0, 'length': 0, 'crc': 1, 'type': 0, 'value': 0}


@pytest.mark.parametrize('kind,encoded', [
    ('cobs', bytes([0x05, 0x01, 0x02, 0x00])),
    ('length', p.cobs_encode(b'\x04\x01\x00') + b'\x00'),
    ('crc', p.cobs_encode(b'\x04\x01\x00\x12\x34') + b'\x00'),
    ('type', _encoded(0x7E, 1, b'')),
    ('length', _encoded(0x01, 1, b'\x00\x00\x00')),
    ('length', _encoded(0x04, 1, b'\x00')),
    ('value', _encoded(0x01, 1, struct.pack('<hh', 1001, 0))),
    ('value', _encoded(0x01, 1, struct.pack('<hh', 0, -1001))),
    ('value', _encoded(0x82, 1, struct.pack('<BB13HI', 9, *([0] * 15)))),
])
def test_error_kinds(kind, encoded):
    """Each kind of bad frame is refused and counted under its own kind."""
    dec = p.FrameDecoder()
    assert dec.feed(encoded) == []
    assert dec.errors[kind] == 1
    assert dec.error_total == 1


def test_wrong_direction_and_overlong_input():
    """A board decoder refuses board frames; an endless frame is one 'length' error, no growth."""
    seen = []
    dec = p.FrameDecoder(accept=p.HOST_TO_BOARD, on_error=seen.append)
    status = json.loads(GOLDEN.read_text())[-1]['hex']
    assert dec.feed(bytes.fromhex(status)) == []
    assert dec.errors['type'] == 1 and seen[0].kind == 'type'
    dec = p.FrameDecoder()
    assert dec.feed(b'\x55' * 5000) == []
    assert dec.errors['length'] == 1
    assert len(dec._buf) <= p.MAX_ENCODED_LEN
    assert [f.seq for f in dec.feed(b'\x55\x00' + p.encode_frame(p.Arm(session=1), 4))] == [4]
    assert dec.errors['length'] == 1 and dec.empty == 0


def test_empty_frames_are_not_errors():
    """Two delimiters in a row are a resync, not noise."""
    dec = p.FrameDecoder()
    assert dec.feed(b'\x00\x00\x00') == []
    assert dec.empty == 3 and dec.error_total == 0


def test_reset_resync_drops_the_tail_silently():
    """After a flush mid-frame, reset(resync=True) skips to the next delimiter uncounted."""
    frame = p.encode_frame(p.Command(10, 20), 5)
    dec = p.FrameDecoder()
    dec.reset(resync=True)
    assert [f.seq for f in dec.feed(frame[4:] + frame)] == [5]
    assert dec.error_total == 0


# ---------------------------------------------------------------- value validation

@pytest.mark.parametrize('steering,throttle', [
    (float('nan'), 0.0), (0.0, float('inf')), (float('-inf'), 0.0), (1.0000001, 0.0),
    (0.0, -1.5), (2, 0), (True, 0.0), ('0.5', 0.0), (None, 0.0),
])
def test_command_refuses_non_finite_and_out_of_range(steering, throttle):
    """Non-finite, out-of-range or non-numeric commands are refused, never clipped."""
    with pytest.raises(p.EncodeError):
        p.Command.from_normalised(steering, throttle)


def test_command_scaling_and_limits():
    """[-1, 1] maps to [-1000, 1000] by rounding; the int range is checked on construction."""
    assert p.Command.from_normalised(1.0, -1.0) == p.Command(1000, -1000)
    assert p.Command.from_normalised(0.25, -0.0004) == p.Command(250, 0)
    assert p.Command.from_normalised(0.0016, -0.0016) == p.Command(2, -2)
    assert p.Command(500, -250).normalised == (0.5, -0.25)
    for bad in ((1001, 0), (0, -1001), (0.5, 0), (True, 0)):
        with pytest.raises(p.EncodeError):
            p.Command(*bad)


@pytest.mark.parametrize('seq', [-1, 65536, 1.0])
def test_sequence_number_range(seq):
    """A sequence number is a u16."""
    with pytest.raises(p.EncodeError):
        p.encode_frame(p.Heartbeat(), seq)


def test_status_and_hello_validation():
    """Unknown modes, reset causes and flag bits are refused on encode."""
    good = p.message_from_fields('STATUS', json.loads(GOLDEN.read_text())[-1]['fields'])
    import dataclasses
    with pytest.raises(p.EncodeError):
        dataclasses.replace(good, mode=7)
    with pytest.raises(p.EncodeError):
        dataclasses.replace(good, steering_us=70000)
    hello = p.message_from_fields('HELLO', next(
        r['fields'] for r in json.loads(GOLDEN.read_text()) if r['name'] == 'hello'))
    for change in ({'reset_cause': 99}, {'flags': 0x80}, {'arm_frames': 0}, {'board_id': -1}):
        with pytest.raises(p.EncodeError):
            dataclasses.replace(hello, **change)


# ---------------------------------------------------------------- sequence numbers

def test_sequence_repeat_stale_and_wraparound():
    """Repeats and older numbers are refused; 65535 -> 0 and small gaps are accepted."""
    tr = p.SequenceTracker(window=1024)
    assert tr.accept(65530)
    assert not tr.accept(65530)          # repeat
    assert tr.accept(65535)
    assert tr.accept(0)                  # wraparound
    assert not tr.accept(65535)          # stale across the wrap
    assert tr.accept(5)                  # a gap of 5 (four frames lost)
    assert not tr.accept(3)
    assert tr.counts == {'ok': 4, 'repeat': 1, 'stale': 2, 'jump': 0}
    assert tr.last == 5


def test_sequence_window_edges():
    """d == window accepted, d == window + 1 is a jump, d >= 2**15 is stale."""
    tr = p.SequenceTracker(window=100)
    assert tr.accept(1000)
    assert tr.classify(1100) == 'ok'
    assert tr.classify(1101) == 'jump'
    assert tr.classify((1000 + 32768) % 65536) == 'stale'
    assert tr.classify((1000 + 32767) % 65536) == 'jump'
    assert tr.classify(999) == 'stale'
    assert not tr.accept(1101)
    assert tr.last == 1000
    tr.reset()
    assert tr.accept(40000) and tr.last == 40000
    with pytest.raises(ValueError):
        p.SequenceTracker(window=32768)


# ---------------------------------------------------------------- pulse widths

def test_command_to_pulse_width():
    """1500 + value / 2 with truncation toward zero, reversal negating first."""
    cases = {1000: 2000, -1000: 1000, 0: 1500, 1: 1500, -1: 1500, 3: 1501, -3: 1499,
             500: 1750, -250: 1375}
    for value, us in cases.items():
        assert p.command_to_us(value) == us
        assert p.command_to_us(-value, reversed_=True) == us
    with pytest.raises(p.EncodeError):
        p.command_to_us(1001)
    assert p.us_to_normalised(2000) == 1.0
    assert p.us_to_normalised(1250, reversed_=True) == 0.5
    assert p.us_to_normalised(0) is None


def test_protocol_doc_frame_table_matches_the_code():
    """docs/protocol.md's frame-type table lists every type with the code's payload size."""
    doc = (pathlib.Path(__file__).resolve().parents[1] / 'docs' / 'protocol.md').read_text()
    rows = {}
    for line in doc.splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 4 and cells[0].startswith('0x') and cells[3].isdigit():
            rows[int(cells[0], 16)] = (cells[1], int(cells[3]))
    assert rows == {int(t): (t.name, cls.struct().size) for t, cls in p.MESSAGE_TYPES.items()}
    assert '0x29B1' in doc
    for rec in json.loads(GOLDEN.read_text()):
        if rec['name'] == 'command_mixed':
            assert ' '.join(rec['hex'][i:i + 2] for i in range(0, len(rec['hex']), 2)).upper() \
                in doc


# ---------------------------------------------------------------- sizes and hand-laid frames

def test_largest_encoded_frame_is_65_bytes_in_code_and_doc():
    """A 64-byte body COBS-encodes to 65 bytes (one code byte per started 254-byte block)."""
    assert p.MAX_FRAME_LEN == 64
    assert p.MAX_ENCODED_LEN == 65
    for body in (bytes(range(1, 65)), b'\x00' * 64, bytes(64 * [7])):
        assert len(p.cobs_encode(body)) <= p.MAX_ENCODED_LEN
    assert len(p.cobs_encode(bytes(range(1, 65)))) == 65
    doc = (pathlib.Path(__file__).resolve().parents[1] / 'docs' / 'protocol.md').read_text()
    assert 'at most 64 + 1 = 65 bytes before its delimiter' in doc
    assert 'never buffers more than 65 bytes' in doc
    assert '66' not in doc
    # 65 bytes between delimiters are decoded (and rejected on their merits); 66 are not kept.
    dec = p.FrameDecoder()
    dec.feed(b'\x01' * 65)
    assert len(dec._buf) == 65 and dec.error_total == 0
    dec.feed(b'\x01')
    assert dec.errors['length'] == 1 and len(dec._buf) == 0


# HELLO and STATUS laid out by hand from the tables of docs/protocol.md, section 5 (offset by
# offset, little-endian), not by the code under test.
HAND_HELLO = (
    '81' '0700'          # type HELLO, seq 7
    '01'                 # 0 protocol_version 1
    '00' '02' '00'       # 1-3 firmware 0.2.0
    '454e4f4d'           # 4 board_id 0x4D4F4E45
    '02'                 # 8 reset_cause external
    'fa00'               # 9 watchdog_ms 250
    '05'                 # 11 arm_frames 5
    '01'                 # 12 flags: steering reversed
    '3412'               # 13 session 0x1234
)
HAND_STATUS = (
    '82' '2a00'          # type STATUS, seq 42
    '01' '05'            # 0 mode ARMED, 1 arm_progress 5
    'd606' '4006'        # 2 steering_us 1750, 4 throttle_us 1600
    'dc05' '0000'        # 6 rc_steering_us 1500, 8 rc_throttle_us 0 (no signal)
    '3412' 'ffff'        # 10 last_host_seq 0x1234, 12 frames_ok 65535
    '0100' '0200' '0300' '0400' '0500' '0600'   # 14-24 err_cobs .. err_seq: 1 .. 6
    '0700'               # 26 watchdog_trips 7
    '04030201'           # 28 uptime_ms 0x01020304
)


@pytest.mark.parametrize('hand,message', [
    (HAND_HELLO, p.Hello(protocol_version=1, fw_major=0, fw_minor=2, fw_patch=0,
                         board_id=0x4D4F4E45, reset_cause=p.ResetCause.EXTERNAL,
                         watchdog_ms=250, arm_frames=5, flags=p.FLAG_STEERING_REVERSED,
                         session=0x1234)),
    (HAND_STATUS, p.Status(mode=p.Mode.ARMED, arm_progress=5, steering_us=1750,
                           throttle_us=1600, rc_steering_us=1500, rc_throttle_us=0,
                           last_host_seq=0x1234, frames_ok=65535, err_cobs=1, err_length=2,
                           err_crc=3, err_type=4, err_value=5, err_seq=6, watchdog_trips=7,
                           uptime_ms=0x01020304)),
])
def test_hand_laid_hello_and_status(hand, message):
    """The doc's tables, laid by hand, are what the code encodes and decodes (known answers)."""
    raw = bytes.fromhex(hand)
    body = raw + struct.pack('<H', _crc_bitwise(raw))
    assert len(raw) - 3 == type(message).struct().size
    seq = struct.unpack_from('<H', raw, 1)[0]
    assert p.frame_body(message, seq) == body
    frames = p.FrameDecoder().feed(p.cobs_encode(body) + b'\x00')
    assert [(f.seq, f.message) for f in frames] == [(seq, message)]


def test_hand_laid_arm_echoes_the_session():
    """ARM is type 02, seq, then the session u16 LE."""
    raw = bytes.fromhex('02' '0300' '3412')
    assert p.frame_body(p.Arm(session=0x1234), 3) == raw + struct.pack('<H', _crc_bitwise(raw))

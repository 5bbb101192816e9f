"""Bag messages, writing, reading, crash recovery, and clear errors for truncated/corrupt bags."""
import math
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
import yaml

from monet_ros.bags import messages as m
from monet_ros.bags.reader import BagError, open_bag, recover_bag
from monet_ros.bags.writer import BagWriter, QOS_PROFILES, WriterConfig

ROOT = pathlib.Path(__file__).resolve().parents[1]
CAMERA, COMMAND, LABEL = '/camera/image_raw', '/monet/command', '/task/label'
STORAGES = ['mcap', 'sqlite3']


def _frame(i, shape=(12, 16)):
    """A small mono8 frame whose pixels encode ``i`` (so a read-back can be checked)."""
    return np.full(shape, i % 256, np.uint8)


def _write_sample(path, storage='mcap', n=10, shape=(12, 16), **cfg):
    """Write n frames, n commands (stamped in reverse) and one label; return what was written."""
    written = []
    with BagWriter(path, config=WriterConfig(storage=storage, **cfg)) as w:
        w.add_topic(CAMERA, m.IMAGE, 'sensor')
        w.add_topic(COMMAND, m.TWIST_STAMPED, 'command')
        w.add_topic(LABEL, m.STRING, 'latched')
        w.write(LABEL, 5, m.string_to_msg('LT'))
        written.append((LABEL, 5))
        for i in range(n):
            stamp = 1_000 + i * 100
            frame = m.numpy_to_image(_frame(i, shape), stamp_ns=stamp, frame_id='camera')
            w.write(CAMERA, stamp, frame)
            # Commands written out of stamp order: the reader must sort.
            cstamp = 1_000 + (n - 1 - i) * 100 + 50
            w.write(COMMAND, cstamp, m.serialize(m.command_to_msg(0.01 * i, -0.5,
                                                                  stamp_ns=cstamp)))
            written += [(CAMERA, stamp), (COMMAND, cstamp)]
    return written


# -- messages ----------------------------------------------------------------------------------

def test_image_round_trip_mono_rgb_and_padding():
    """numpy -> Image -> CDR -> Image -> numpy is exact; padded rows are read by step."""
    rng = np.random.default_rng(0)
    mono = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    rgb = rng.integers(0, 256, (8, 6, 3), dtype=np.uint8)
    for pixels, enc in ((mono, 'mono8'), (rgb, 'rgb8')):
        msg = m.numpy_to_image(pixels, stamp_ns=1_500_000_123, frame_id='camera')
        back = m.deserialize(m.serialize(msg), m.IMAGE)
        assert back.encoding == enc and back.header.frame_id == 'camera'
        assert m.time_to_ns(back.header.stamp) == 1_500_000_123
        np.testing.assert_array_equal(m.image_to_numpy(back, encoding=enc), pixels)
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = np.arange(12).reshape(3, 4)
    msg = m.numpy_to_image(padded[:, :4], stamp_ns=0, frame_id='c')
    msg.step, msg.data = 6, padded.reshape(-1)
    np.testing.assert_array_equal(m.image_to_numpy(msg), padded[:, :4])


@pytest.mark.parametrize('mutate, expect', [
    (lambda msg: setattr(msg, 'encoding', '16UC1'), 'encoding'),
    (lambda msg: setattr(msg, 'step', 3), 'step'),
    (lambda msg: setattr(msg, 'data', msg.data[:-1]), 'bytes'),
])
def test_image_validation(mutate, expect):
    """A bad encoding, step or data length is a ValueError that says which."""
    msg = m.numpy_to_image(_frame(0, (4, 4)), stamp_ns=0, frame_id='c')
    mutate(msg)
    with pytest.raises(ValueError, match=expect):
        m.image_to_numpy(msg)
    with pytest.raises(ValueError, match='expected encoding'):
        m.image_to_numpy(m.numpy_to_image(_frame(0, (4, 4)), stamp_ns=0, frame_id='c'),
                         encoding='rgb8')


def test_other_messages_round_trip():
    """Scan, pose, command, label, entropy, probabilities and diagnostics survive CDR."""
    def again(msg):
        return m.deserialize(m.serialize(msg), m.msgtype_of(msg))

    ranges = np.linspace(0.5, 10.0, 360, dtype=np.float32)
    scan = again(m.scan_to_msg(ranges, angle_min=-math.pi, angle_increment=2 * math.pi / 360,
                               range_min=0.1, range_max=12.0, stamp_ns=7))
    r, geom, stamp = m.msg_to_scan(scan)
    np.testing.assert_array_equal(r, ranges)
    assert stamp == 7 and geom['range_max'] == 12.0
    assert scan.angle_max == pytest.approx(-math.pi + 359 * 2 * math.pi / 360, rel=1e-6)

    x, y, yaw, stamp = m.msg_to_pose(again(m.pose_to_msg(1.5, -2.0, 2.5, stamp_ns=3 * 10**9)))
    assert (x, y, stamp) == (1.5, -2.0, 3 * 10**9) and yaw == pytest.approx(2.5)

    cmd = again(m.command_to_msg(0.25, -0.75, stamp_ns=11))
    assert m.msg_to_command(cmd) == (0.25, -0.75, 11) and cmd.twist.angular.z == 0.25

    assert again(m.string_to_msg('CA')).data == 'CA'
    assert again(m.float32_to_msg(1.25)).data == 1.25

    values, labels = m.float_array_values(again(m.float_array([0.1, 0.2, 0.7],
                                                              ['ST', 'LT', 'RT'])))
    np.testing.assert_allclose(values, [0.1, 0.2, 0.7], rtol=1e-6)
    assert labels == ['ST', 'LT', 'RT']

    status = m.Status(name='monet', level=1, message='slow', values=(('rate', '9.5'),))
    statuses, stamp = m.msg_to_diagnostics(again(m.diagnostics_to_msg([status], stamp_ns=99)))
    assert statuses == [status] and stamp == 99


def test_message_errors_are_clear():
    """Bad values fail with a message that says what was wrong."""
    with pytest.raises(ValueError, match='uint8'):
        m.numpy_to_image(np.zeros((2, 2), np.float32), stamp_ns=0, frame_id='c')
    with pytest.raises(ValueError, match='int32'):
        m.header(2**31 * 10**9)
    with pytest.raises(ValueError, match='int nanoseconds'):
        m.header(1.5)
    with pytest.raises(ValueError, match='commas'):
        m.float_array([1.0], ['a,b'])
    with pytest.raises(BagError, match='not in the Jazzy typestore'):
        m.deserialize(b'\x00\x01\x00\x00', 'foo_msgs/msg/Bar')
    with pytest.raises(BagError, match='cannot deserialise'):
        m.deserialize(b'\x00\x01\x00\x00\x01', m.IMAGE)


def test_cdr_matches_rclpy():
    """Our CDR bytes decode with rclpy's type support and rclpy's bytes decode with ours."""
    from geometry_msgs.msg import TwistStamped
    from rclpy import serialization as ser
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float32MultiArray

    pixels = _frame(3, (6, 8))
    raw = m.serialize(m.numpy_to_image(pixels, stamp_ns=5_000_000_007, frame_id='camera'))
    img = ser.deserialize_message(raw, Image)
    assert (img.height, img.width, img.encoding, img.step) == (6, 8, 'mono8', 8)
    assert (img.header.stamp.sec, img.header.stamp.nanosec) == (5, 7)
    assert bytes(img.data) == pixels.tobytes()
    # rclpy leaves alignment padding uninitialised, so compare decoded fields, not bytes.
    back = m.deserialize(ser.serialize_message(img), m.IMAGE)
    np.testing.assert_array_equal(m.image_to_numpy(back), pixels)
    assert m.time_to_ns(back.header.stamp) == 5_000_000_007

    cmd = ser.deserialize_message(m.serialize(m.command_to_msg(0.5, 0.1, stamp_ns=1)),
                                  TwistStamped)
    assert (cmd.twist.angular.z, cmd.twist.linear.x) == (0.5, 0.1)
    assert cmd.header.frame_id == 'base_link'
    probs = Float32MultiArray(data=[0.25, 0.75])
    values, _ = m.float_array_values(m.deserialize(ser.serialize_message(probs),
                                                   m.FLOAT32_MULTI_ARRAY))
    np.testing.assert_array_equal(values, [0.25, 0.75])


# -- writing and reading -----------------------------------------------------------------------

@pytest.mark.parametrize('storage', STORAGES)
def test_write_read_round_trip(tmp_path, storage):
    """Topics, types, counts, QoS and every message come back, in stamp order."""
    written = _write_sample(tmp_path / 'bag', storage)
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.complete and not bag.recovered and bag.storage == storage
        assert {n: (t.msgtype, t.count) for n, t in bag.topics.items()} == {
            CAMERA: (m.IMAGE, 10), COMMAND: (m.TWIST_STAMPED, 10), LABEL: (m.STRING, 1)}
        assert bag.topics[CAMERA].qos == (QOS_PROFILES['sensor'],)
        assert bag.topics[CAMERA].qos[0].reliability == QosReliability.BEST_EFFORT
        assert bag.topics[LABEL].qos[0].durability == QosDurability.TRANSIENT_LOCAL
        assert bag.topics[COMMAND].qos[0].depth == 1
        got = list(bag)
        assert [(x.topic, x.stamp_ns) for x in got] == sorted(written, key=lambda w: w[1])
        assert (bag.start_ns, bag.end_ns, bag.message_count) == (5, 1_950, 21)
        for x in got:
            if x.topic == CAMERA:
                np.testing.assert_array_equal(m.image_to_numpy(x.decode()),
                                              _frame((x.stamp_ns - 1_000) // 100))
        cams = list(bag.messages(CAMERA, start_ns=1_200, stop_ns=1_500))
        assert [x.stamp_ns for x in cams] == [1_200, 1_300, 1_400]
        with pytest.raises(BagError, match='no topic'):
            list(bag.messages(['/nope']))
        assert bag.verify() == 21
    with open_bag(tmp_path / 'bag') as bag:  # opened here, read in another thread
        out = []
        reader = threading.Thread(target=lambda: out.extend(bag.messages(LABEL)))
        reader.start()
        reader.join()
        assert [x.decode().data for x in out] == ['LT']
    # The official reader agrees (so ros2 bag tools will too).
    with RosbagsReader(tmp_path / 'bag') as ref:
        assert sum(1 for _ in ref.messages()) == 21
        assert {c.topic: c.msgcount for c in ref.connections}[CAMERA] == 10


def test_mcap_many_chunks_zstd_and_single_file(tmp_path):
    """Several chunks (1 MiB each), zstd chunk compression, and opening the .mcap file alone."""
    written = _write_sample(tmp_path / 'bag', 'mcap', n=40, shape=(240, 320),
                            compression='zstd', flush_every=7)
    mcap = tmp_path / 'bag' / 'bag.mcap'
    with open_bag(mcap) as bag:
        assert bag.complete and bag.message_count == len(written)
        assert len(bag._files[0].chunks) > 5
        stamps = [x.stamp_ns for x in bag]
        assert stamps == sorted(w[1] for w in written)
    assert mcap.stat().st_size < 40 * 240 * 320 / 10  # flat frames compress


def test_reads_bags_from_plain_rosbags_writer(tmp_path):
    """Bags from rosbags' own writer (channels inside chunks, no CRC) read the same."""
    ts = m.typestore()
    for storage in (StoragePlugin.MCAP, StoragePlugin.SQLITE3):
        path = tmp_path / storage.name
        with RosbagsWriter(path, version=9, storage_plugin=storage) as w:
            conn = w.add_connection(CAMERA, m.IMAGE, typestore=ts)
            for i in range(5):
                w.write(conn, 100 - i, m.serialize(m.numpy_to_image(_frame(i), stamp_ns=i,
                                                                    frame_id='c')))
        with open_bag(path) as bag:
            assert [x.stamp_ns for x in bag] == [96, 97, 98, 99, 100]
            assert m.image_to_numpy(next(iter(bag)).decode())[0, 0] == 4


def test_writer_rejects_bad_use(tmp_path):
    """Misuse of the writer fails with a message naming the bag and the problem."""
    with pytest.raises(BagError, match='unknown storage'):
        BagWriter(tmp_path / 'x', 'rosbag1')
    with BagWriter(tmp_path / 'bag') as w:
        w.add_topic(CAMERA, m.IMAGE)
        w.add_topic(CAMERA, m.IMAGE)  # the same again is fine
        with pytest.raises(BagError, match='already added'):
            w.add_topic(CAMERA, m.STRING)
        with pytest.raises(BagError, match='unknown QoS profile'):
            w.add_topic('/x', m.STRING, 'fast')
        with pytest.raises(BagError, match='absolute'):
            w.add_topic('x', m.STRING)
        with pytest.raises(BagError, match='not added'):
            w.write('/y', 0, m.string_to_msg('a'))
        with pytest.raises(BagError, match='records sensor_msgs/msg/Image'):
            w.write(CAMERA, 0, m.string_to_msg('a'))
        with pytest.raises(BagError, match='not CDR'):
            w.write(CAMERA, 0, _frame(7).tobytes())
        with pytest.raises(BagError, match='>= 0'):
            w.write(CAMERA, -1, m.numpy_to_image(_frame(0), stamp_ns=0, frame_id='c'))
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'bag').open()
    with pytest.raises(BagError, match='closed'):
        w.write(CAMERA, 0, b'\x00\x01\x00\x00')


def test_writer_flushes_on_period_and_count(tmp_path):
    """maybe_flush() flushes once the period has passed or the message budget is spent."""
    now = [0.0]
    cfg = WriterConfig(flush_period_s=1.0, flush_every=3)
    with BagWriter(tmp_path / 'bag', config=cfg, clock=lambda: now[0]) as w:
        w.add_topic(LABEL, m.STRING, 'latched')
        for _ in range(2):
            w.write(LABEL, 0, m.string_to_msg('a'))
        assert w.flushed_count == 0
        w.write(LABEL, 0, m.string_to_msg('a'))
        assert w.flushed_count == 3
        w.write(LABEL, 0, m.string_to_msg('a'))
        assert not w.maybe_flush() and w.flushed_count == 3
        now[0] = 1.5
        assert w.maybe_flush() and w.flushed_count == 4


# -- crash safety (RELIABILITY 14) -------------------------------------------------------------

_CHILD = textwrap.dedent('''
    import sys, time
    import numpy as np
    from monet_ros.bags import messages as m
    from monet_ros.bags.writer import BagWriter, WriterConfig
    path, storage, n_flushed, n_more, every = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:])
    cfg = WriterConfig(storage=storage, flush_period_s=1e9, flush_every=every)
    w = BagWriter(path, config=cfg).open()
    w.add_topic('/camera/image_raw', m.IMAGE, 'sensor')
    i = 0
    while n_more < 0 or i < n_flushed + n_more:
        pixels = np.full((60, 80), i % 256, np.uint8)
        w.write('/camera/image_raw', i, m.numpy_to_image(pixels, stamp_ns=i, frame_id='c'))
        i += 1
        if i == n_flushed and not every:
            w.flush()
        if i == n_flushed or (every and i % every == 0):
            print(w.flushed_count, flush=True)
    time.sleep(60)
''')


def _run_and_kill(path, storage, n_flushed, n_more, every=0, wait_for=None):
    """Start a writer process, wait until it reports ``wait_for`` flushed messages, SIGKILL it."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, '-c', _CHILD, str(path), storage, str(n_flushed),
                             str(n_more), str(every)], stdout=subprocess.PIPE, text=True,
                            env=env)
    flushed = 0
    try:
        for line in proc.stdout:
            flushed = int(line)
            if flushed >= (wait_for or n_flushed):
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    return flushed


def _check_frames(bag, at_least):
    msgs = list(bag)
    assert len(msgs) >= at_least
    for i, msg in enumerate(msgs):
        assert msg.stamp_ns == i
        assert m.image_to_numpy(msg.decode())[0, 0] == i % 256
    return len(msgs)


@pytest.mark.slow
@pytest.mark.parametrize('storage', STORAGES)
def test_killed_writer_keeps_flushed_messages(tmp_path, storage):
    """SIGKILL after a flush: strict open refuses, recover reads every flushed message."""
    path = tmp_path / 'bag'
    assert _run_and_kill(path, storage, 30, 7) == 30
    assert not (path / 'metadata.yaml').exists()
    with pytest.raises(BagError, match='never closed|journal') as err:
        open_bag(path)
    assert str(path) in str(err.value) and 'recover' in str(err.value)
    with open_bag(path, recover=True) as bag:
        assert bag.recovered and not bag.complete and bag.problems
        n = _check_frames(bag, 30)
        assert n <= 37
    assert recover_bag(path, tmp_path / 'fixed') == n
    with open_bag(tmp_path / 'fixed') as fixed:
        assert fixed.complete and fixed.storage == storage
        assert fixed.topics[CAMERA].qos == (QOS_PROFILES['sensor'],)
        _check_frames(fixed, n)
    with RosbagsReader(tmp_path / 'fixed') as ref:
        assert ref.message_count == n


@pytest.mark.slow
@pytest.mark.parametrize('storage', STORAGES)
def test_killed_during_busy_recording(tmp_path, storage):
    """Killed while writing and flushing every 5 messages: every reported flush is readable."""
    path = tmp_path / 'bag'
    flushed = _run_and_kill(path, storage, 5, -1, every=5, wait_for=60)
    with open_bag(path, recover=True) as bag:
        _check_frames(bag, flushed)
    if storage == 'mcap':
        # A write torn by power loss leaves part of a record at the end: it is dropped.
        with open(path / 'bag.mcap', 'ab') as f:
            f.write(bytes([0x06]) + (5000).to_bytes(8, 'little') + b'\x00' * 100)
        with open_bag(path, recover=True) as bag:
            _check_frames(bag, flushed)
            assert any('declares 5000 bytes' in p for p in bag.problems)


# -- truncated and corrupt bags (RELIABILITY 15) -----------------------------------------------

def _cut(path, size):
    with open(path, 'r+b') as f:
        f.truncate(size)


def test_truncated_mcap(tmp_path):
    """A cut MCAP fails with its name and offset; recover reads the whole chunks before it."""
    written = _write_sample(tmp_path / 'bag', 'mcap', n=60, shape=(120, 160), flush_every=10)
    mcap = tmp_path / 'bag' / 'bag.mcap'
    full = mcap.stat().st_size
    _cut(mcap, full * 6 // 10)
    with pytest.raises(BagError, match='byte offset') as err:
        open_bag(tmp_path / 'bag')
    assert str(mcap) in str(err.value)
    with open_bag(tmp_path / 'bag', recover=True) as bag:
        got = [(x.topic, x.stamp_ns) for x in bag]
        assert 0 < len(got) < len(written)
        assert set(got) <= set(written)
        assert got == sorted(got, key=lambda g: g[1])
    _cut(mcap, 5)
    with pytest.raises(BagError, match='inside the MCAP magic'):
        open_bag(mcap)
    _cut(mcap, 0)
    with pytest.raises(BagError, match=r'not an MCAP file \(bad magic\)|ends at byte offset 0'):
        open_bag(mcap)


def test_truncated_mcap_summary_only(tmp_path):
    """Cut inside the summary (after all data): strict fails, recover gets every message."""
    written = _write_sample(tmp_path / 'bag', 'mcap')
    mcap = tmp_path / 'bag' / 'bag.mcap'
    _cut(mcap, mcap.stat().st_size - 20)
    with pytest.raises(BagError, match='footer'):
        open_bag(mcap)
    with open_bag(mcap, recover=True) as bag:
        assert bag.message_count == len(written)


def test_corrupt_mcap(tmp_path):
    """A flipped payload byte fails the chunk CRC; bad magic and bad lengths name the offset."""
    _write_sample(tmp_path / 'bag', 'mcap', n=4, shape=(40, 40))
    mcap = tmp_path / 'bag' / 'bag.mcap'
    data = bytearray(mcap.read_bytes())
    at = data.index(bytes([2]) * 1600)  # the pixels of frame 2
    data[at + 7] ^= 0x40
    mcap.write_bytes(bytes(data))
    bag = open_bag(tmp_path / 'bag')  # the indexes are intact; the bad chunk shows on reading
    with pytest.raises(BagError, match=r'byte offset \d+: chunk CRC mismatch') as err:
        list(bag)
    assert str(mcap) in str(err.value)
    with pytest.raises(BagError, match='CRC mismatch'):
        bag.verify()
    bag.close()
    with open_bag(tmp_path / 'bag', recover=True) as rec:  # recover drops the bad chunk
        assert rec.recovered and 'CRC' in rec.problems[-1]

    data[at + 7] ^= 0x40
    data[0] = 0x00
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match='byte offset 0: not an MCAP file'):
        open_bag(mcap)

    data[0] = 0x89
    first = 8 + 9 + int.from_bytes(data[9:17], 'little')  # the record after the header
    data[first + 1:first + 9] = (2**40).to_bytes(8, 'little')
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match=f'record at byte offset {first}'):
        open_bag(mcap)


def test_metadata_mismatch_and_garbage(tmp_path):
    """metadata.yaml that disagrees with the storage, or is not YAML, is refused clearly."""
    _write_sample(tmp_path / 'bag', 'mcap')
    meta_path = tmp_path / 'bag' / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    meta['rosbag2_bagfile_information']['message_count'] += 3
    meta_path.write_text(yaml.safe_dump(meta))
    with pytest.raises(BagError, match='truncated or modified'):
        open_bag(tmp_path / 'bag')
    meta_path.write_text('rosbag2_bagfile_information: [unclosed')
    with pytest.raises(BagError, match='metadata.yaml: not valid YAML'):
        open_bag(tmp_path / 'bag')
    meta_path.write_text(yaml.safe_dump({'rosbag2_bagfile_information': {'version': 9}}))
    with pytest.raises(BagError, match='malformed'):
        open_bag(tmp_path / 'bag')


def test_truncated_and_garbage_sqlite(tmp_path):
    """A cut .db3 names the offset where it ends; a non-database names the file."""
    _write_sample(tmp_path / 'bag', 'sqlite3', n=30, shape=(60, 80))
    db = tmp_path / 'bag' / 'bag.db3'
    _cut(db, db.stat().st_size // 2)
    with pytest.raises(BagError, match=f'truncated at byte offset {db.stat().st_size}') as err:
        open_bag(tmp_path / 'bag')
    assert str(db) in str(err.value)
    db.write_bytes(b'this is not a database' * 10)
    with pytest.raises(BagError, match='not an SQLite database'):
        open_bag(db)


def test_bad_paths(tmp_path):
    """Missing bags, empty folders and unknown files fail with the path in the message."""
    with pytest.raises(BagError, match='no such bag'):
        open_bag(tmp_path / 'missing')
    with pytest.raises(BagError, match='not a bag'):
        open_bag(tmp_path)
    other = tmp_path / 'x.bin'
    other.write_bytes(b'\x01\x02\x03')
    with pytest.raises(BagError, match='neither MCAP nor sqlite3'):
        open_bag(other)

"""The bag reader and replay on bags laid out as ROS's own C++ rosbag2 writes them.

The bags come from test/rosbag2_files.py, which writes MCAP and sqlite3 byte by byte to
rosbag2's published formats (independently of monet_ros.bags.writer) with their quirks:
channels only in the MCAP summary, split files, service-event topics, unknown types, a
non-CDR topic, sqlite3 metadata tables left empty or holding only the row written at open, WAL
mode, metadata.yaml versions 3 to 9, and flipped bytes.
"""
import hashlib
import time

import numpy as np
import pytest
from ros_harness import NodeProcess, Probe
import rosbag2_files as r2
from sensor_msgs.msg import Image
from std_msgs.msg import String

from monet_ros.bags import messages as m
from monet_ros.bags.reader import BagError, open_bag, recover_bag
from monet_ros.bags.replay import replay_bag, replay_topics, ReplayConfig

T0 = 1_765_000_000_000_000_000
CAMERA, LABEL, GOAL = '/camera/image_raw', '/monet/decision/label', '/route/goal'
EVENTS = '/pose/set_parameters/_service_event'
GIZMO = '/acme/gizmo'
JSON = '/acme/json'
N = 12


def _image(k):
    pixels = (np.arange(64 * 64).reshape(64, 64) // 64 + 3 * k).astype(np.uint8)
    return m.serialize(m.numpy_to_image(pixels, stamp_ns=T0 + k * 10**8, frame_id='camera'))


def _topics():
    """What `ros2 bag record -a` registers on a running stack, with the awkward ones."""
    return [r2.Topic(CAMERA, m.IMAGE, [r2.as_recorded(r2.sensor_qos())]),
            r2.Topic(LABEL, m.STRING, [r2.reliable_qos()]),
            r2.Topic(EVENTS, 'rcl_interfaces/srv/SetParameters_Event', [r2.reliable_qos()]),
            r2.Topic(GIZMO, 'acme_msgs/msg/Gizmo', [r2.reliable_qos()]),
            r2.Topic(JSON, 'std_msgs/msg/String', [r2.reliable_qos()],
                     serialization_format='json'),
            # Registered, never published: in MCAP it exists only in the summary section.
            r2.Topic(GOAL, m.POSE_STAMPED, [r2.latched_qos()])]


def _records():
    out = []
    for k in range(N):
        t = T0 + k * 10**8 + 2_000_000
        out.append((CAMERA, t, _image(k)))
        if k % 3 == 0:
            out.append((LABEL, t + 1000, m.serialize(m.string_to_msg(f'label{k}'))))
            out.append((EVENTS, t + 2000, b'\x00\x01\x00\x00' + bytes(12)))
            out.append((GIZMO, t + 3000, b'\x00\x01\x00\x00' + bytes(8)))
            out.append((JSON, t + 4000, b'{"data": "x"}'))
    return out


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _expect_all(bag, records):
    got = [(x.topic, x.stamp_ns, x.data) for x in bag.messages()]
    assert got == sorted(records, key=lambda r: r[1])


@pytest.mark.parametrize('layout', [
    dict(), dict(compression='lz4'), dict(**r2.ROSBAG2_MCAP_DEFAULTS), dict(split_every=7),
    dict(yaml_version=5), dict(metadata_yaml=False)])
def test_mcap_as_rosbag2_writes_it(tmp_path, layout):
    """Every message in stamp order; the summary-only topic is there with no messages."""
    records = _records()
    files = r2.write_mcap_bag(tmp_path / 'bag', _topics(), records, **layout)
    assert len(files) == (-(-len(records) // 7) if 'split_every' in layout else 1)
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.complete and bag.files == files
        assert bag.topics[GOAL].count == 0 and bag.topics[GOAL].msgtype == m.POSE_STAMPED
        assert bag.topics[CAMERA].count == N and bag.topics[CAMERA].qos
        assert bag.topics[JSON].serialization_format == 'json'
        _expect_all(bag, records)
        assert bag.verify() == len(records)


def test_summary_only_channel_is_not_in_the_data_section(tmp_path):
    """The quirk itself: /route/goal's channel record lies after DataEnd only, and is read."""
    path, = r2.write_mcap_bag(tmp_path / 'bag', _topics(), _records(), compression='')
    data = path.read_bytes()
    data_end = [off for op, off, _ in r2.mcap_records(path) if op == 0x0F][0]
    assert GOAL.encode() not in data[:data_end] and GOAL.encode() in data[data_end:]
    with open_bag(path) as bag:                     # the .mcap alone, no metadata.yaml
        assert GOAL in bag.topics and bag.complete


def test_replay_skips_what_ros2_bag_play_skips(tmp_path):
    """Service events, unknown types and non-CDR topics are skipped with a reason each."""
    r2.write_mcap_bag(tmp_path / 'bag', _topics(), _records())
    with open_bag(tmp_path / 'bag') as bag:
        plan = replay_topics(bag, ReplayConfig(), type_known=lambda t: not t.startswith('acme'))
        assert sorted(plan.topics) == [CAMERA, LABEL, GOAL]
        why = dict(plan.skipped)
        assert set(why) == {EVENTS, GIZMO, JSON}
        assert 'service-event' in why[EVENTS] and 'not installed' in why[GIZMO]
        assert 'json' in why[JSON]
        items = list(replay_bag(bag, ReplayConfig(rate=0), plan=plan))
        assert [i.topic for i in items].count(CAMERA) == N
        assert {i.topic for i in items} == {CAMERA, LABEL}


@pytest.mark.parametrize('rows', [False, ('close',), True])
def test_sqlite3_closed_with_metadata_yaml_reads_whatever_the_table_holds(tmp_path, rows):
    """Older writers leave the metadata table empty; a complete metadata.yaml is enough."""
    records = _records()
    r2.write_sqlite3_bag(tmp_path / 'bag', _topics(), records, metadata_row=rows)
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.complete and not bag.problems
        assert bag.topics[GOAL].count == 0
        _expect_all(bag, records)


@pytest.mark.parametrize('older', [3, 2])
def test_sqlite3_older_schemas(tmp_path, older):
    """Humble-era databases (schema 3, or no schema/metadata tables) read the same."""
    records = _records()
    r2.write_sqlite3_bag(tmp_path / 'bag', _topics(), records, older=older, yaml_version=5)
    with open_bag(tmp_path / 'bag') as bag:
        assert bag.complete
        _expect_all(bag, records)


def test_sqlite3_never_closed_is_judged_from_what_is_missing(tmp_path):
    """Killed: no metadata.yaml and only the row written at open. Closed: the .db3 alone."""
    records = _records()
    r2.write_sqlite3_bag(tmp_path / 'killed', _topics(), records, killed=True)
    with pytest.raises(BagError, match='never closed'):
        open_bag(tmp_path / 'killed')
    with open_bag(tmp_path / 'killed', recover=True) as bag:
        _expect_all(bag, records)
    # A closed bag whose metadata.yaml was lost: its closing row says it was closed.
    r2.write_sqlite3_bag(tmp_path / 'closed', _topics(), records, metadata_yaml=False)
    with open_bag(tmp_path / 'closed') as bag:
        assert bag.complete
    db3, = (tmp_path / 'closed').glob('*.db3')
    with open_bag(db3) as bag:
        assert bag.complete
        _expect_all(bag, records)


@pytest.mark.parametrize('journal_mode', ['memory', 'wal'])
def test_reading_a_db3_leaves_nothing_in_the_bag_folder(tmp_path, journal_mode):
    """No -wal, -shm or -journal file appears, and no byte of the bag changes."""
    r2.write_sqlite3_bag(tmp_path / 'bag', _topics(), _records(), journal_mode=journal_mode)
    before = _digest(tmp_path / 'bag')
    with open_bag(tmp_path / 'bag') as bag:
        assert len(list(bag.messages())) == len(_records())
        assert bag.verify() == len(_records())
        assert _digest(tmp_path / 'bag') == before
    assert _digest(tmp_path / 'bag') == before


def test_a_leftover_write_ahead_log_is_recovered_on_a_copy(tmp_path):
    """A WAL never checkpointed: strict open refuses; recover reads it and changes nothing."""
    import sqlite3
    r2.write_sqlite3_bag(tmp_path / 'bag', _topics(), _records()[:5], journal_mode='wal',
                         killed=True)
    db3, = (tmp_path / 'bag').glob('*.db3')
    # A writer that is still open (or was killed): its last commits sit in the -wal file.
    writer = sqlite3.connect(db3)
    writer.execute('PRAGMA wal_autocheckpoint=0')
    writer.execute('INSERT INTO messages (topic_id, timestamp, data) VALUES (1, ?, ?)',
                   (T0 + 10**9, _image(99)))
    writer.commit()
    import shutil
    frozen = tmp_path / 'frozen'
    shutil.copytree(tmp_path / 'bag', frozen)      # the folder as a crash leaves it
    writer.close()
    assert (frozen / (db3.name + '-wal')).stat().st_size > 0
    before = _digest(frozen)
    with pytest.raises(BagError, match='write-ahead log'):
        open_bag(frozen)
    with open_bag(frozen, recover=True) as bag:
        # One frame in the .db3, one in the log.
        assert bag.topics[CAMERA].count == 1 + 1 and bag.problems
    assert _digest(frozen) == before
    with pytest.raises(BagError, match='acme'):
        recover_bag(frozen, tmp_path / 'fixed')
    assert recover_bag(frozen, tmp_path / 'fixed', topics=[CAMERA, LABEL, GOAL]) == 3
    assert _digest(frozen) == before
    with open_bag(tmp_path / 'fixed') as fixed:
        assert fixed.complete and fixed.topics[CAMERA].count == 2


def test_a_flipped_byte_in_a_chunk_is_found_before_anything_is_read(tmp_path):
    """Chunk CRC, data-section CRC and summary CRC: each flip fails verify() with its offset."""
    r2.write_mcap_bag(tmp_path / 'bag', _topics(), _records(), chunk_size=4096)
    path, = (tmp_path / 'bag').glob('*.mcap')
    chunks = r2.chunk_offsets(path)
    assert len(chunks) > 2
    _, start, end = chunks[1]
    r2.flip_byte(path, (start + end) // 2)
    with open_bag(tmp_path / 'bag') as bag:
        with pytest.raises(BagError, match=r'byte offset \d+.*(CRC|decompress)'):
            bag.verify()
    # An uncompressed bag without chunk CRCs (rosbag2's defaults): the data-section CRC, if
    # the writer stored one, still catches a flip in a message's bytes.
    r2.write_mcap_bag(tmp_path / 'plain', _topics(), _records(), compression='',
                      chunk_crc=False, chunk_size=4096)
    path, = (tmp_path / 'plain').glob('*.mcap')
    _, start, end = r2.chunk_offsets(path)[1]
    r2.flip_byte(path, end - 5)
    with open_bag(tmp_path / 'plain') as bag:
        with pytest.raises(BagError, match='data section CRC'):
            bag.verify()
    # A flip in the summary: its own CRC.
    r2.write_mcap_bag(tmp_path / 'summary', _topics(), _records())
    path, = (tmp_path / 'summary').glob('*.mcap')
    data_end = [off for op, off, _ in r2.mcap_records(path) if op == 0x0F][0]
    statistics = [off for op, off, _ in r2.mcap_records(path) if op == 0x0B][0]
    assert statistics > data_end
    r2.flip_byte(path, statistics + 12)
    with open_bag(tmp_path / 'summary') as bag:
        with pytest.raises(BagError, match='summary CRC'):
            bag.verify()


def test_garbage_metadata_yaml_is_one_line(tmp_path):
    """Unparseable YAML or the wrong fields: one line naming the file, no YAML dump."""
    r2.write_mcap_bag(tmp_path / 'bag', _topics(), _records())
    meta = tmp_path / 'bag' / 'metadata.yaml'
    for text in ('rosbag2_bagfile_information: {version: [9\n  storage: "\n\t: :\n',
                 'rosbag2_bagfile_information:\n  version: 9\n',
                 '\x00\x01garbage'):
        meta.write_text(text)
        with pytest.raises(BagError) as err:
            open_bag(tmp_path / 'bag')
        message = str(err.value)
        assert '\n' not in message and str(meta) in message and len(message) < 300, message


def test_version_3_paths_start_with_the_bag_folder(tmp_path):
    """rosbag2 up to metadata version 3 wrote 'bag/bag_0.mcap'; it resolves as rosbag2_cpp."""
    records = _records()
    r2.write_mcap_bag(tmp_path / 'bag', _topics(), records, yaml_version=5)
    meta = tmp_path / 'bag' / 'metadata.yaml'
    text = meta.read_text().replace('version: 5', 'version: 3').replace(
        '- bag_0.mcap', '- bag/bag_0.mcap')
    meta.write_text(text)
    with open_bag(tmp_path / 'bag') as bag:
        _expect_all(bag, records)


@pytest.mark.slow
def test_replay_node_plays_a_rosbag2_bag_and_names_what_it_skips(tmp_path):
    """The node on a C++-recorder bag: camera and labels play, one warning per skipped topic."""
    r2.write_mcap_bag(tmp_path / 'bag', _topics(), _records())
    with Probe('rosbag2_probe') as probe:
        probe.subscribe(Image, CAMERA, r2_qos_best_effort())
        probe.subscribe(String, LABEL, r2_qos_reliable())
        params = {'bag': str(tmp_path / 'bag'), 'rate': 0.0, 'wait_for_subscribers': 1}
        with NodeProcess('replay', params=params) as node:
            code = node.wait(30.0)
        probe.wait_for(lambda: len(probe.messages(LABEL)) >= 4, 5.0)
        time.sleep(0.2)
    assert code == 0, node.output
    assert len(probe.messages(LABEL)) == 4
    skipped = [ln for ln in node.output.splitlines() if 'skipping' in ln]
    assert len(skipped) == 3, node.output
    for topic in (EVENTS, GIZMO, JSON):
        assert sum(topic in ln for ln in skipped) == 1


def r2_qos_best_effort():
    """A deep best-effort reader."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


def r2_qos_reliable():
    """A deep reliable reader."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

"""The rosbag2 file builder (test/rosbag2_files.py) writes files that third-party readers accept.

Every bag is read back with the ``mcap`` package (CRCs validated) and with ``rosbags``; none of
the project's own code is involved.
"""
import hashlib
import io
import sqlite3
import struct
import zlib

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import breakup_chunk, CRCValidationError, StreamReader
import numpy as np
import pytest
import rosbag2_files as rf
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml
import zstandard

TS = get_typestore(Stores.ROS2_JAZZY)
# example_interfaces is not in the Jazzy typestore; rosbags names .srv parts pkg/srv/msg/X, so
# register the same layout under msg names: the CDR bytes do not carry the type name.
TS.register({
    **get_types_from_msg('int64 a\nint64 b\n', 'test_srv/msg/AddTwoIntsRequest'),
    **get_types_from_msg('int64 sum\n', 'test_srv/msg/AddTwoIntsResponse'),
    **get_types_from_msg(
        'service_msgs/ServiceEventInfo info\ntest_srv/AddTwoIntsRequest[<=1] request\n'
        'test_srv/AddTwoIntsResponse[<=1] response\n', 'test_srv/msg/AddTwoIntsEvent'),
})
T0 = 1_700_000_000_000_000_000
SRV_TYPE = 'example_interfaces/srv/AddTwoInts_Event'
SRV_DEF = ('service_msgs/ServiceEventInfo info\nAddTwoInts_Request[<=1] request\n'
           'AddTwoInts_Response[<=1] response\n')


def _definition(msgtype):
    return TS.generate_msgdef(msgtype, ros_version=2)[0]


def _string(i):
    msg = TS.types['std_msgs/msg/String'](data=f'hello number {i} ' * 12)
    return TS.serialize_cdr(msg, 'std_msgs/msg/String')


def _image(i, stamp):
    t = TS.types
    header = t['std_msgs/msg/Header'](
        stamp=t['builtin_interfaces/msg/Time'](sec=stamp // 10**9, nanosec=stamp % 10**9),
        frame_id='camera')
    msg = t['sensor_msgs/msg/Image'](header=header, height=4, width=8, encoding='mono8',
                                     is_bigendian=0, step=8,
                                     data=(np.arange(32, dtype=np.uint8) + i).astype(np.uint8))
    return TS.serialize_cdr(msg, 'sensor_msgs/msg/Image')


def _service_event(i, stamp):
    t = TS.types
    info = t['service_msgs/msg/ServiceEventInfo'](
        event_type=0, stamp=t['builtin_interfaces/msg/Time'](sec=stamp // 10**9, nanosec=0),
        client_gid=np.arange(16, dtype=np.uint8), sequence_number=i)
    msg = t['test_srv/msg/AddTwoIntsEvent'](
        info=info, request=[t['test_srv/msg/AddTwoIntsRequest'](a=i, b=2 * i)], response=[])
    return TS.serialize_cdr(msg, 'test_srv/msg/AddTwoIntsEvent')


TOPICS = [
    rf.Topic('/chatter', 'std_msgs/msg/String', [rf.as_recorded(rf.reliable_qos())],
             definition=_definition('std_msgs/msg/String'),
             type_hash=TS.hash_rihs01('std_msgs/msg/String')),
    rf.Topic('/camera/image_raw', 'sensor_msgs/msg/Image', [rf.sensor_qos()],
             definition=_definition('sensor_msgs/msg/Image'),
             type_hash=TS.hash_rihs01('sensor_msgs/msg/Image')),
    # Registered, never written: its Schema and Channel exist only in the MCAP summary.
    rf.Topic('/map', 'nav_msgs/msg/OccupancyGrid', [rf.latched_qos()],
             definition=_definition('nav_msgs/msg/OccupancyGrid'),
             type_hash=TS.hash_rihs01('nav_msgs/msg/OccupancyGrid')),
    rf.Topic('/add_two_ints/_service_event', SRV_TYPE, [rf.reliable_qos()], definition=SRV_DEF,
             type_hash='RIHS01_' + '0' * 64),
]


def _messages(n=30):
    out = []
    for i in range(n):
        stamp = T0 + i * 10_000_000
        if i % 3 == 0:
            out.append(('/camera/image_raw', stamp, _image(i, stamp)))
        elif i % 5 == 1:
            out.append(('/add_two_ints/_service_event', stamp, _service_event(i, stamp)))
        else:
            out.append(('/chatter', stamp, _string(i)))
    return out


MESSAGES = _messages()


def _mcap_messages(path):
    """Return (topic, log time, data) in file order, chunk CRCs validated."""
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        return [(ch.topic, m.log_time, m.data)
                for _, ch, m in reader.iter_messages(log_time_order=False)]


def _summary(path):
    with open(path, 'rb') as f:
        return make_reader(f).get_summary()


def _data_section(path):
    """Return the records up to DataEnd (chunks opened), validating chunk and data CRCs."""
    records = []
    with open(path, 'rb') as f:
        for record in StreamReader(f, validate_crcs=True).records:
            records.append(record)
            if isinstance(record, DataEnd):
                break
    return records


def _check_summary(path):
    """Check the summary CRC and that each SummaryOffset spans exactly its group's records."""
    data = path.read_bytes()
    footer_at = len(data) - 8 - (1 + 8 + 20)
    op, length, start, offsets, crc = struct.unpack_from('<BQQQI', data, footer_at)
    assert (op, length) == (0x02, 20)
    assert offsets > start > 0
    assert crc == zlib.crc32(data[start:footer_at + 1 + 8 + 16])
    assert data.endswith(rf.MCAP_MAGIC)
    records = [r for r in rf.mcap_records(path) if r[1] >= start]
    groups = {}
    for opcode, at, end in records:
        if opcode == 0x0E:
            group_op, group_start, group_length = struct.unpack_from('<BQQ', data, at + 9)
            groups[group_op] = (group_start, group_start + group_length)
    assert records[0][1] == start
    # libmcap's group order: schemas, channels, statistics, chunk indexes, metadata indexes.
    assert [g for g in (0x03, 0x04, 0x0B, 0x08, 0x0D) if g in groups] == list(groups)
    for opcode, at, end in records:
        if opcode not in (0x0E, 0x02):
            first, last = groups[opcode]
            assert first <= at < end <= last
    for group_op, (first, last) in groups.items():
        inside = [r for r in records if first <= r[1] < last]
        assert inside[0][1] == first and inside[-1][2] == last
        assert {r[0] for r in inside} == {group_op}


def _rosbags_messages(bag_dir):
    with Reader(bag_dir) as reader:
        conns = {c.topic: c for c in reader.connections}
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    return conns, got


def _yaml_info(bag_dir):
    return yaml.safe_load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


@pytest.mark.parametrize('compression', ['zstd', 'lz4', ''])
def test_mcap_reads_back_with_mcap_and_rosbags(tmp_path, compression):
    """Messages, channels (incl. the message-less one), counts and CRCs agree with both."""
    bag = tmp_path / 'bag'
    paths = rf.write_mcap_bag(bag, TOPICS, MESSAGES, compression=compression, chunk_size=4096)
    assert paths == [bag / 'bag_0.mcap']
    path = paths[0]
    assert _mcap_messages(path) == MESSAGES
    _check_summary(path)
    _data_section(path)  # validates every chunk CRC and the data-section CRC

    summary = _summary(path)
    assert {c.topic for c in summary.channels.values()} == {t.name for t in TOPICS}
    assert [summary.channels[i].topic for i in (1, 2, 3, 4)] == [t.name for t in TOPICS]
    assert {s.name for s in summary.schemas.values()} == {t.type for t in TOPICS}
    stats = summary.statistics
    assert stats.message_count == len(MESSAGES)
    assert (stats.channel_count, stats.schema_count, stats.metadata_count) == (4, 4, 2)
    assert stats.message_start_time == MESSAGES[0][1]
    assert stats.message_end_time == MESSAGES[-1][1]
    want = {}
    for name, _, _ in MESSAGES:
        want[name] = want.get(name, 0) + 1
    assert {summary.channels[c].topic: n for c, n in stats.channel_message_counts.items()} == want
    assert stats.chunk_count == len(summary.chunk_indexes) > 1
    assert {c.compression for c in summary.chunk_indexes} == {compression}
    for index in summary.chunk_indexes:
        # A chunk closes after the message that takes it to chunk_size, or at close.
        assert index.uncompressed_size >= 4096 or index is summary.chunk_indexes[-1]

    chatter = summary.channels[1]
    assert chatter.message_encoding == 'cdr'
    assert chatter.metadata['topic_type_hash'] == TS.hash_rihs01('std_msgs/msg/String')
    qos = yaml.safe_load(chatter.metadata['offered_qos_profiles'])
    assert qos == [rf.as_recorded(rf.reliable_qos())]
    assert qos[0]['history'] == 'unknown' and qos[0]['reliability'] == 'reliable'
    image_schema = summary.schemas[summary.channels[2].schema_id]
    assert (image_schema.name, image_schema.encoding) == ('sensor_msgs/msg/Image', 'ros2msg')
    assert image_schema.data.decode() == _definition('sensor_msgs/msg/Image')
    with open(path, 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert (header.profile, header.library) == ('ros2', 'libmcap 1.4.0')
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == \
            [('rosbag2', {'ROS_DISTRO': 'jazzy'})] * 2

    conns, got = _rosbags_messages(bag)
    assert got == MESSAGES
    assert conns['/map'].msgcount == 0
    assert conns['/camera/image_raw'].msgtype == 'sensor_msgs/msg/Image'
    assert conns['/add_two_ints/_service_event'].msgtype == SRV_TYPE
    assert conns['/add_two_ints/_service_event'].msgcount == want['/add_two_ints/_service_event']
    sensor = conns['/camera/image_raw'].ext.offered_qos_profiles[0]
    assert (sensor.reliability, sensor.durability, sensor.depth) == (
        QosReliability.BEST_EFFORT, QosDurability.VOLATILE, 5)
    latched = conns['/map'].ext.offered_qos_profiles[0]
    assert (latched.reliability, latched.durability, latched.depth) == (
        QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, 1)
    assert conns['/chatter'].ext.offered_qos_profiles[0].history == QosHistory.UNKNOWN
    event = TS.deserialize_cdr(got[1][2], 'test_srv/msg/AddTwoIntsEvent')
    assert (event.request[0].a, event.request[0].b, event.info.sequence_number) == (1, 2, 1)


def test_summary_only_channel(tmp_path):
    """A registered topic without messages has Schema/Channel records only in the summary."""
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, MESSAGES, chunk_size=4096)[0]
    data = _data_section(path)
    data_channels = [r.topic for r in data if isinstance(r, Channel)]
    data_schemas = [r.name for r in data if isinstance(r, Schema)]
    assert '/map' not in data_channels
    assert 'nav_msgs/msg/OccupancyGrid' not in data_schemas
    assert sorted(data_channels) == sorted({m[0] for m in MESSAGES})
    assert '/map' in {c.topic for c in _summary(path).channels.values()}
    assert 'nav_msgs/msg/OccupancyGrid' in {s.name for s in _summary(path).schemas.values()}
    # Each channel's Schema (first use of the type) and Channel come right before its first
    # message, in the data order the messages arrived in.
    inner = [r for r in data if isinstance(r, (Schema, Channel, Message))]
    schemas, channels = set(), {}
    expected = []
    for record in inner:
        if isinstance(record, Message):
            if record.channel_id not in channels:
                channel = [c for c in inner if isinstance(c, Channel)
                           and c.id == record.channel_id][0]
                if channel.schema_id not in schemas:
                    schemas.add(channel.schema_id)
                    expected.append(('schema', channel.schema_id))
                channels[record.channel_id] = channel
                expected.append(('channel', record.channel_id))
            expected.append(('message', record.channel_id))
    kinds = {Schema: 'schema', Channel: 'channel', Message: 'message'}
    assert [(kinds[type(r)], r.channel_id if isinstance(r, Message) else r.id)
            for r in inner] == expected
    # The rosbag2 metadata records: right after the header and right before DataEnd.
    assert isinstance(data[1], Metadata) and isinstance(data[-2], Metadata)


def test_message_and_chunk_indexes_point_at_their_records(tmp_path):
    """MessageIndex offsets hit message records in the uncompressed chunk; ChunkIndex offsets."""
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, MESSAGES, compression='lz4',
                             chunk_size=3000)[0]
    raw = path.read_bytes()
    summary = _summary(path)
    records = rf.mcap_records(path)
    by_offset = {at: (op, end) for op, at, end in records}
    assert [a for a, _, _ in rf.chunk_offsets(path)] == \
        [c.chunk_start_offset for c in summary.chunk_indexes]
    for index, (at, start, end) in zip(summary.chunk_indexes, rf.chunk_offsets(path)):
        assert by_offset[at] == (0x06, at + index.chunk_length) and end == at + index.chunk_length
        assert end - start == index.compressed_size
        chunk = next(StreamReader(io.BytesIO(raw[at:end]), skip_magic=True,
                                  emit_chunks=True).records)
        assert isinstance(chunk, Chunk)
        body = breakup_chunk(chunk, validate_crc=True)
        uncompressed = chunk.data if index.compression == '' else None
        total = 0
        for cid, offset in index.message_index_offsets.items():
            op, mend = by_offset[offset]
            assert op == 0x07
            mi = next(StreamReader(io.BytesIO(raw[offset:mend]), skip_magic=True).records)
            assert isinstance(mi, MessageIndex) and mi.channel_id == cid
            msgs = [r for r in body if isinstance(r, Message) and r.channel_id == cid]
            assert [t for t, _ in mi.records] == [m.log_time for m in msgs]
            total += len(mi.records)
            if uncompressed is not None:
                for t, off in mi.records:
                    assert uncompressed[off] == 0x05
                    assert struct.unpack_from('<HIQ', uncompressed, off + 9) == (cid, 0, t)
        assert total == sum(isinstance(r, Message) for r in body)
        assert index.message_index_length == sum(
            by_offset[o][1] - o for o in index.message_index_offsets.values())


def test_uncompressed_chunk_offsets_are_exact(tmp_path):
    """With uncompressed chunks the message index offsets address the record bytes directly."""
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, MESSAGES, compression='',
                             chunk_size=3000)[0]
    raw = path.read_bytes()
    for at, start, end in rf.chunk_offsets(path):
        records = raw[start:end]
        pos, stamps = 0, []
        while pos < len(records):
            op, length = struct.unpack_from('<BQ', records, pos)
            if op == 0x05:
                stamps.append(struct.unpack_from('<Q', records, pos + 9 + 6)[0])
            pos += 9 + length
        assert pos == len(records) and stamps


def test_split_bag(tmp_path):
    """Each split file is complete, lists every topic in its summary, and re-registers topics."""
    bag = tmp_path / 'split'
    paths = rf.write_mcap_bag(bag, TOPICS, MESSAGES, split_every=12, chunk_size=4096)
    assert [p.name for p in paths] == ['split_0.mcap', 'split_1.mcap', 'split_2.mcap']
    got = []
    for i, path in enumerate(paths):
        _check_summary(path)
        part = MESSAGES[12 * i:12 * (i + 1)]
        assert _mcap_messages(path) == part
        got += part
        summary = _summary(path)
        assert {c.topic for c in summary.channels.values()} == {t.name for t in TOPICS}
        assert summary.statistics.message_count == len(part)
        data_channels = {r.topic for r in _data_section(path) if isinstance(r, Channel)}
        assert data_channels == {m[0] for m in part}
    assert got == MESSAGES
    ids = [{c.topic: c.id for c in _summary(p).channels.values()} for p in paths]
    assert ids[0]['/chatter'] == 1 and ids[1]['/chatter'] == 4  # unordered_map order differs
    assert ids[1] == ids[2]
    info = _yaml_info(bag)
    assert info['relative_file_paths'] == [p.name for p in paths]
    assert [f['message_count'] for f in info['files']] == [12, 12, 6]
    assert [f['starting_time']['nanoseconds_since_epoch'] for f in info['files']] == \
        [MESSAGES[0][1], MESSAGES[12][1], MESSAGES[24][1]]
    assert info['files'][2]['duration']['nanoseconds'] == MESSAGES[-1][1] - MESSAGES[24][1]
    assert info['message_count'] == len(MESSAGES)
    assert info['duration']['nanoseconds'] == MESSAGES[-1][1] - MESSAGES[0][1]
    conns, from_rosbags = _rosbags_messages(bag)
    assert from_rosbags == MESSAGES
    assert conns['/map'].msgcount == 0


def test_split_topic_order_is_configurable(tmp_path):
    """split_topic_order gives the re-registration order of the later files."""
    order = [t.name for t in TOPICS]
    paths = rf.write_mcap_bag(tmp_path / 'b', TOPICS, MESSAGES, split_every=20,
                              split_topic_order=order)
    assert [c.topic for c in _summary(paths[1]).channels.values()] == order
    with pytest.raises(ValueError):
        rf.write_mcap_bag(tmp_path / 'c', TOPICS, MESSAGES, split_topic_order=order[:2])


def test_rosbag2_out_of_the_box_mcap(tmp_path):
    """ROSBAG2_MCAP_DEFAULTS: uncompressed chunks, chunk and data CRC 0, summary CRC set."""
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, MESSAGES, chunk_size=4096,
                             **rf.ROSBAG2_MCAP_DEFAULTS)[0]
    data = _data_section(path)
    chunks = [r for r in StreamReader(str(path), emit_chunks=True).records
              if isinstance(r, Chunk)]
    assert chunks and {(c.compression, c.uncompressed_crc) for c in chunks} == {('', 0)}
    assert data[-1].data_section_crc == 0
    _check_summary(path)
    assert _mcap_messages(path) == MESSAGES


def test_crcs_are_real(tmp_path):
    """Chunk and data-section CRCs are the CRC32s of the spec."""
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, MESSAGES, chunk_size=4096)[0]
    raw = path.read_bytes()
    data_end = [at for op, at, _ in rf.mcap_records(path) if op == 0x0F][0]
    assert _data_section(path)[-1].data_section_crc == zlib.crc32(raw[:data_end])
    for record in StreamReader(str(path), emit_chunks=True).records:
        if isinstance(record, Chunk):
            records = breakup_chunk(record)
            assert records and record.uncompressed_crc != 0


def _noise(i):
    """Return 4 KiB that neither zstd nor lz4 can shrink, the same on every run."""
    return b''.join(hashlib.sha512(bytes([i, j])).digest() for j in range(64))


def test_compression_quirks(tmp_path):
    """Chunks under 1 KiB or that do not shrink by 2 % are stored uncompressed."""
    tiny = TS.serialize_cdr(TS.types['std_msgs/msg/String'](data='hi'), 'std_msgs/msg/String')
    small = [('/chatter', T0 + i, tiny) for i in range(3)]
    path = rf.write_mcap_bag(tmp_path / 'a', TOPICS, small)[0]
    assert [c.compression for c in _summary(path).chunk_indexes] == ['']
    path = rf.write_mcap_bag(tmp_path / 'b', TOPICS, small, force_compression=True)[0]
    assert [c.compression for c in _summary(path).chunk_indexes] == ['zstd']
    assert _mcap_messages(path) == small
    noise = [('/chatter', T0 + i, hashlib.sha512(bytes([i])).digest() * 40) for i in range(4)]
    path = rf.write_mcap_bag(tmp_path / 'c', TOPICS, noise, chunk_size=1 << 20)[0]
    assert [c.compression for c in _summary(path).chunk_indexes] == ['zstd']  # repeats shrink
    random = [('/chatter', T0 + i, _noise(i)) for i in range(4)]
    path = rf.write_mcap_bag(tmp_path / 'd', TOPICS, random, compression='lz4')[0]
    assert [c.compression for c in _summary(path).chunk_indexes] == ['']
    assert _mcap_messages(path) == random


def test_flipped_byte_in_compressed_chunk_is_detected(tmp_path):
    """flip_byte inside a chunk's compressed data breaks decompression or the chunk CRC."""
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, MESSAGES, chunk_size=4096)[0]
    at, start, end = rf.chunk_offsets(path)[0]
    original = path.read_bytes()
    rf.flip_byte(path, (start + end) // 2, 0x40)
    changed = path.read_bytes()
    assert [i for i in range(len(original)) if original[i] != changed[i]] == [(start + end) // 2]
    # zstd frames carry no checksum here: the damage surfaces as a chunk CRC mismatch (or as a
    # decompression error, depending on the byte).
    with pytest.raises((CRCValidationError, zstandard.ZstdError)):
        _mcap_messages(path)
    with pytest.raises(ValueError):
        rf.flip_byte(path, len(original))


def test_killed_recorder_leaves_a_prefix(tmp_path):
    """killed: the file is the closed file cut after its last complete chunk; no metadata.yaml."""
    closed = rf.write_mcap_bag(tmp_path / 'a', TOPICS, MESSAGES, chunk_size=4096)[0]
    killed = rf.write_mcap_bag(tmp_path / 'b', TOPICS, MESSAGES, chunk_size=4096,
                               killed=True)
    assert [p.name for p in killed] == ['b_0.mcap']
    cut = killed[0].read_bytes()
    assert closed.read_bytes().startswith(cut)
    assert not (tmp_path / 'b' / 'metadata.yaml').exists()
    ops = [op for op, _, _ in rf.mcap_records(killed[0])]
    assert ops[:2] == [0x01, 0x0C] and ops[-1] == 0x07 and 0x0F not in ops
    summary = _summary(closed)
    kept = [c for c in summary.chunk_indexes
            if c.chunk_start_offset + c.chunk_length <= len(cut)]
    assert 0 < len(kept) < len(summary.chunk_indexes)


def test_stamps_out_of_order_and_empty_bag(tmp_path):
    """Messages stay in arrival order; duration is kept the way rosbag2 updates it."""
    stamps = [T0 + 10, T0 + 20, T0 + 5]
    msgs = [('/chatter', t, _string(i)) for i, t in enumerate(stamps)]
    path = rf.write_mcap_bag(tmp_path / 'bag', TOPICS, msgs)[0]
    assert _mcap_messages(path) == msgs
    stats = _summary(path).statistics
    assert (stats.message_start_time, stats.message_end_time) == (T0 + 5, T0 + 20)
    info = _yaml_info(tmp_path / 'bag')
    assert info['starting_time']['nanoseconds_since_epoch'] == T0 + 5
    assert info['duration']['nanoseconds'] == 10  # not 15: rosbag2 never revisits it
    rf.write_mcap_bag(tmp_path / 'empty', TOPICS, [])
    info = _yaml_info(tmp_path / 'empty')
    assert info['starting_time']['nanoseconds_since_epoch'] == 2**63 - 1
    assert info['message_count'] == 0 and info['files'][0]['message_count'] == 0
    assert _summary(tmp_path / 'empty' / 'empty_0.mcap').chunk_indexes == []
    with pytest.raises(ValueError):
        rf.write_mcap_bag(tmp_path / 'x', TOPICS, [('/nope', T0, b'')])


def test_metadata_yaml_layout(tmp_path):
    """metadata.yaml v9 as rosbag2 Jazzy writes it; v5 keeps QoS as one YAML string of ints."""
    bag = tmp_path / 'bag'
    rf.write_mcap_bag(bag, TOPICS, MESSAGES)
    info = _yaml_info(bag)
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert (info['version'], info['storage_identifier']) == (9, 'mcap')
    assert info['ros_distro'] == 'jazzy'
    assert info['custom_data'] is None and info['compression_format'] == ''
    topics = {e['topic_metadata']['name']: e for e in info['topics_with_message_count']}
    assert topics['/map']['message_count'] == 0
    assert topics['/map']['topic_metadata']['offered_qos_profiles'] == [rf.latched_qos()]
    assert topics['/map']['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    assert rf.latched_qos()['deadline'] == {'sec': 9223372036, 'nsec': 854775807}

    old = tmp_path / 'old'
    path = rf.write_mcap_bag(old, TOPICS, MESSAGES, yaml_version=5)[0]
    info = _yaml_info(old)
    assert info['version'] == 5 and 'ros_distro' not in info and 'custom_data' not in info
    meta = {e['topic_metadata']['name']: e['topic_metadata']
            for e in info['topics_with_message_count']}['/camera/image_raw']
    assert 'type_description_hash' not in meta
    assert yaml.safe_load(meta['offered_qos_profiles']) == [
        dict(rf.sensor_qos(), history=1, reliability=2, durability=2, liveliness=1)]
    channel = [c for c in _summary(path).channels.values() if c.topic == '/map'][0]
    assert list(channel.metadata) == ['offered_qos_profiles']
    with open(path, 'rb') as f:
        assert list(make_reader(f).iter_metadata()) == []
    assert _rosbags_messages(old)[1] == MESSAGES
    rf.write_mcap_bag(tmp_path / 'none', TOPICS, MESSAGES, metadata_yaml=False)
    assert not (tmp_path / 'none' / 'metadata.yaml').exists()


def _db(path):
    return sqlite3.connect(f'file:{path}?mode=ro', uri=True)


def test_sqlite3_bag(tmp_path):
    """Jazzy schema, two metadata rows, rows in arrival order; rosbags returns the messages."""
    bag = tmp_path / 'bag'
    paths = rf.write_sqlite3_bag(bag, TOPICS, MESSAGES)
    assert paths == [bag / 'bag_0.db3']
    raw = paths[0].read_bytes()
    assert raw[:16] == b'SQLite format 3\x00' and raw[18:20] == b'\x01\x01'
    conn = _db(paths[0])
    try:
        sql = dict(conn.execute("SELECT name, sql FROM sqlite_master WHERE type = 'table'"))
        assert set(sql) == {'schema', 'metadata', 'topics', 'message_definitions', 'messages'}
        assert 'type_description_hash TEXT NOT NULL' in sql['topics']
        assert conn.execute('SELECT * FROM schema').fetchall() == [(4, 'jazzy')]
        rows = conn.execute('SELECT metadata_version, metadata FROM metadata ORDER BY id')
        (v1, first), (v2, last) = rows.fetchall()
        assert v1 == v2 == 9
        first, last = yaml.safe_load(first), yaml.safe_load(last)
        assert first['message_count'] == 0 and first['topics_with_message_count'] == []
        assert first['starting_time']['nanoseconds_since_epoch'] == 2**63 - 1
        assert last == _yaml_info(bag)
        topics = conn.execute('SELECT id, name, type, serialization_format, offered_qos_profiles,'
                              ' type_description_hash FROM topics ORDER BY id').fetchall()
        assert [t[1] for t in topics] == [t.name for t in TOPICS]
        assert yaml.safe_load(topics[1][4]) == [rf.sensor_qos()]
        defs = conn.execute('SELECT topic_type, encoding, encoded_message_definition, '
                            'type_description_hash FROM message_definitions').fetchall()
        assert [d[:2] for d in defs] == [(t.type, 'ros2msg') for t in TOPICS]
        names = {t[0]: t[1] for t in topics}
        stored = [(names[tid], ts, bytes(d)) for tid, ts, d in conn.execute(
            'SELECT topic_id, timestamp, data FROM messages ORDER BY id')]
        assert stored == MESSAGES
    finally:
        conn.close()
    conns, got = _rosbags_messages(bag)
    assert got == MESSAGES
    assert conns['/map'].msgcount == 0
    assert conns['/camera/image_raw'].msgdef.data == _definition('sensor_msgs/msg/Image')
    with pytest.raises(FileExistsError):
        rf.write_sqlite3_bag(bag, TOPICS, MESSAGES)


def test_sqlite3_wal_and_metadata_rows(tmp_path):
    """WAL header without a -wal file left; metadata rows as asked; killed keeps the open row."""
    bag = tmp_path / 'wal'
    path = rf.write_sqlite3_bag(bag, TOPICS, MESSAGES, journal_mode='wal')[0]
    assert path.read_bytes()[18:20] == b'\x02\x02'
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'wal_0.db3']
    assert _rosbags_messages(bag)[1] == MESSAGES
    for i, (rows, want) in enumerate(((False, 0), (('open',), 1), (('close',), 1))):
        path = rf.write_sqlite3_bag(tmp_path / f'rows{i}', TOPICS, MESSAGES,
                                    metadata_row=rows)[0]
        conn = _db(path)
        assert conn.execute('SELECT COUNT(*) FROM metadata').fetchone()[0] == want
        conn.close()
    path = rf.write_sqlite3_bag(tmp_path / 'killed', TOPICS, MESSAGES, killed=True)[0]
    conn = _db(path)
    (text,), = conn.execute('SELECT metadata FROM metadata').fetchall()
    assert yaml.safe_load(text)['message_count'] == 0
    assert conn.execute('SELECT COUNT(*) FROM messages').fetchone()[0] == len(MESSAGES)
    conn.close()
    assert not (tmp_path / 'killed' / 'metadata.yaml').exists()


@pytest.mark.parametrize('older', [True, 2])
def test_sqlite3_older_schema(tmp_path, older):
    """Schema 3 (schema+metadata tables, no hashes/definitions) and 2 (neither) stay readable."""
    bag = tmp_path / 'old'
    path = rf.write_sqlite3_bag(bag, TOPICS, MESSAGES, older=older, yaml_version=5)[0]
    conn = _db(path)
    try:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        columns = [r[1] for r in conn.execute('PRAGMA table_info(topics)')]
        assert 'type_description_hash' not in columns and 'message_definitions' not in tables
        if older is True:
            assert tables == {'schema', 'metadata', 'topics', 'messages'}
            assert conn.execute('SELECT * FROM schema').fetchall() == [(3, 'humble')]
            assert conn.execute('SELECT COUNT(*) FROM metadata').fetchone()[0] == 2
        else:
            assert tables == {'topics', 'messages'}
        qos = conn.execute("SELECT offered_qos_profiles FROM topics WHERE name = '/map'")
        assert yaml.safe_load(qos.fetchone()[0])[0]['durability'] == 1
    finally:
        conn.close()
    info = _yaml_info(bag)
    assert info['version'] == 5 and info['storage_identifier'] == 'sqlite3'
    conns, got = _rosbags_messages(bag)
    assert got == MESSAGES
    assert conns['/map'].ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL


def test_qos_helpers():
    """QoS helpers give rosbag2's names, accept rmw ints and refuse unknown values."""
    assert rf.sensor_qos() == rf.qos_profile(reliability=2, durability=2, depth=5)
    assert rf.latched_qos()['durability'] == 'transient_local'
    assert rf.as_recorded(rf.sensor_qos())['history'] == 'unknown'
    assert rf.as_recorded(rf.sensor_qos())['depth'] == 0
    with pytest.raises(ValueError):
        rf.qos_profile(reliability=9)
    with pytest.raises(ValueError):
        rf.Topic('/x', 'std_msgs/msg/String', [{'history': 'keep_last'}])

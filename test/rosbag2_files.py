"""Lay out rosbag2 bags byte by byte, as ROS 2 Jazzy's C++ recorder writes them (test support).

This module is independent of monet_ros: it reimplements what ``ros2 bag record`` leaves on
disk so that the project's reader can be tested against the real thing, quirks included.

MCAP (rosbag2_storage_mcap on the mcap C++ library 1.4.0, ``McapWriter``, profile ``ros2``)

* A channel's Schema and Channel records are written into the data section (inside the open
  chunk) only immediately before that channel's first message. A topic that is registered but
  never written appears only in the summary section.
* Channels and schemas are numbered from 1 in registration order, one schema per type.
* A chunk is closed once its uncompressed records reach ``chunk_size`` (after the message that
  got it there), when a Metadata record is written, and at close. A chunk of less than 1 KiB, or
  one that compresses by less than 2 %, is stored uncompressed (compression ``''``) even when
  compression is asked for, unless ``force_compression``.
* rosbag2 writes a Metadata record ``rosbag2`` = ``{'ROS_DISTRO': 'jazzy'}`` right after the
  Header (when the file is opened) and again just before DataEnd (when it is closed).
* Split bags: ``<dir>_0.mcap``, ``<dir>_1.mcap``, ... each a complete MCAP; on a split every known
  topic is registered again in the new file, in the order of rosbag2's ``std::unordered_map``
  (not the original order, so channel ids differ between files; see ``split_topic_order``).
* Out of the box rosbag2 writes uncompressed chunks with a chunk CRC of 0 and a data-section CRC
  of 0 (``noChunkCRC``, ``compression: None``, ``enableDataCRC`` off); the summary CRC is always
  written. The defaults here (zstd, CRCs on) are those of a storage config
  ``{compression: Zstd, noChunkCRC: false, enableDataCRC: true}``; pass
  ``**ROSBAG2_MCAP_DEFAULTS`` for the out-of-the-box layout.

sqlite3 (rosbag2_storage_sqlite3, schema version 4)

* rosbag2 inserts a ``metadata`` row when it opens the database (the initial metadata: no
  topics, ``starting_time`` = int64 max) and another when it closes it (the final metadata).
  A recorder killed before close leaves only the first row.
* The ``metadata`` column holds the bag metadata YAML *without* the
  ``rosbag2_bagfile_information:`` key (``YAML::Dump`` of the BagMetadata node).

metadata.yaml (version 9): QoS enums as names (``keep_last``, ``best_effort``...), ints before 9.
``starting_time`` and ``duration`` are computed incrementally as SequentialWriter::write does, so
with out-of-order stamps the duration can be shorter than last minus first; an empty bag has
``starting_time`` int64 max.
"""
import dataclasses
import json
import pathlib
import re
import sqlite3
import struct
import zlib

import lz4.frame

try:  # Python 3.14
    from compression import zstd as _zstd
except ImportError:  # pragma: no cover - depends on the interpreter
    try:
        from backports import zstd as _zstd
    except ImportError:
        _zstd = None

__all__ = [
    'ROSBAG2_MCAP_DEFAULTS', 'Topic', 'qos_profile', 'sensor_qos', 'latched_qos',
    'reliable_qos', 'as_recorded', 'write_mcap_bag', 'write_sqlite3_bag', 'mcap_records',
    'chunk_offsets', 'flip_byte',
]

MCAP_MAGIC = b'\x89MCAP0\r\n'
MCAP_LIBRARY = 'libmcap 1.4.0'
DEFAULT_CHUNK_SIZE = 768 * 1024
# What rosbag2_storage_mcap writes with no storage config: write_mcap_bag(..., **this).
ROSBAG2_MCAP_DEFAULTS = {'compression': '', 'chunk_crc': False, 'data_crc': False}

NS_MAX = 2**63 - 1  # std::chrono::nanoseconds::max(): the starting time before any message
INFINITE = {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x06, 0x07, 0x08
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F

# rmw enum values and the names rmw_qos_*_policy_to_str gives them (metadata version 9).
_HISTORY = {'system_default': 0, 'keep_last': 1, 'keep_all': 2, 'unknown': 3}
_RELIABILITY = {'system_default': 0, 'reliable': 1, 'best_effort': 2, 'unknown': 3,
                'best_available': 4}
_DURABILITY = {'system_default': 0, 'transient_local': 1, 'volatile': 2, 'unknown': 3,
               'best_available': 4}
_LIVELINESS = {'system_default': 0, 'automatic': 1, 'manual_by_node': 2, 'manual_by_topic': 3,
               'unknown': 4, 'best_available': 5}
_POLICIES = {'history': _HISTORY, 'reliability': _RELIABILITY, 'durability': _DURABILITY,
             'liveliness': _LIVELINESS}
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


# -- QoS -------------------------------------------------------------------------------------

def qos_profile(*, history='keep_last', depth=10, reliability='reliable', durability='volatile',
                deadline=INFINITE, lifespan=INFINITE, liveliness='automatic',
                liveliness_lease_duration=INFINITE, avoid_ros_namespace_conventions=False):
    """Return one QoS dict as rosbag2 Jazzy writes it (enum names; ints are accepted too)."""
    profile = {'history': history, 'depth': depth, 'reliability': reliability,
               'durability': durability, 'deadline': dict(deadline), 'lifespan': dict(lifespan),
               'liveliness': liveliness,
               'liveliness_lease_duration': dict(liveliness_lease_duration),
               'avoid_ros_namespace_conventions': avoid_ros_namespace_conventions}
    return _normalize_qos(profile)


def sensor_qos(depth=5):
    """Return the QoS of a sensor-data publisher: best effort, volatile, keep last ``depth``."""
    return qos_profile(depth=depth, reliability='best_effort', durability='volatile')


def latched_qos(depth=1):
    """Return the QoS of a latched publisher: reliable, transient local, keep last ``depth``."""
    return qos_profile(depth=depth, reliability='reliable', durability='transient_local')


def reliable_qos(depth=10):
    """Return rclcpp's default publisher QoS: reliable, volatile, keep last ``depth``."""
    return qos_profile(depth=depth)


def as_recorded(profile):
    """Return ``profile`` as a live recorder stores it: history ``unknown``, depth 0.

    The recorder takes offered QoS from graph discovery, which does not carry history or depth;
    real Jazzy bags therefore show ``history: unknown, depth: 0`` (``3`` / ``0`` before v9).
    """
    return dict(_normalize_qos(profile), history='unknown', depth=0)


def _normalize_qos(profile):
    missing = [k for k in _QOS_KEYS if k not in profile]
    if missing:
        raise ValueError(f'QoS dict lacks {missing}')
    out = {}
    for key in _QOS_KEYS:
        value = profile[key]
        if key in _POLICIES:
            names = _POLICIES[key]
            if isinstance(value, bool) or not isinstance(value, (int, str)):
                raise ValueError(f'QoS {key}: {value!r}')
            if isinstance(value, int):
                by_value = {v: k for k, v in names.items()}
                if value not in by_value:
                    raise ValueError(f'QoS {key}: unknown value {value}')
                value = by_value[value]
            elif value not in names:
                raise ValueError(f'QoS {key}: unknown name {value!r}')
        elif isinstance(value, dict):
            value = {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
        out[key] = value
    out['depth'] = int(out['depth'])
    out['avoid_ros_namespace_conventions'] = bool(out['avoid_ros_namespace_conventions'])
    return out


def _qos_node(profile, version):
    """Return one QoS profile as rosbag2 encodes it: enum names from version 9, ints before."""
    node = dict(profile)
    if version < 9:
        for key, names in _POLICIES.items():
            node[key] = names[node[key]]
    return node


def _qos_text(profiles, version):
    """Return ``serialize_rclcpp_qos_vector``: the YAML::Dump of the list (``[]`` when empty)."""
    nodes = [_qos_node(p, version) for p in profiles]
    return '\n'.join(_yaml_lines(nodes, 0)) if nodes else '[]'


# -- topics ----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Topic:
    """A topic the recorder registered: name, type, the QoS its publishers offered, etc.

    ``qos`` is a sequence of QoS dicts (one per publisher; see ``qos_profile``). ``definition`` is
    the message definition text stored as the MCAP schema / sqlite3 message_definitions row
    (encoding ``ros2msg``); empty, rosbag2 stores an empty definition with encoding ``''``, as it
    does for a type it cannot find. ``type_hash`` is the RIHS01 type description hash.
    """

    name: str
    type: str
    qos: tuple = ()
    serialization_format: str = 'cdr'
    definition: str = ''
    type_hash: str = ''

    def __post_init__(self):
        object.__setattr__(self, 'qos', tuple(_normalize_qos(p) for p in self.qos))

    @property
    def definition_encoding(self):
        """``ros2msg``, or ``''`` without a definition."""
        return 'ros2msg' if self.definition else ''


def _check_inputs(topics, messages):
    topics = list(topics)
    names = [t.name for t in topics]
    if len(set(names)) != len(names):
        raise ValueError(f'duplicate topic names in {names}')
    by_name = {t.name: t for t in topics}
    out = []
    for item in messages:
        name, stamp, data = item
        if name not in by_name:
            raise ValueError(f'message on unregistered topic {name!r}')
        if isinstance(stamp, bool) or not isinstance(stamp, int) or not 0 <= stamp < 2**63:
            raise ValueError(f'stamp {stamp!r} is not a non-negative int64 (ns)')
        out.append((name, stamp, bytes(data)))
    return topics, out


class _Timeline:
    """Starting time, duration and per-file counts as rosbag2's SequentialWriter keeps them."""

    def __init__(self, first_path):
        self.start = NS_MAX
        self.duration = 0
        self.files = [{'path': first_path, 'start': NS_MAX, 'duration': 0, 'count': 0}]
        self.first = True

    def split(self, path, stamp):
        self.files.append({'path': path, 'start': stamp, 'duration': 0, 'count': 0})

    def add(self, stamp):
        if self.first:
            self.start = stamp
            self.first = False
        self.start = min(self.start, stamp)
        f = self.files[-1]
        f['start'] = min(f['start'], stamp)
        self.duration = max(self.duration, stamp - self.start)
        f['duration'] = max(f['duration'], stamp - f['start'])
        f['count'] += 1


# -- YAML as yaml-cpp emits it -----------------------------------------------------------------

_PLAIN = re.compile(r'[A-Za-z_/][A-Za-z0-9_/.\-]*\Z')
_YAML_WORDS = {'true', 'false', 'yes', 'no', 'on', 'off', 'null', 'y', 'n'}


def _yaml_scalar(value):
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if _PLAIN.match(value) and value.lower() not in _YAML_WORDS:
        return value
    return json.dumps(value, ensure_ascii=False)


def _yaml_lines(value, indent):
    """Return block-style lines for a non-empty dict or list, indented like yaml-cpp's emitter."""
    pad = ' ' * indent
    lines = []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, (dict, list)) and item:
                lines.append(f'{pad}{key}:')
                lines.extend(_yaml_lines(item, indent + 2))
            elif isinstance(item, (dict, list)):
                lines.append(f'{pad}{key}: ' + ('{}' if isinstance(item, dict) else '[]'))
            else:
                lines.append(f'{pad}{key}: {_yaml_scalar(item)}')
        return lines
    for item in value:
        if isinstance(item, (dict, list)) and item:
            sub = _yaml_lines(item, indent + 2)
            sub[0] = f'{pad}- ' + sub[0][indent + 2:]
            lines.extend(sub)
        elif isinstance(item, (dict, list)):
            lines.append(f'{pad}- ' + ('{}' if isinstance(item, dict) else '[]'))
        else:
            lines.append(f'{pad}- {_yaml_scalar(item)}')
    return lines


def _bag_metadata(*, version, storage, timeline, topics, counts, ros_distro, initial=False):
    """Return the BagMetadata mapping with the fields of metadata ``version``, in order.

    ``initial``: the metadata as it stands when the first storage file is opened (no topics,
    starting time int64 max), which is what rosbag2 stores in the storage at open.
    """
    node = {'version': version, 'storage_identifier': storage}
    if initial:
        files = [{'path': timeline.files[0]['path'], 'start': NS_MAX, 'duration': 0,
                  'count': 0}]
        start, duration, topic_list = NS_MAX, 0, []
    else:
        files, start, duration, topic_list = timeline.files, timeline.start, timeline.duration, \
            topics
    node['duration'] = {'nanoseconds': duration}
    node['starting_time'] = {'nanoseconds_since_epoch': start}
    node['message_count'] = sum(counts.get(t.name, 0) for t in topic_list)
    entries = []
    for topic in topic_list:
        meta = {'name': topic.name, 'type': topic.type,
                'serialization_format': topic.serialization_format}
        if version >= 9:
            meta['offered_qos_profiles'] = [_qos_node(p, version) for p in topic.qos]
        elif version >= 4:
            meta['offered_qos_profiles'] = _qos_text(topic.qos, version)
        if version >= 7:
            meta['type_description_hash'] = topic.type_hash
        entries.append({'topic_metadata': meta, 'message_count': counts.get(topic.name, 0)})
    node['topics_with_message_count'] = entries
    if version >= 3:
        node['compression_format'] = ''
        node['compression_mode'] = ''
    node['relative_file_paths'] = [f['path'] for f in files]
    if version >= 5:
        node['files'] = [{'path': f['path'],
                          'starting_time': {'nanoseconds_since_epoch': f['start']},
                          'duration': {'nanoseconds': f['duration']},
                          'message_count': f['count']} for f in files]
    if version >= 6:
        node['custom_data'] = None
    if version >= 8:
        node['ros_distro'] = ros_distro
    return node


def _write_metadata_yaml(bag_dir, node):
    text = '\n'.join(_yaml_lines({'rosbag2_bagfile_information': node}, 0))
    (bag_dir / 'metadata.yaml').write_text(text, encoding='utf-8')


# -- MCAP --------------------------------------------------------------------------------------

def _u16(v):
    return struct.pack('<H', v)


def _u32(v):
    return struct.pack('<I', v)


def _u64(v):
    return struct.pack('<Q', v)


def _string(text):
    raw = text.encode('utf-8')
    return _u32(len(raw)) + raw


def _map(pairs):
    body = b''.join(pairs)
    return _u32(len(body)) + body


def _record(op, body):
    return struct.pack('<BQ', op, len(body)) + body


def _compress(compression, data):
    if compression == 'zstd':
        if _zstd is not None:
            return _zstd.compress(data, level=1)  # libmcap 1.4's Default level
        import zstandard
        return zstandard.ZstdCompressor(level=1).compress(data)
    if compression == 'lz4':
        # LZ4F_compressFrame with LZ4F_INIT_PREFERENCES: no content size, no checksums.
        return lz4.frame.compress(data, compression_level=0, store_size=False)
    raise ValueError(f'unknown MCAP compression {compression!r} (zstd, lz4 or "")')


class _McapWriter:
    """Imitate the mcap C++ McapWriter (v1.4.0) for one file, building the bytes in memory."""

    def __init__(self, *, compression, chunk_size, chunk_crc, data_crc, force_compression,
                 library):
        if compression not in ('', 'zstd', 'lz4'):
            raise ValueError(f'unknown MCAP compression {compression!r} (zstd, lz4 or "")')
        self.compression = compression
        self.chunk_size = chunk_size
        self.chunk_crc = chunk_crc
        self.data_crc = data_crc
        self.force_compression = force_compression
        self.out = bytearray(MCAP_MAGIC)
        self.out += _record(OP_HEADER, _string('ros2') + _string(library))
        self.schemas = []  # encoded Schema records, id = index + 1
        self.channels = []  # encoded Channel records, id = index + 1
        self.channel_schema = []
        self.written_schemas = set()
        self.channel_counts = {}  # channel id -> messages, from each channel's first message
        self.message_count = 0
        self.stats_start = self.stats_end = 0
        self.chunk = bytearray()
        self.chunk_start, self.chunk_end = None, 0
        self.message_index = {}
        self.chunk_indexes = []
        self.metadata_indexes = []
        self.chunk_count = 0

    def add_schema(self, name, encoding, data):
        sid = len(self.schemas) + 1
        self.schemas.append(_record(OP_SCHEMA, _u16(sid) + _string(name) + _string(encoding)
                                    + _u32(len(data)) + data))
        return sid

    def add_channel(self, schema_id, topic, encoding, metadata):
        cid = len(self.channels) + 1
        meta = _map([_string(k) + _string(v) for k, v in metadata])
        self.channels.append(_record(OP_CHANNEL, _u16(cid) + _u16(schema_id) + _string(topic)
                                     + _string(encoding) + meta))
        self.channel_schema.append(schema_id)
        return cid

    def write_message(self, cid, log_time, data):
        if cid not in self.channel_counts:
            sid = self.channel_schema[cid - 1]
            if sid not in self.written_schemas:
                self.chunk += self.schemas[sid - 1]
                self.written_schemas.add(sid)
            self.chunk += self.channels[cid - 1]
            self.channel_counts[cid] = 0
        offset = len(self.chunk)
        # rosbag2: sequence 0, publish time = log time (the receive time).
        self.chunk += _record(OP_MESSAGE, _u16(cid) + _u32(0) + _u64(log_time) + _u64(log_time)
                              + data)
        if self.message_count == 0:
            self.stats_start = self.stats_end = log_time
        self.stats_start = min(self.stats_start, log_time)
        self.stats_end = max(self.stats_end, log_time)
        self.message_count += 1
        self.channel_counts[cid] += 1
        self.message_index.setdefault(cid, []).append((log_time, offset))
        self.chunk_start = log_time if self.chunk_start is None else min(self.chunk_start,
                                                                         log_time)
        self.chunk_end = max(self.chunk_end, log_time)
        if len(self.chunk) >= self.chunk_size:
            self.close_chunk()

    def close_chunk(self):
        if not self.chunk:
            return
        raw = bytes(self.chunk)
        crc = zlib.crc32(raw) if self.chunk_crc else 0
        compression, stored = '', raw
        if self.compression and (self.force_compression or len(raw) >= 1024):
            packed = _compress(self.compression, raw)
            if self.force_compression or len(raw) / len(packed) >= 1.02:
                compression, stored = self.compression, packed
        start = 0 if self.chunk_start is None else self.chunk_start
        chunk_at = len(self.out)
        self.out += _record(OP_CHUNK, _u64(start) + _u64(self.chunk_end) + _u64(len(raw))
                            + _u32(crc) + _string(compression) + _u64(len(stored)) + stored)
        chunk_length = len(self.out) - chunk_at
        index_at = len(self.out)
        offsets = []
        # std::unordered_map order in C++; channel id order here.
        for cid in sorted(self.message_index):
            entries = self.message_index[cid]
            offsets.append(_u16(cid) + _u64(len(self.out)))
            pairs = b''.join(_u64(t) + _u64(o) for t, o in entries)
            self.out += _record(OP_MESSAGE_INDEX, _u16(cid) + _u32(len(pairs)) + pairs)
        self.chunk_indexes.append(_record(
            OP_CHUNK_INDEX, _u64(start) + _u64(self.chunk_end) + _u64(chunk_at)
            + _u64(chunk_length) + _map(offsets) + _u64(len(self.out) - index_at)
            + _string(compression) + _u64(len(stored)) + _u64(len(raw))))
        self.chunk_count += 1
        self.chunk = bytearray()
        self.chunk_start, self.chunk_end = None, 0
        self.message_index = {}

    def write_metadata(self, name, pairs):
        self.close_chunk()
        at = len(self.out)
        record = _record(OP_METADATA, _string(name)
                         + _map([_string(k) + _string(v) for k, v in pairs]))
        self.out += record
        self.metadata_indexes.append(_record(OP_METADATA_INDEX, _u64(at) + _u64(len(record))
                                             + _string(name)))

    def killed(self):
        """Return the bytes on disk if the recorder dies now: the open chunk is lost."""
        return bytes(self.out)

    def close(self):
        self.close_chunk()
        out = self.out
        out += _record(OP_DATA_END, _u32(zlib.crc32(out) if self.data_crc else 0))
        summary_start = len(out)
        groups = []

        def group(opcode, records):
            at = len(out)
            for rec in records:
                out.extend(rec)
            if records:
                groups.append((opcode, at, len(out) - at))

        group(OP_SCHEMA, self.schemas)
        group(OP_CHANNEL, self.channels)
        counts = _map([_u16(cid) + _u64(n) for cid, n in sorted(self.channel_counts.items())])
        group(OP_STATISTICS, [_record(
            OP_STATISTICS, _u64(self.message_count) + _u16(len(self.schemas))
            + _u32(len(self.channels)) + _u32(0) + _u32(len(self.metadata_indexes))
            + _u32(self.chunk_count) + _u64(self.stats_start) + _u64(self.stats_end) + counts)])
        group(OP_CHUNK_INDEX, self.chunk_indexes)
        group(OP_METADATA_INDEX, self.metadata_indexes)
        summary_offset_start = len(out)
        for opcode, at, length in groups:
            out += _record(OP_SUMMARY_OFFSET, bytes([opcode]) + _u64(at) + _u64(length))
        out += struct.pack('<BQ', OP_FOOTER, 20) + _u64(summary_start) + _u64(summary_offset_start)
        out += _u32(zlib.crc32(out[summary_start:]))
        out += MCAP_MAGIC
        return bytes(out)


def _register(writer, topics, version):
    """Run MCAPStorage::create_topic for each topic: schema per new type, then the channel."""
    schema_ids, channel_ids = {}, {}
    for topic in topics:
        if topic.type not in schema_ids:
            schema_ids[topic.type] = writer.add_schema(
                topic.type, topic.definition_encoding, topic.definition.encode('utf-8'))
        metadata = [('offered_qos_profiles', _qos_text(topic.qos, version))]
        if version >= 7:
            metadata.append(('topic_type_hash', topic.type_hash))
        # KeyValueMap is a std::unordered_map: libstdc++ iterates the later insertion first.
        channel_ids[topic.name] = writer.add_channel(
            schema_ids[topic.type], topic.name, topic.serialization_format, metadata[::-1])
    return channel_ids


def write_mcap_bag(bag_dir, topics, messages, *, compression='zstd', chunk_size=DEFAULT_CHUNK_SIZE,
                   split_every=None, metadata_yaml=True, yaml_version=9, chunk_crc=True,
                   data_crc=True, force_compression=False, killed=False,
                   split_topic_order=None, ros_distro='jazzy', library=MCAP_LIBRARY):
    """Write a rosbag2 MCAP bag at ``bag_dir``; return its storage files in order.

    ``topics``: the Topic list in registration order. ``messages``: (topic name, log time ns,
    raw CDR bytes) in arrival order (written as given, not sorted). ``split_every``: start a new
    file before every ``split_every``-th message. ``split_topic_order``: topic names in the order
    rosbag2's ``std::unordered_map`` holds them, used to register topics again in each split file
    and to list them in metadata.yaml (default: reversed registration order). ``yaml_version``
    < 9 writes QoS as ints (and, as that writer generation did, below 8 no ``rosbag2`` Metadata
    records and below 7 no ``topic_type_hash``). ``killed``: the recorder died after its last
    message: the last file ends after its last complete chunk (the open chunk, DataEnd, summary
    and footer are lost) and there is no metadata.yaml.
    """
    bag_dir = pathlib.Path(bag_dir)
    topics, messages = _check_inputs(topics, messages)
    if split_every is not None and split_every < 1:
        raise ValueError('split_every must be a positive message count')
    map_order = _map_order(topics, split_topic_order)
    bag_dir.mkdir(parents=True, exist_ok=True)
    options = {'compression': compression, 'chunk_size': chunk_size, 'chunk_crc': chunk_crc,
               'data_crc': data_crc, 'force_compression': force_compression,
               'library': library}
    distro = [('ROS_DISTRO', ros_distro)]
    paths = []

    def open_file(order):
        path = bag_dir / f'{bag_dir.name}_{len(paths)}.mcap'
        paths.append(path)
        writer = _McapWriter(**options)
        if yaml_version >= 8:
            writer.write_metadata('rosbag2', distro)  # update_metadata() right after open
        return writer, _register(writer, order, yaml_version)

    writer, channel_ids = open_file(topics)
    timeline = _Timeline(paths[0].name)
    counts = {}
    for i, (name, stamp, data) in enumerate(messages):
        if split_every and i and i % split_every == 0:
            if yaml_version >= 8:
                writer.write_metadata('rosbag2', distro)  # update_metadata() before closing
            paths[-1].write_bytes(writer.close())
            writer, channel_ids = open_file(map_order)
            timeline.split(paths[-1].name, stamp)
        timeline.add(stamp)
        writer.write_message(channel_ids[name], stamp, data)
        counts[name] = counts.get(name, 0) + 1
    if killed:
        paths[-1].write_bytes(writer.killed())
        return paths
    if yaml_version >= 8:
        writer.write_metadata('rosbag2', distro)
    paths[-1].write_bytes(writer.close())
    if metadata_yaml:
        _write_metadata_yaml(bag_dir, _bag_metadata(
            version=yaml_version, storage='mcap', timeline=timeline, topics=map_order,
            counts=counts, ros_distro=ros_distro))
    return paths


def _map_order(topics, split_topic_order):
    if split_topic_order is None:
        return topics[::-1]
    by_name = {t.name: t for t in topics}
    if sorted(split_topic_order) != sorted(by_name):
        raise ValueError('split_topic_order must name every topic once')
    return [by_name[name] for name in split_topic_order]


# -- sqlite3 -----------------------------------------------------------------------------------

_SQL_V4 = (
    'CREATE TABLE schema(schema_version INTEGER PRIMARY KEY,ros_distro TEXT NOT NULL);',
    'CREATE TABLE metadata(id INTEGER PRIMARY KEY,metadata_version INTEGER NOT NULL,'
    'metadata TEXT NOT NULL);',
    'CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,'
    'serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL,'
    'type_description_hash TEXT NOT NULL);',
    'CREATE TABLE message_definitions(id INTEGER PRIMARY KEY,topic_type TEXT NOT NULL,'
    'encoding TEXT NOT NULL,encoded_message_definition TEXT NOT NULL,'
    'type_description_hash TEXT NOT NULL);',
    'CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,'
    'timestamp INTEGER NOT NULL, data BLOB NOT NULL);',
    'CREATE INDEX timestamp_idx ON messages (timestamp ASC);',
)
# Schema version 3 (rosbag2 PR #1156, Nov 2022, Iron and a Humble backport): the schema and
# metadata tables were added; topics have no type_description_hash and there is no
# message_definitions table (both came with version 4). rosbag2's own reader says "we don't have
# metadata table before schema version 3". Version 2 (Foxy to early Humble) has neither the
# schema nor the metadata table: topics with offered_qos_profiles and messages only.
_SQL_V3 = (
    _SQL_V4[0], _SQL_V4[1],
    'CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,'
    'serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL);',
    _SQL_V4[4], _SQL_V4[5],
)
_SQL_V2 = _SQL_V3[2:]


def write_sqlite3_bag(bag_dir, topics, messages, *, metadata_row=True, journal_mode='memory',
                      older=False, metadata_yaml=True, yaml_version=9, killed=False,
                      ros_distro=None):
    """Write a rosbag2 sqlite3 bag (``<dir>_0.db3``) at ``bag_dir``; return ``[db3 path]``.

    ``metadata_row``: which rows rosbag2 put in the metadata table: True = ``('open',
    'close')`` (a closed Jazzy bag: one row written at open with the initial metadata, one at
    close with the final), ``('open',)`` (killed before close), ``('close',)``, or False / ``()``
    for an empty table. ``journal_mode``: ``'memory'`` (rosbag2's default) or ``'wal'`` (its
    ``resilient`` preset; the -wal file is checkpointed away on close, the header keeps WAL).
    ``older``: False = schema version 4 (Jazzy); True or 3 = schema version 3 (schema and
    metadata tables, topics without type_description_hash, no message_definitions); 2 = no
    schema or metadata table at all. ``killed``: like ``metadata_row=('open',)`` with no
    metadata.yaml (all messages committed). Topics get ids 1.. in registration order;
    metadata.yaml lists them in reversed order (rosbag2 iterates a ``std::unordered_map``).
    """
    bag_dir = pathlib.Path(bag_dir)
    topics, messages = _check_inputs(topics, messages)
    schema = {False: 4, True: 3, 3: 3, 2: 2, 4: 4}.get(older)
    if schema is None:
        raise ValueError(f'older={older!r}: False, True, 2 or 3')
    if isinstance(metadata_row, bool):
        rows = ('open', 'close') if metadata_row else ()
    else:
        rows = tuple(metadata_row)
    if killed:
        rows = tuple(r for r in rows if r != 'close')
    if set(rows) - {'open', 'close'}:
        raise ValueError(f'metadata_row={metadata_row!r}')
    if journal_mode not in ('memory', 'wal'):
        raise ValueError(f'journal_mode={journal_mode!r}: memory or wal')
    distro = ros_distro or ('jazzy' if schema == 4 else 'humble')
    bag_dir.mkdir(parents=True, exist_ok=True)
    path = bag_dir / f'{bag_dir.name}_0.db3'
    if path.exists():
        raise FileExistsError(f'{path} already exists')  # rosbag2 refuses as well
    timeline = _Timeline(path.name)
    counts = {}
    for name, stamp, _ in messages:
        timeline.add(stamp)
        counts[name] = counts.get(name, 0) + 1

    def metadata(initial):
        node = _bag_metadata(version=yaml_version, storage='sqlite3', timeline=timeline,
                             topics=_map_order(topics, None), counts=counts,
                             ros_distro=distro, initial=initial)
        return node, '\n'.join(_yaml_lines(node, 0))

    conn = sqlite3.connect(path, isolation_level=None)
    try:
        if journal_mode == 'wal':
            conn.execute('PRAGMA journal_mode=WAL;')
            conn.execute('PRAGMA synchronous=NORMAL;')
        else:
            conn.execute('PRAGMA journal_mode=MEMORY;')
            conn.execute('PRAGMA synchronous=OFF;')
        for statement in {4: _SQL_V4, 3: _SQL_V3, 2: _SQL_V2}[schema]:
            conn.execute(statement)
        if schema >= 3:
            conn.execute('INSERT INTO schema (schema_version, ros_distro) VALUES (?, ?)',
                         (schema, distro))
            if 'open' in rows:
                conn.execute('INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)',
                             (yaml_version, metadata(True)[1]))
        topic_ids, definitions = {}, set()
        for topic in topics:
            qos = _qos_text(topic.qos, yaml_version)
            if schema >= 4:
                cur = conn.execute(
                    'INSERT INTO topics(name, type, serialization_format, offered_qos_profiles, '
                    'type_description_hash) VALUES (?, ?, ?, ?, ?)',
                    (topic.name, topic.type, topic.serialization_format, qos, topic.type_hash))
                key = (topic.type, topic.type_hash)
                if key not in definitions:
                    definitions.add(key)
                    conn.execute(
                        'INSERT INTO message_definitions (topic_type, encoding, '
                        'encoded_message_definition, type_description_hash) VALUES (?, ?, ?, ?)',
                        (topic.type, topic.definition_encoding, topic.definition,
                         topic.type_hash))
            else:
                cur = conn.execute(
                    'INSERT INTO topics(name, type, serialization_format, offered_qos_profiles) '
                    'VALUES (?, ?, ?, ?)',
                    (topic.name, topic.type, topic.serialization_format, qos))
            topic_ids[topic.name] = cur.lastrowid
        conn.execute('BEGIN TRANSACTION;')
        conn.executemany('INSERT INTO messages (timestamp, topic_id, data) VALUES (?, ?, ?);',
                         [(stamp, topic_ids[name], data) for name, stamp, data in messages])
        conn.execute('COMMIT;')
        final, final_text = metadata(False)
        if schema >= 3 and 'close' in rows:
            conn.execute('INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)',
                         (yaml_version, final_text))
    finally:
        conn.close()
    if metadata_yaml and not killed:
        _write_metadata_yaml(bag_dir, final)
    return [path]


# -- inspecting and damaging files -------------------------------------------------------------

def mcap_records(mcap_path):
    """Return (opcode, record offset, record end) of every top-level record up to the footer.

    Stops quietly where the file ends inside a record (a truncated file).
    """
    data = pathlib.Path(mcap_path).read_bytes()
    if not data.startswith(MCAP_MAGIC):
        raise ValueError(f'{mcap_path}: not an MCAP file')
    pos, out = len(MCAP_MAGIC), []
    while pos + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, pos)
        end = pos + 9 + length
        if end > len(data):
            break
        out.append((op, pos, end))
        if op == OP_FOOTER:
            break
        pos = end
    return out


def chunk_offsets(mcap_path):
    """Return (record offset, data start, data end) of each chunk: data is the stored records.

    Flip a byte in [data start, data end) to damage the (maybe compressed) chunk payload.
    """
    data = pathlib.Path(mcap_path).read_bytes()
    out = []
    for op, at, end in mcap_records(mcap_path):
        if op == OP_CHUNK:
            clen = struct.unpack_from('<I', data, at + 9 + 28)[0]
            start = at + 9 + 28 + 4 + clen + 8
            out.append((at, start, end))
    return out


def flip_byte(path, offset, mask=0x01):
    """XOR the byte at ``offset`` of the file at ``path`` with ``mask``."""
    with open(path, 'r+b') as f:
        f.seek(offset)
        byte = f.read(1)
        if len(byte) != 1:
            raise ValueError(f'{path}: offset {offset} is past the end')
        f.seek(offset)
        f.write(bytes([byte[0] ^ mask]))

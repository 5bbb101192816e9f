"""Write rosbag2 (version 9, MCAP or sqlite3) bags that survive the recording process being killed.

rosbags' own writers keep everything until close(): its MCAP writer buffers a 1 MiB chunk in
memory and writes the index and footer only at close, and its sqlite3 writer commits only at close.
A killed recorder would lose the lot. BagWriter flushes on a schedule (close the pending chunk and
push it to the OS, or commit the transaction), so a killed bag holds every flushed message; the
reader's recover mode reads such a bag and recover_bag() turns it into a closed one. metadata.yaml
is written only by close(), atomically, so an unclosed bag never looks complete.
"""
from collections import defaultdict
import dataclasses
from io import BytesIO
import os
import pathlib
import sqlite3
import time
import zlib

from rosbags.interfaces import (MessageDefinitionFormat, Qos, QosDurability, QosHistory,
                                QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import (Channel, McapWriter, PendingChunk, Schema, write_channel,
                                          write_record, write_schema, write_string, write_uint16,
                                          write_uint32, write_uint64)
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

from monet_ros.bags.messages import BagError, msgtype_of, serialize, typestore

BAG_VERSION = 9
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
STORAGE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}

_DEFAULT_TIME = QosTime(0, 0)  # rmw's "unspecified": the subscriber's default applies


def _keep_last(depth, reliability, durability):
    return Qos(QosHistory.KEEP_LAST, depth, reliability, durability, _DEFAULT_TIME,
               _DEFAULT_TIME, QosLiveliness.SYSTEM_DEFAULT, _DEFAULT_TIME, False)


# The offered QoS recorded per topic, by the names monet_ros/nodes/qos.py gives the profiles.
QOS_PROFILES = {
    # qos_profile_sensor_data: best effort, volatile, keep last 5.
    'sensor': _keep_last(5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE),
    'command': _keep_last(1, QosReliability.RELIABLE, QosDurability.VOLATILE),
    'latched': _keep_last(1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL),
    'decision': _keep_last(10, QosReliability.RELIABLE, QosDurability.VOLATILE),
    'diagnostics': _keep_last(10, QosReliability.RELIABLE, QosDurability.VOLATILE),
}


def resolve_qos(qos):
    """Return the offered QoS list for ``qos``: a profile name, a Qos, a sequence, or None."""
    if qos is None:
        return []
    if isinstance(qos, str):
        if qos not in QOS_PROFILES:
            raise BagError(f'unknown QoS profile {qos!r}; known: {sorted(QOS_PROFILES)}')
        return [QOS_PROFILES[qos]]
    if isinstance(qos, Qos):
        return [qos]
    items = list(qos)
    if not all(isinstance(q, Qos) for q in items):
        raise BagError(f'QoS must be a profile name or rosbags Qos values, got {qos!r}')
    return items


def is_cdr(raw):
    """Whether ``raw`` starts with a CDR / CDR-LE encapsulation header (what rosbag2 stores)."""
    return len(raw) >= 4 and raw[0] == 0 and raw[1] in (0, 1) and raw[2] == 0 and raw[3] == 0


class _McapStorage(McapWriter):
    """rosbags' MCAP storage plus chunk CRCs, top-level schema/channel records and flush()."""

    # Schemas and channels go at top level, not into the pending chunk as the parent does, so a
    # reader (or a recovery scan) learns every topic without decompressing chunks, as the
    # reference C++ writer does.
    def add_msgtype(self, connection):
        encoding = 'ros2msg' if connection.msgdef.format == MessageDefinitionFormat.MSG else \
            'ros2idl'
        self.schemas.append(Schema(len(self.schemas) + 1, connection.msgtype, encoding,
                                   connection.msgdef.data))
        write_schema(self.bio, self.schemas[-1])

    def add_connection(self, connection, offered_qos_profiles):
        metadata = BytesIO()
        write_string(metadata, 'offered_qos_profiles')
        write_string(metadata, offered_qos_profiles)
        self.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                     connection.ext.serialization_format, metadata.getvalue()))
        self.channel_stats[connection.id] = 0
        write_channel(self.bio, self.channels[-1], self.schemas)

    def close_chunk(self):
        """Write the pending chunk with its CRC, then its message indexes (as the parent does)."""
        data = self.chunk.bio.getvalue()
        compressed = self.compressor(data)
        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, len(data))
        # The parent writes CRC 0 ("not computed"); a CRC lets a reader catch a flipped byte.
        write_uint32(rec, zlib.crc32(data))
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        rec.write(compressed)

        chunk_start = self.bio.tell()
        write_record(self.bio, 0x06, rec)
        chunk_end = self.bio.tell()

        offsets = []
        for cid, msgs in self.chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            rec = BytesIO()
            write_uint16(rec, cid)
            write_uint32(rec, len(msgs) * 16)
            for ts, offset in msgs:
                write_uint64(rec, ts)
                write_uint64(rec, offset)
            write_record(self.bio, 0x07, rec)

        rec = BytesIO()
        write_uint64(rec, self.chunk.message_start_time)
        write_uint64(rec, self.chunk.message_end_time)
        write_uint64(rec, chunk_start)
        write_uint64(rec, chunk_end - chunk_start)
        write_uint32(rec, len(offsets) * 10)
        for cid, offset in offsets:
            write_uint16(rec, cid)
            write_uint64(rec, offset)
        write_uint64(rec, self.bio.tell() - chunk_end)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        write_uint64(rec, len(data))
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))

    def flush(self, fsync):
        """Close the pending chunk and hand all bytes to the OS (and the disk if ``fsync``)."""
        if self.chunk.bio.tell():
            self.close_chunk()
        self.bio.flush()
        if fsync:
            os.fsync(self.bio.fileno())


class _Sqlite3Storage(Sqlite3Writer):
    """rosbags' sqlite3 storage plus flush() (a commit; sqlite syncs the disk on commit)."""

    def __init__(self, path, compression):
        if compression == CompressionMode.STORAGE:
            raise WriterError('sqlite3 storage does not support chunk compression')
        self.path = path / f'{path.name}.db3'
        # As the parent, but usable from the thread that drains a Recorder, not only the one
        # that opened the bag (BagWriter callers serialise access; Recorder does).
        self.conn = sqlite3.connect(f'file:{self.path}', uri=True, check_same_thread=False)
        self.conn.executescript(self.SQLITE_SCHEMA)
        self.cursor = self.conn.cursor()

    def flush(self, fsync):
        """Commit the open transaction."""
        self.conn.commit()


class _Rosbag2Writer(Writer):
    STORAGE_PLUGINS = {StoragePlugin.MCAP: _McapStorage, StoragePlugin.SQLITE3: _Sqlite3Storage}


@dataclasses.dataclass(frozen=True, kw_only=True)
class WriterConfig:
    """How a bag is written; the record node reads these from its parameters."""

    storage: str = 'mcap'         # 'mcap' or 'sqlite3'
    flush_period_s: float = 1.0   # at most this long between flushes while messages arrive
    flush_every: int = 0          # also flush after this many messages (0: by time only)
    fsync: bool = True            # flushed data survives power loss, not only a killed process
    compression: str = 'none'     # 'none' or 'zstd' (MCAP chunk compression)


@dataclasses.dataclass(frozen=True)
class TopicSpec:
    """A topic as it is recorded: its type and the QoS its publishers offered."""

    name: str
    msgtype: str
    qos: tuple


class BagWriter:
    """Context manager writing one rosbag2 bag directory (version 9) with periodic flushes.

    ``write`` takes raw CDR bytes or a typestore message; ``flush`` is the acknowledgement point:
    every message written before a flush returns is readable even if the process is then killed.
    Not thread-safe: use it from one thread at a time (Recorder does this for callbacks).
    """

    def __init__(self, path, storage=None, *, config=None, clock=time.monotonic):
        cfg = config or WriterConfig()
        if storage is not None:
            cfg = dataclasses.replace(cfg, storage=storage)
        if cfg.storage not in STORAGES:
            raise BagError(f'{path}: unknown storage {cfg.storage!r}; use one of '
                           f'{sorted(STORAGES)}')
        if cfg.compression not in ('none', 'zstd'):
            raise BagError(f'{path}: unknown compression {cfg.compression!r}; use none or zstd')
        if cfg.compression == 'zstd' and cfg.storage != 'mcap':
            raise BagError(f'{path}: zstd chunk compression needs mcap storage')
        if cfg.flush_period_s <= 0 or cfg.flush_every < 0:
            raise BagError(f'{path}: flush_period_s must be > 0 and flush_every >= 0')
        self.path = pathlib.Path(path)
        self.config = cfg
        self._clock = clock
        self._writer = None
        self._topics = {}
        self._connections = {}
        self._written = 0
        self._flushed = 0
        self._last_flush = None
        self._closed = False

    @property
    def storage(self):
        """'mcap' or 'sqlite3'."""
        return self.config.storage

    @property
    def storage_path(self):
        """The storage file inside the bag directory."""
        return self.path / (self.path.name + STORAGE_SUFFIX[self.storage])

    @property
    def topics(self):
        """The added topics, name -> TopicSpec."""
        return dict(self._topics)

    @property
    def message_count(self):
        """Messages written so far."""
        return self._written

    @property
    def flushed_count(self):
        """Messages that are safe on disk: they survive the process being killed now."""
        return self._flushed

    @property
    def closed(self):
        """Whether close() has finished."""
        return self._closed

    def open(self):
        """Create the bag directory and its storage file (the path must not exist)."""
        if self._writer is not None or self._closed:
            raise BagError(f'{self.path}: writer already opened')
        if self.path.exists():
            raise BagError(f'{self.path}: exists already; a bag is never overwritten')
        writer = _Rosbag2Writer(self.path, version=BAG_VERSION,
                                storage_plugin=STORAGES[self.storage])
        if self.config.compression == 'zstd':
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f'{self.path}: cannot create bag: {exc}') from None
        self._writer = writer
        self._last_flush = self._clock()
        return self

    def _require_open(self):
        if self._writer is None:
            state = 'closed' if self._closed else 'not opened'
            raise BagError(f'{self.path}: writer is {state}')

    def add_topic(self, name, msgtype, qos='sensor'):
        """Register ``name`` with its type and offered QoS (a profile name, Qos or list)."""
        self._require_open()
        if not isinstance(name, str) or not name.startswith('/'):
            raise BagError(f'{self.path}: topic names must be absolute, got {name!r}')
        spec = TopicSpec(name, msgtype, tuple(resolve_qos(qos)))
        known = self._topics.get(name)
        if known is not None:
            if known != spec:
                raise BagError(f'{self.path}: topic {name} already added as {known.msgtype} '
                               f'with other QoS; cannot re-add as {msgtype}')
            return
        if msgtype not in typestore().types:
            raise BagError(f'{self.path}: message type {msgtype!r} is not in the Jazzy '
                           'typestore')
        try:
            conn = self._writer.add_connection(name, msgtype, typestore=typestore(),
                                               offered_qos_profiles=list(spec.qos))
        except WriterError as exc:
            raise BagError(f'{self.path}: cannot add topic {name}: {exc}') from None
        self._topics[name] = spec
        self._connections[name] = conn

    def set_custom_data(self, key, value):
        """Set ``key`` to the string ``value`` in metadata.yaml's ``custom_data`` (at close)."""
        self._require_open()
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(f'{self.path}: custom_data keys and values are strings, got '
                           f'{key!r}: {value!r}')
        try:
            self._writer.set_custom_data(key, value)
        except WriterError as exc:
            raise BagError(f'{self.path}: cannot set custom_data {key!r}: {exc}') from None

    def write(self, topic, stamp_ns, msg):
        """Write one message (raw CDR bytes or a typestore object) with bag time ``stamp_ns``."""
        self._require_open()
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f'{self.path}: topic {topic!r} was not added (call add_topic first)')
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int) or stamp_ns < 0:
            raise BagError(f'{self.path}: stamp must be int nanoseconds >= 0, got {stamp_ns!r}')
        if isinstance(msg, (bytes, bytearray, memoryview)):
            raw = msg
            if not is_cdr(raw):
                raise BagError(f'{self.path}: data for {topic} is not CDR (no encapsulation '
                               'header)')
        else:
            msgtype = msgtype_of(msg)
            if msgtype != conn.msgtype:
                raise BagError(f'{self.path}: {topic} records {conn.msgtype}, got {msgtype}')
            raw = serialize(msg, msgtype)
        try:
            self._writer.write(conn, stamp_ns, raw)
        except (WriterError, OSError) as exc:
            raise BagError(f'{self.path}: write failed: {exc}') from None
        self._written += 1
        self.maybe_flush()

    def maybe_flush(self, now=None):
        """Flush if the period or message budget is spent; call it from a timer when idle."""
        if self._writer is None or self._written == self._flushed:
            return False
        now = self._clock() if now is None else now
        due = now - self._last_flush >= self.config.flush_period_s
        if self.config.flush_every:
            due = due or self._written - self._flushed >= self.config.flush_every
        if due:
            self.flush()
        return due

    def flush(self):
        """Make all messages written so far survive a killed process (with fsync: power loss)."""
        self._require_open()
        try:
            self._writer.storage.flush(self.config.fsync)
        except OSError as exc:
            raise BagError(f'{self.path}: flush failed: {exc}') from None
        self._flushed = self._written
        self._last_flush = self._clock()

    def close(self):
        """Write the index, footer and metadata.yaml; the bag is complete after this returns."""
        if self._closed:
            return
        self._require_open()
        writer, self._writer = self._writer, None
        try:
            writer.close()
        except (WriterError, OSError) as exc:
            raise BagError(f'{self.path}: close failed: {exc}') from None
        if self.config.fsync:
            for p in (self.storage_path, self.path / 'metadata.yaml', self.path):
                fd = os.open(p, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        self._flushed = self._written
        self._closed = True

    def __enter__(self):
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        # Close properly even when the producer failed: what was written is a valid record.
        if self._writer is not None:
            try:
                self.close()
            except BagError:
                if exc_type is None:
                    raise
        return False

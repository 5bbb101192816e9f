"""A recorded drive through the flight recorder: the snapshots it would have kept, offline.

docs/flight_recorder.md ("Offline: a recorded drive through the recorder"). ``flight_record``
reads a rosbag2 (MCAP or sqlite3, bags/reader.py) in bag-time order and hands every message of
the recorder's topics, raw CDR, to the same core the node runs (bags/flight_recorder.py
``FlightRecorder``) with t_ns = its bag receive time, the time the node would have received it
at. The core is ticked every ``check_period_s`` of bag time, as the node's timer does, and
closed at the bag's last stamp, as the node is at shutdown (an open window ends early there).

Topics are matched as the node resolves them (nodes/flight_recorder.py): a stack name of
``config.topics`` is relative to the recorder's namespace (``vehicle/mode`` is
``/vehicle/mode`` in the root namespace, ``/car1/vehicle/mode`` in ``/car1``), an absolute one
(``/diagnostics``) stays; a bag topic whose type is outside the Jazzy typestore or not CDR is
not kept, as the node does not subscribe it. The ttc_stop rule reads the controller of that
namespace. The snapshots are the writer's own (``SnapshotWriter.write``: names, root-namespace
topics, custom_data of bags/snapshots.py), except that they are written inline, when their
window closes: nothing waits on the disk here, so no snapshot is dropped for a slow disk
(``max_pending`` does not apply) and a write that fails is an error. ``manual`` never fires
(nobody calls ``~/snapshot``).

The summary (also ``OUT/flight_record.json``): the bag's bytes and camera frames, the
snapshots' bytes and the camera frames they hold (each frame once, where two windows overlap),
the kept shares, the triggers that fired and the snapshots by first trigger, and the config.
"""
import collections
import dataclasses
import json
import math
import pathlib

from monet_ros import configio, topics
from monet_ros.bags import snapshots as fmt
from monet_ros.bags.flight_recorder import FlightRecorder, SnapshotWriter
from monet_ros.bags.messages import typestore
from monet_ros.bags.reader import open_bag

SUMMARY_FILE = 'flight_record.json'
# The node's defaults (nodes/flight_recorder.py FlightRecorderParams.check_period_s and
# CONTROLLER_NODE), repeated here: the bags layer does not import the node layer.
CHECK_PERIOD_S = 0.1
CONTROLLER_NODE = 'controller'
# The stack topics whose messages count as camera frames.
CAMERA_TOPICS = (topics.CAMERA, topics.CAMERA_COMPRESSED)


class FlightRecordError(ValueError):
    """Input that cannot be run through the recorder (topics, namespace, output folder)."""


def normalise_namespace(namespace):
    """Return ``namespace`` as ROS writes it: '/' or '/car1' (no trailing slash)."""
    text = str(namespace or '/').strip()
    if not text.startswith('/'):
        raise FlightRecordError(f'namespace {namespace!r} must be absolute (start with /)')
    return '/' + text.strip('/') if text.strip('/') else '/'


def bag_topic(name, namespace='/'):
    """Return the bag topic of stack topic ``name`` for a recorder in ``namespace``.

    As the node resolves it (rclpy ``resolve_topic_name``): an absolute name stays, a relative
    one goes under the namespace.
    """
    if name.startswith('/'):
        return name
    return normalise_namespace(namespace).rstrip('/') + '/' + name


def _dir_bytes(path):
    return sum(p.stat().st_size for p in pathlib.Path(path).rglob('*') if p.is_file())


def _share(part, whole):
    return part / whole if whole else None


class InlineSnapshotWriter(SnapshotWriter):
    """The SnapshotWriter that writes each window when it is submitted, in the calling thread.

    It notes per snapshot what the summary counts: its messages, CDR bytes and camera stamps.
    """

    def __init__(self, folder, *, fsync, qos_kinds):
        super().__init__(folder, max_pending=1, fsync=fsync, qos_kinds=qos_kinds)
        self.snapshots = []          # one dict per snapshot written, in order
        self.camera_frames = collections.Counter()   # receive stamp -> frames (union of windows)

    def submit(self, window):
        """Write ``window`` now; BagError or OSError when that fails."""
        path = self.write(window)
        self.written.append(path)
        cameras = collections.Counter(e.t_ns for e in window.entries
                                      if e.topic in CAMERA_TOPICS)
        self.camera_frames |= cameras
        self.snapshots.append({
            'name': path.name, 'trigger': window.first.kind,
            'triggers': [t.kind for t in window.triggers],
            'trigger_time_ns': window.first.t_ns, 'detail': window.first.detail,
            'start_ns': window.start_ns, 'end_ns': window.end_ns,
            'messages': len(window.entries), 'cdr_bytes': sum(len(e.raw)
                                                              for e in window.entries),
            'camera_frames': sum(cameras.values()), 'dropped_messages': window.dropped,
            'model_sha256': window.model_sha256, 'bytes': _dir_bytes(path)})
        return True


def _check_out(out):
    if out.exists() and not out.is_dir():
        raise FlightRecordError(f'{out}: exists and is not a folder')
    if out.is_dir() and any(out.iterdir()):
        raise FlightRecordError(f'{out}: exists and is not empty (name a new or empty folder)')


def flight_record(bag, out, config, *, namespace='/', check_period_s=CHECK_PERIOD_S, log=None):
    """Run the bag at ``bag`` through the flight recorder core; return the summary dict.

    ``config`` is a FlightRecorderConfig; its ``output_dir`` is replaced by ``out``, which must
    be new or an empty folder. The snapshots go into ``out`` and the summary into
    ``out/flight_record.json``. ``log(text)`` hears each trigger and snapshot.

    Raises FlightRecordError (a ValueError: topics, namespace, output folder), BagError (the bag
    cannot be read, or a snapshot not written: the text names the file) or OSError.
    """
    bag, out = pathlib.Path(bag), pathlib.Path(out)
    log = log or (lambda text: None)
    namespace = normalise_namespace(namespace)
    if not (math.isfinite(check_period_s) and check_period_s > 0):
        raise FlightRecordError(f'check_period_s must be > 0, got {check_period_s}')
    unknown = [t for t in config.topic_list if t not in topics.QOS]
    if unknown:
        raise FlightRecordError(f'topics {unknown} are not stack topics (monet_ros/topics.py)')
    config = dataclasses.replace(config, output_dir=str(out))
    with open_bag(bag) as reader:
        _check_out(out)
        known = typestore().types
        kept, skipped = {}, {}
        for name in config.topic_list:
            info = reader.topics.get(bag_topic(name, namespace))
            if info is None:
                continue
            if info.msgtype not in known or info.serialization_format != 'cdr':
                skipped[info.name] = f'{info.msgtype} ({info.serialization_format})'
                continue
            kept[info.name] = (name, info.msgtype)
        camera_names = {bag_topic(name, namespace) for name in CAMERA_TOPICS}
        bag_frames = sum(i.count for n, i in reader.topics.items() if n in camera_names)
        writer = InlineSnapshotWriter(out, fsync=config.fsync, qos_kinds=topics.QOS)
        core = FlightRecorder(config, qos_kinds=topics.QOS, writer=writer,
                              controller_id=f'{namespace.rstrip("/")}/{CONTROLLER_NODE}')
        period = int(round(check_period_s * 1e9))
        next_tick = None
        fed = fed_bytes = 0
        reported = 0
        try:
            for message in reader.messages(sorted(kept)) if kept else ():
                t = message.stamp_ns
                if next_tick is None:
                    next_tick = t + period
                elif t >= next_tick:
                    # The node's timer: its last tick before this message's arrival.
                    tick = next_tick + (t - next_tick) // period * period
                    core.tick(tick)
                    next_tick = tick + period
                name, msgtype = kept[message.topic]
                for trigger in core.on_message(name, msgtype, message.data, t):
                    log(f'trigger {trigger.kind} at {fmt.utc_text(trigger.t_ns, "%H:%M:%S")}: '
                        f'{trigger.detail}')
                fed += 1
                fed_bytes += len(message.data)
                for path in writer.written[reported:]:
                    log(f'wrote snapshot {path}')
                reported = len(writer.written)
            core.close(reader.end_ns or 0)
        finally:
            writer.close()
        for path in writer.written[reported:]:
            log(f'wrote snapshot {path}')
        bag_bytes = reader.size_bytes
        summary = {
            'bag': str(bag), 'out': str(out), 'storage': reader.storage,
            'namespace': namespace,
            'bag_start_ns': reader.start_ns, 'bag_end_ns': reader.end_ns,
            'bag_duration_s': (round((reader.end_ns - reader.start_ns) / 1e9, 6)
                               if reader.start_ns is not None else 0.0),
            'bag_bytes': bag_bytes, 'bag_messages': reader.message_count,
            'bag_camera_frames': bag_frames,
        }
    snapshot_bytes = sum(s['bytes'] for s in writer.snapshots)
    kept_frames = sum(writer.camera_frames.values())
    stats = core.stats()
    by_trigger = collections.Counter(s['trigger'] for s in writer.snapshots)
    summary.update({
        'topics_kept': sorted(kept), 'topics_skipped': skipped,
        'fed_messages': fed, 'fed_cdr_bytes': fed_bytes,
        'snapshot_count': len(writer.snapshots), 'snapshot_bytes': snapshot_bytes,
        'snapshot_messages': sum(s['messages'] for s in writer.snapshots),
        'kept_camera_frames': kept_frames,
        'kept_share_bytes': _share(snapshot_bytes, bag_bytes),
        'kept_share_camera_frames': _share(kept_frames, bag_frames),
        'triggers': {k: n for k, n in core.triggers.items() if n},
        'snapshots_by_trigger': {k: by_trigger[k] for k in fmt.TRIGGERS if by_trigger[k]},
        'dropped_messages': stats['dropped_messages'], 'decode_errors': stats['decode_errors'],
        'snapshots': writer.snapshots,
        'config': configio.to_dict(config), 'check_period_s': check_period_s,
    })
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + '\n', encoding='utf-8')
    return summary


def summary_line(summary):
    """Return the one line that sums up a ``flight_record`` summary."""
    def mib(n):
        return f'{n / (1024 * 1024):.1f} MiB'

    def pct(share):
        return 'n/a' if share is None else f'{100 * share:.1f}%'
    triggers = ', '.join(f'{k} {n}' for k, n in summary['snapshots_by_trigger'].items())
    return (f'{summary["out"]}: {summary["snapshot_count"]} snapshot(s) '
            f'({triggers or "no trigger"}), {mib(summary["snapshot_bytes"])} of '
            f'{mib(summary["bag_bytes"])} ({pct(summary["kept_share_bytes"])} of the bytes, '
            f'{summary["kept_camera_frames"]}/{summary["bag_camera_frames"]} camera frames = '
            f'{pct(summary["kept_share_camera_frames"])}) from {summary["bag"]} '
            f'({summary["bag_duration_s"]:.1f} s)')

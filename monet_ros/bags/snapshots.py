"""The flight recorder's snapshot format, and a folder of its snapshots listed.

docs/flight_recorder.md describes both.

A snapshot is a rosbag2 directory (MCAP) named ``<UTC %Y%m%dT%H%M%SZ>_<trigger>_<seq:03d>``
(``snapshot_name``), its topics under their root-namespace names, and its metadata.yaml
``custom_data`` holding the keys below. Writers (bags/flight_recorder.py) and readers import the
key names from here and nowhere else.

``list_snapshots(folder)`` reads every snapshot of a folder for ``monet-ros snapshots DIR``: a
snapshot without metadata.yaml (its writer was killed), a corrupt one or a bag that is not a
snapshot is listed with its problem, never raised.
"""
import dataclasses
import datetime
import pathlib
import re
import typing

import yaml

from monet_ros.bags.reader import BagError, open_bag

# The triggers, in the order docs/flight_recorder.md describes them.
TRIGGERS = ('entropy', 'handover', 'ttc_stop', 'collision', 'rc_override', 'disarm', 'manual')

# metadata.yaml custom_data keys (strings, as rosbag2 stores custom_data).
KEY_PREFIX = 'monet_ros.snapshot.'
TRIGGER = KEY_PREFIX + 'trigger'                   # the first trigger, one of TRIGGERS
TRIGGER_TIME_NS = KEY_PREFIX + 'trigger_time_ns'   # its time, the node clock (sim time in sim)
BEFORE_S = KEY_PREFIX + 'before_s'                 # the window: trigger_time - before_s ...
AFTER_S = KEY_PREFIX + 'after_s'                   # ... to trigger_time + after_s
MODEL_SHA256 = KEY_PREFIX + 'model_sha256'         # the last monet/model_sha256 seen, or ''
DETAIL = KEY_PREFIX + 'detail'                     # one line on the first trigger
TRIGGERS_KEY = KEY_PREFIX + 'triggers'             # every trigger of the window, comma-separated
KEYS = (TRIGGER, TRIGGER_TIME_NS, BEFORE_S, AFTER_S, MODEL_SHA256, DETAIL, TRIGGERS_KEY)

NAME_TIME_FORMAT = '%Y%m%dT%H%M%SZ'
NAME_PATTERN = re.compile(r'^(\d{8}T\d{6}Z)_([a-z_]+)_(\d{3,})$')


def utc_text(stamp_ns, fmt=NAME_TIME_FORMAT):
    """Return ``stamp_ns`` (ns since the epoch) as UTC text in ``fmt``."""
    when = datetime.datetime.fromtimestamp(stamp_ns / 1e9, tz=datetime.timezone.utc)
    return when.strftime(fmt)


def snapshot_name(trigger_time_ns, trigger, seq):
    """Return the directory name of a snapshot: ``<UTC>_<trigger>_<seq:03d>``."""
    if trigger not in TRIGGERS:
        raise ValueError(f'unknown trigger {trigger!r}; one of {", ".join(TRIGGERS)}')
    return f'{utc_text(trigger_time_ns)}_{trigger}_{int(seq):03d}'


@dataclasses.dataclass(frozen=True)
class SnapshotInfo:
    """One entry of a snapshot folder; ``problem`` is '' for a complete snapshot."""

    path: pathlib.Path
    triggers: tuple = ()
    trigger_time_ns: typing.Optional[int] = None
    before_s: float = 0.0
    after_s: float = 0.0
    messages: int = 0
    size_bytes: int = 0
    model_sha256: str = ''
    detail: str = ''
    problem: str = ''

    @property
    def start_ns(self):
        """The window's start (ns), or None when unknown."""
        if self.trigger_time_ns is None:
            return None
        return self.trigger_time_ns - int(round(self.before_s * 1e9))

    @property
    def duration_s(self):
        """The window's length, s."""
        return self.before_s + self.after_s


def read_custom_data(bag_dir):
    """Return the custom_data mapping of ``bag_dir``/metadata.yaml ({} when it has none).

    A missing, unreadable or malformed metadata.yaml is a BagError in one line.
    """
    meta = pathlib.Path(bag_dir) / 'metadata.yaml'
    try:
        data = yaml.safe_load(meta.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f'{meta}: cannot read: {exc}') from None
    except yaml.YAMLError:
        raise BagError(f'{meta}: not valid YAML') from None
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{meta}: no rosbag2_bagfile_information mapping')
    custom = info.get('custom_data') or {}
    if not isinstance(custom, dict):
        raise BagError(f'{meta}: custom_data is not a mapping')
    return {str(k): '' if v is None else str(v) for k, v in custom.items()}


def _size(path):
    return sum(p.stat().st_size for p in path.rglob('*') if p.is_file())


def _one_line(exc):
    return ' '.join(str(exc).split()) or type(exc).__name__


def read_snapshot(path):
    """Return the SnapshotInfo of one snapshot directory; problems are reported, not raised."""
    path = pathlib.Path(path)
    size = _size(path)
    match = NAME_PATTERN.match(path.name)
    guessed = (match.group(2),) if match else ()
    if not (path / 'metadata.yaml').is_file():
        # Killed while it was written (BagWriter writes metadata.yaml last): count what survives.
        messages = 0
        try:
            with open_bag(path, recover=True) as bag:
                messages = bag.message_count
        except (BagError, OSError):
            pass
        return SnapshotInfo(path, triggers=guessed, messages=messages, size_bytes=size,
                            problem='unfinished (no metadata.yaml; monet-ros recover-bag '
                                    'rewrites it closed)')
    try:
        custom = read_custom_data(path)
    except BagError as exc:
        return SnapshotInfo(path, triggers=guessed, size_bytes=size,
                            problem=f'corrupt: {_one_line(exc)}')
    if TRIGGER not in custom:
        return SnapshotInfo(path, size_bytes=size, problem='not a snapshot (no '
                                                           f'{TRIGGER} in custom_data)')
    triggers = tuple(t for t in custom.get(TRIGGERS_KEY, '').split(',') if t) or \
        (custom[TRIGGER],)
    try:
        fields = dict(trigger_time_ns=int(custom.get(TRIGGER_TIME_NS, '')),
                      before_s=float(custom.get(BEFORE_S, '')),
                      after_s=float(custom.get(AFTER_S, '')))
    except ValueError:
        return SnapshotInfo(path, triggers=triggers, size_bytes=size,
                            problem='corrupt: custom_data has no valid trigger time or window')
    common = dict(triggers=triggers, size_bytes=size,
                  model_sha256=custom.get(MODEL_SHA256, ''), detail=custom.get(DETAIL, ''),
                  **fields)
    try:
        with open_bag(path) as bag:
            messages = bag.message_count
    except (BagError, OSError) as exc:
        return SnapshotInfo(path, problem=f'corrupt: {_one_line(exc)}', **common)
    return SnapshotInfo(path, messages=messages, **common)


def list_snapshots(folder):
    """Return the SnapshotInfo of every directory in ``folder``, oldest first (by name)."""
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise BagError(f'{folder}: no such folder')
    entries = sorted(p for p in folder.iterdir() if p.is_dir())
    infos = [read_snapshot(p) for p in entries]
    return sorted(infos, key=lambda i: (i.start_ns is None, i.start_ns or 0, i.path.name))

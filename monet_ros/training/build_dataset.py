"""Bags -> training shards: pair each camera frame with its topology map and driver command.

Matching, time-block split and provenance are here; ``monet-ros build-dataset`` (cli_build_
dataset.py) wires them to the command line. Each bag is read twice: stamps and the small
messages first (to match and split), then the images (to preprocess and write).

Matching, per camera frame at stamp t (header stamps by default):
- map: the /topology_map message nearest to t within ``map_tolerance_s``; a bag without one
  (as recorded on the car) has it rendered from /localization/pose (interpolated at t) and the
  road graph of ``world``, along the route the car drove in hindsight (see ``DrivenRoute``);
- command: the latest command at or before t, at most ``command_tolerance_s`` old;
- task: the /sim/task label nearest t (bag time, String has no header), -1 when absent;
- perturbation: frames the sim driver flagged on /sim/perturbing are dropped (configurable);
- with ``label.source: executed`` the command is the one the car executed at t (``LabelConfig``:
  the person's /rc/command while /vehicle/mode says rc_override, the controller's during a
  hand-over when asked, else MoNet's), and the frame is flagged as an intervention when the
  label is not MoNet's. Every frame also carries its bag's snapshot trigger ('' for a bag that
  is no flight-recorder snapshot, bags/snapshots.py);
- with ``label.keep: interventions`` (``--interventions-only``; it needs ``label.source:
  executed``) only the interventions are kept: a frame whose label is MoNet's own command is
  dropped as ``not_intervention``, so the data set holds the person's commands in RC override
  (and the controller's in a hand-over with ``label.handover: controller``). The default
  ``keep: all`` keeps every labelled frame.
Frames that miss a match are dropped and counted by reason. The train/val split assigns whole
blocks of ``block_s`` seconds (never single frames) to val with a seeded rule (``split_blocks``).
"""
from collections import deque
from dataclasses import dataclass, field
import math
import pathlib
import struct
import time

import numpy as np
import yaml

from monet_ros import configio
from monet_ros import topics as stack_topics
from monet_ros.bags import messages as bagmsg
from monet_ros.bags import snapshots
from monet_ros.bags.poses import PoseSource, PoseSourceError, STATIC_TF_TOPIC
from monet_ros.bags.reader import BagError, open_bag
from monet_ros.hashing import file_sha256
from monet_ros.navigation import map_files
from monet_ros.navigation.road_graph import Route
from monet_ros.navigation.topology_map import render_topology_map, TopologyMapConfig
from monet_ros.sensors import camera_input
from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig, to_uint8
# RECORDING_FILE: the file collect writes beside metadata.yaml; copied into the manifest for
# provenance. RecordingTopics: the topics collect records and build-dataset reads.
from monet_ros.sim.collect import RECORDING_FILE, RecordingTopics
from monet_ros.training.data import TASK_NAMES
from monet_ros.training.shards import ShardError, ShardWriter
from monet_ros.vehicle.protocol import Mode

MAP_SOURCES = ('auto', 'topic', 'render')
STAMP_SOURCES = ('header', 'bag')
SOURCE_HASHES = ('sha256', 'stat')
DROP_REASONS = ('no_map', 'no_pose', 'route_ends', 'no_command', 'stale_command',
                'bad_command', 'perturbation', 'bad_image', 'bad_map', 'no_mode', 'not_driven',
                'no_source', 'handover', 'not_intervention', 'sampled_out')
LABEL_SOURCES = ('command', 'executed')
# label.keep: every labelled frame, or (with label.source executed) only the interventions.
LABEL_KEEP = ('all', 'interventions')
HANDOVER_LABELS = ('monet', 'controller', 'drop')
# /vehicle/mode texts (the serial bridge's, bridge_core.vehicle_mode): the person drives in the
# first, the stack in the second; in any other mode (disarmed, failsafe, ...) nothing drives.
RC_OVERRIDE_MODE = Mode.RC_OVERRIDE.name.lower()
ARMED_MODE = Mode.ARMED.name.lower()
# The arbiter's source names (control/arbiter.py; /hybrid/source is '<source>: <why>').
CONTROLLER_SOURCE = 'controller'
_NS = 1_000_000_000


class DatasetError(ValueError):
    """Bags and settings that cannot make a data set; the text names the bag or setting."""


@dataclass
class TopicsConfig(RecordingTopics):
    """Topic names: the same command then works on sim recordings and on the car's bags.

    The topics are collect's (sim/collect.py, RecordingTopics), with its defaults. The pose
    topic may be PoseStamped, PoseWithCovarianceStamped, Odometry or TF (bags/poses.py).
    """

    # With a TF pose topic: the chain map_frame -> base_frame is the car's pose.
    map_frame: str = 'map'
    base_frame: str = 'base_link'


@dataclass
class MatchConfig:
    """How far apart (seconds) a frame and what it is paired with may be."""

    map_tolerance_s: float = 0.05
    command_tolerance_s: float = 0.1
    pose_tolerance_s: float = 0.05
    task_tolerance_s: float = 0.05
    # 'header': message header stamps (sensor time); 'bag': the recorder's receive time.
    stamps: str = 'header'

    def __post_init__(self):
        for name in ('map_tolerance_s', 'command_tolerance_s', 'pose_tolerance_s',
                     'task_tolerance_s'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'match.{name} must be >= 0, got {getattr(self, name)}')
        if self.stamps not in STAMP_SOURCES:
            raise ValueError(f'match.stamps {self.stamps!r} is not one of {STAMP_SOURCES}')


@dataclass
class SplitConfig:
    """The time-block train/val split."""

    val_fraction: float = 0.2
    block_s: float = 10.0
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f'split.val_fraction must be in [0, 1), got {self.val_fraction}')
        if not self.block_s > 0:
            raise ValueError(f'split.block_s must be > 0, got {self.block_s}')


@dataclass
class LabelConfig:
    """Which command labels a frame (docs/model.md, "Interventions as labels")."""

    # 'command': topics.command at every frame (a sim recording's expert, /rc/command).
    # 'executed': what the car executed: the person's rc_command while vehicle_mode is
    # rc_override, the stack's monet_command while armed (the controller's during a hand-over
    # with handover: controller); frames in another mode are dropped (not_driven).
    source: str = 'command'
    # Frames where hybrid_source names the controller: 'monet' labels them with MoNet's own
    # command (no intervention), 'controller' with the controller's (an intervention), 'drop'
    # drops them (handover).
    handover: str = 'monet'
    # 'all': every labelled frame; 'interventions' (needs source: executed): only the frames
    # whose label is not MoNet's (the person's, the controller's with handover: controller);
    # MoNet's are dropped (not_intervention).
    keep: str = 'all'
    monet_command: str = stack_topics.absolute(stack_topics.COMMAND)
    controller_command: str = stack_topics.absolute(stack_topics.CONTROLLER_COMMAND)
    rc_command: str = stack_topics.absolute(stack_topics.RC_COMMAND)
    # std_msgs/String, latched: the board's mode and the arbiter's source. A frame takes the
    # last one at or before it (bag time); before the first it has none (no_mode, no_source).
    # A bag without hybrid_source ran no arbiter: MoNet drove whenever the car was armed.
    vehicle_mode: str = stack_topics.absolute(stack_topics.VEHICLE_MODE)
    hybrid_source: str = stack_topics.absolute(stack_topics.HYBRID_SOURCE)

    def __post_init__(self):
        if self.source not in LABEL_SOURCES:
            raise ValueError(f'label.source {self.source!r} is not one of {LABEL_SOURCES}')
        if self.handover not in HANDOVER_LABELS:
            raise ValueError(f'label.handover {self.handover!r} is not one of '
                             f'{HANDOVER_LABELS}')
        if self.keep not in LABEL_KEEP:
            raise ValueError(f'label.keep {self.keep!r} is not one of {LABEL_KEEP}')
        if self.keep == 'interventions' and self.source != 'executed':
            raise ValueError('label.keep interventions needs label.source executed (only the '
                             'executed label tells an intervention from a frame MoNet drove); '
                             f'label.source is {self.source!r}')


@dataclass
class DatasetConfig:
    """Everything build-dataset needs; the resolved copy goes into the manifest."""

    topics: TopicsConfig = field(default_factory=TopicsConfig)
    match: MatchConfig = field(default_factory=MatchConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    label: LabelConfig = field(default_factory=LabelConfig)
    # 'auto': the map topic when the bag has it, else render from poses; 'topic'; 'render'.
    map_source: str = 'auto'
    # World (shipped name or YAML path) whose road graph renders maps from poses, or a road-graph
    # file (nav2_route GeoJSON or the project's graph YAML, monet_ros/navigation/map_files.py).
    world: str = ''
    # Rendering from poses, the route is what the car drove after the frame; near the end of a
    # bag that is cut short. Frames with less driven route ahead than this are dropped: 12 m
    # covers the map's window (6 m ahead, 5 m to the side).
    min_route_ahead_m: float = 12.0
    topology_map: TopologyMapConfig = field(default_factory=TopologyMapConfig)
    # The one preprocessing function's settings; output_size is the shards' image size.
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    # Drop frames flagged on topics.perturbing: their commands steer away from the path on
    # purpose (the recovery after it is kept). Bags without the topic lose nothing.
    drop_perturbed: bool = True
    # How sources are identified in the manifest: SHA-256 of every file, or size + mtime.
    source_hash: str = 'sha256'
    # Samples per append to the shard files.
    write_batch: int = 256
    # The camera's horizontal field of view, degrees; 0: from the CameraInfo recorded beside the
    # camera topic, else the training camera or the D435i stream of that size
    # (sensors/camera_input.py, the rule every frame goes through).
    camera_hfov_deg: float = 0.0
    # Keep this many of the frames that pass every rule, drawn uniformly at random over all
    # bags with sample_seed (0: keep them all); the rest are dropped as sampled_out. A data set
    # of the same size as another, on uniformly sampled frames (issue 25's baseline round).
    sample_frames: int = 0
    sample_seed: int = 0

    def __post_init__(self):
        if self.sample_frames < 0:
            raise ValueError(f'sample_frames must be >= 0, got {self.sample_frames}')
        if self.map_source not in MAP_SOURCES:
            raise ValueError(f'map_source {self.map_source!r} is not one of {MAP_SOURCES}')
        if self.source_hash not in SOURCE_HASHES:
            raise ValueError(f'source_hash {self.source_hash!r} is not one of {SOURCE_HASHES}')
        if not (0.0 <= self.camera_hfov_deg < 180.0):
            raise ValueError(f'camera_hfov_deg must be in [0, 180), got {self.camera_hfov_deg}')
        if self.write_batch < 1:
            raise ValueError('write_batch must be >= 1')
        if self.min_route_ahead_m < 0:
            raise ValueError('min_route_ahead_m must be >= 0')


def load_dataset_config(path=None, overrides=None):
    """Defaults, then the YAML at ``path``, then a nested ``overrides`` mapping."""
    return configio.load(DatasetConfig, path, overrides)


# ---- stamps and matching (pure) -------------------------------------------------------------

def header_stamp_ns(raw):
    """Stamp (int ns) of the std_msgs/Header that starts a CDR message, read without decoding.

    Image, LaserScan, PoseStamped and TwistStamped all begin with a Header, whose stamp is an
    int32 sec and a uint32 nanosec right after the 4-byte encapsulation header.
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise BagError(f'message of {len(raw)} bytes has no CDR header stamp')
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * _NS + nanosec


def match_latest(queries, stamps, tolerance_ns):
    """For each query stamp, the index of the latest ``stamps`` entry at or before it.

    Returns (index (Q,) int64, -1 for none; reason (Q,) int8: 0 matched, 1 none at or before,
    2 older than ``tolerance_ns``). ``stamps`` need not be sorted; among equal stamps the last
    one wins (the command that was in effect).
    """
    queries = np.asarray(queries, dtype=np.int64)
    stamps = np.asarray(stamps, dtype=np.int64)
    index = np.full(queries.shape, -1, dtype=np.int64)
    reason = np.ones(queries.shape, dtype=np.int8)
    if stamps.size == 0:
        return index, reason
    order = np.argsort(stamps, kind='stable')
    sorted_stamps = stamps[order]
    pos = np.searchsorted(sorted_stamps, queries, side='right') - 1
    found = pos >= 0
    age = queries - sorted_stamps[np.maximum(pos, 0)]
    fresh = found & (age <= tolerance_ns)
    index[fresh] = order[pos[fresh]]
    reason[fresh] = 0
    reason[found & ~fresh] = 2
    return index, reason


def match_nearest(queries, stamps, tolerance_ns):
    """For each query stamp, the index of the nearest ``stamps`` entry within the tolerance.

    Returns index (Q,) int64 with -1 where nothing lies within ``tolerance_ns``; on a tie the
    earlier stamp wins.
    """
    queries = np.asarray(queries, dtype=np.int64)
    stamps = np.asarray(stamps, dtype=np.int64)
    index = np.full(queries.shape, -1, dtype=np.int64)
    if stamps.size == 0:
        return index
    order = np.argsort(stamps, kind='stable')
    s = stamps[order]
    right = np.clip(np.searchsorted(s, queries, side='left'), 0, s.size - 1)
    left = np.clip(right - 1, 0, s.size - 1)
    d_left = np.abs(queries - s[left])
    d_right = np.abs(s[right] - queries)
    pick = np.where(d_left <= d_right, left, right)
    ok = np.minimum(d_left, d_right) <= tolerance_ns
    index[ok] = order[pick[ok]]
    return index


def interpolate_poses(queries, stamps, poses, tolerance_ns):
    """Poses (Q, 3) at the query stamps and a (Q,) mask of those found.

    Between two poses that both lie within the tolerance the pose is interpolated (yaw the short
    way round); otherwise the nearest pose within the tolerance is taken.
    """
    queries = np.asarray(queries, dtype=np.int64)
    stamps = np.asarray(stamps, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((queries.size, 3))
    ok = np.zeros(queries.size, dtype=bool)
    if stamps.size == 0:
        return out, ok
    order = np.argsort(stamps, kind='stable')
    s, p = stamps[order], poses[order]
    nearest = match_nearest(queries, s, tolerance_ns)
    ok = nearest >= 0
    out[ok] = p[nearest[ok]]
    hi = np.searchsorted(s, queries, side='left')
    lo = hi - 1
    both = ((lo >= 0) & (hi < s.size))
    lo_c, hi_c = np.clip(lo, 0, s.size - 1), np.clip(hi, 0, s.size - 1)
    both &= (queries - s[lo_c] <= tolerance_ns) & (s[hi_c] - queries <= tolerance_ns)
    both &= s[hi_c] > s[lo_c]
    if np.any(both):
        a, b = p[lo_c[both]], p[hi_c[both]]
        w = ((queries[both] - s[lo_c[both]]) / (s[hi_c[both]] - s[lo_c[both]]))[:, None]
        dyaw = (b[:, 2] - a[:, 2] + np.pi) % (2.0 * np.pi) - np.pi
        mixed = a + w * (b - a)
        mixed[:, 2] = (a[:, 2] + w[:, 0] * dyaw + np.pi) % (2.0 * np.pi) - np.pi
        out[both] = mixed
        ok[both] = True
    return out, ok


def split_blocks(blocks, val_fraction, seed):
    """Choose the val blocks: {block key: 'train' | 'val'} for ``blocks`` {key: frame count}.

    The rule: the keys in sorted order, permuted by ``numpy.random.default_rng(seed)``, go to
    val one by one while that brings the val share of frames closer to ``val_fraction``. With
    two or more non-empty blocks and a fraction > 0 at least one block is val and one is train.
    """
    keys = sorted(blocks)
    total = sum(blocks[k] for k in keys)
    split = {k: 'train' for k in keys}
    nonempty = [k for k in keys if blocks[k] > 0]
    if val_fraction <= 0 or len(nonempty) < 2:
        return split
    target = val_fraction * total
    order = np.random.default_rng(seed).permutation(len(keys))
    val = 0
    chosen = 0
    for i in order:
        k = keys[int(i)]
        n = blocks[k]
        if n == 0:
            continue
        if chosen == len(nonempty) - 1:
            break  # keep one block for training
        if chosen and abs(val + n - target) >= abs(val - target):
            continue
        split[k] = 'val'
        val += n
        chosen += 1
    return split


class DrivenRoute:
    """The route the car drove, in hindsight: its poses snapped onto the road graph.

    Each pose is projected onto the nearest edge; where consecutive poses sit on two edges that
    share a node, the node is inserted, so the line follows the centre lines round corners. For
    a frame at time t, ``route_at(t)`` is this line from the car onward: what the route planner
    would have drawn for a goal at the end of the drive, without needing the goal.
    """

    def __init__(self, graph, stamps, positions, *, min_spacing_m=0.1):
        stamps = np.asarray(stamps, dtype=np.int64)
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        if stamps.size == 0:
            raise ValueError('no poses to build the driven route from')
        if graph.num_edges == 0:
            raise ValueError('the road graph has no edges')
        order = np.argsort(stamps, kind='stable')
        stamps, positions = stamps[order], positions[order]
        a = graph.nodes[graph.edges[:, 0]]  # (E, 2)
        b = graph.nodes[graph.edges[:, 1]]
        seg = b - a
        len2 = np.maximum(np.einsum('ij,ij->i', seg, seg), 1e-12)
        snapped = np.empty_like(positions)
        edge = np.empty(len(positions), dtype=np.int64)
        for lo in range(0, len(positions), 8192):
            p = positions[lo:lo + 8192]
            # (P, 1, 2) - (1, E, 2) -> (P, E, 2); t (P, E)
            t = np.clip(np.einsum('pej,ej->pe', p[:, None, :] - a[None], seg) / len2, 0, 1)
            closest = a[None] + t[..., None] * seg[None]  # (P, E, 2)
            dist = np.hypot(*(closest - p[:, None, :]).transpose(2, 0, 1))
            k = np.argmin(dist, axis=1)
            edge[lo:lo + 8192] = k
            snapped[lo:lo + 8192] = closest[np.arange(len(p)), k]
        points, times = [snapped[0]], [stamps[0]]
        for i in range(1, len(snapped)):
            if edge[i] != edge[i - 1]:
                shared = (set(graph.edges[edge[i]].tolist())
                          & set(graph.edges[edge[i - 1]].tolist()))
                if shared:
                    points.append(graph.nodes[shared.pop()])
                    times.append(stamps[i])
                points.append(snapped[i])
                times.append(stamps[i])
            elif np.hypot(*(snapped[i] - points[-1])) >= min_spacing_m:
                points.append(snapped[i])
                times.append(stamps[i])
        self.points = np.array(points)
        self.times = np.array(times, dtype=np.int64)
        step = np.hypot(*np.diff(self.points, axis=0).T)
        self.arc = np.concatenate([[0.0], np.cumsum(step)])

    def _vertex(self, stamp_ns):
        return np.clip(np.searchsorted(self.times, stamp_ns, side='right') - 1, 0,
                       len(self.times) - 1)

    def ahead_m(self, stamps_ns):
        """Driven route left after each stamp, metres (from the line's vertex at that time)."""
        return self.arc[-1] - self.arc[self._vertex(np.asarray(stamps_ns, dtype=np.int64))]

    def route_at(self, stamp_ns, lookahead_m, behind_m=0.0):
        """Return (Route, anchor window (s_min, s_max)) of the driven line around ``stamp_ns``."""
        j = int(self._vertex(stamp_ns))
        s0 = self.arc[j]
        first = max(0, int(np.searchsorted(self.arc, s0 - behind_m - 1.0, side='right')) - 1)
        last = int(np.searchsorted(self.arc, s0 + lookahead_m + 1.0, side='left')) + 1
        pts = self.points[first:last + 1]
        here = s0 - self.arc[first]
        # The anchor stays next to the car's own stretch, even where the drive later passes by
        # the same place again (a loop or an out-and-back corridor).
        return Route(pts), (max(0.0, here - 1.0), here + 1.5)


# ---- sources --------------------------------------------------------------------------------

def describe_source(path, how='sha256'):
    """Identify a bag for the manifest: its files with SHA-256 (or size + mtime)."""
    path = pathlib.Path(path)
    files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]
    out = []
    for p in files:
        st = p.stat()
        entry = {'name': p.name, 'size': st.st_size}
        if how == 'sha256':
            entry['sha256'] = file_sha256(p, chunk_bytes=1 << 22)
        else:
            entry['mtime_ns'] = st.st_mtime_ns
        out.append(entry)
    info = {'path': str(path.resolve()), 'files': out}
    recording = path / RECORDING_FILE if path.is_dir() else None
    if recording is not None and recording.is_file():
        try:
            info['recording'] = yaml.safe_load(recording.read_text(encoding='utf-8'))
        except (OSError, yaml.YAMLError) as exc:
            info['recording_error'] = f'{recording}: {exc}'
    return info


@dataclass
class _Plan:
    """What pass 1 found in one bag and decided for each of its camera frames."""

    path: pathlib.Path
    map_mode: str
    has_task: bool
    stamps: np.ndarray          # (F,) camera stamps, bag order
    reasons: list               # (F,) '' kept or the drop reason
    actions: np.ndarray         # (F, 2)
    tasks: np.ndarray           # (F,) int
    map_index: np.ndarray       # (F,) index into the bag's map messages (topic mode)
    poses: np.ndarray           # (F, 3) (render mode)
    route: object = None
    splits: list = None
    unknown_labels: dict = field(default_factory=dict)
    camera_info: object = None  # Intrinsics from the bag's CameraInfo, or None
    interventions: np.ndarray = None  # (F,) bool: the label is a person's or the controller's
    trigger: str = ''           # the snapshot's trigger ('' for a bag that is no snapshot)
    snapshot: dict = field(default_factory=dict)  # its monet_ros.snapshot.* custom_data


def _task_ids(labels):
    ids = np.full(len(labels), -1, dtype=np.int64)
    unknown = {}
    for i, text in enumerate(labels):
        if text in TASK_NAMES:
            ids[i] = TASK_NAMES.index(text)
        else:
            unknown[text] = unknown.get(text, 0) + 1
    return ids, unknown


def _plan_bag(path, cfg, graph):
    """Pass 1: read stamps and small messages of one bag and match every camera frame."""
    topics, match, label = cfg.topics, cfg.match, cfg.label
    executed = label.source == 'executed'
    with open_bag(path) as bag:
        have = bag.topics
        needed = [('camera', topics.camera)]
        needed += ([('MoNet command', label.monet_command), ('vehicle mode', label.vehicle_mode)]
                   if executed else [('command', topics.command)])
        for role, name in needed:
            if name not in have:
                raise DatasetError(f'{path}: no {role} topic {name!r} (the bag has '
                                   f'{sorted(have)}); set the topic name option')
        if have[topics.camera].msgtype not in camera_input.IMAGE_TYPES:
            raise DatasetError(f'{path}: camera topic {topics.camera} is '
                               f'{have[topics.camera].msgtype}, not an Image or CompressedImage')
        camera_info = _camera_info(bag, path, topics.camera)
        has_map = topics.topology_map in have
        if cfg.map_source == 'topic' and not has_map:
            raise DatasetError(f'{path}: no map topic {topics.topology_map!r} (map_source '
                               f'topic); the bag has {sorted(have)}')
        map_mode = 'topic' if has_map and cfg.map_source != 'render' else 'render'
        if map_mode == 'render':
            if graph is None:
                raise DatasetError(
                    f'{path}: has no {topics.topology_map!r} to take maps from; pass --world '
                    'W to render them from the poses with the road graph of that world')
            if topics.pose not in have:
                raise DatasetError(f'{path}: cannot render maps: no pose topic '
                                   f'{topics.pose!r} (the bag has {sorted(have)})')
            try:
                pose_source = PoseSource(have[topics.pose].msgtype, topic=topics.pose,
                                         map_frame=topics.map_frame,
                                         base_frame=topics.base_frame)
            except PoseSourceError as exc:
                raise DatasetError(f'{path}: {exc}') from None
        has_task = topics.task in have
        has_flag = cfg.drop_perturbed and topics.perturbing in have
        # Each command topic read, by its role: 'command' (label.source command) or the
        # executed roles 'monet', 'rc', 'controller' (those the bag has).
        roles = ({'monet': label.monet_command, 'rc': label.rc_command,
                  'controller': label.controller_command} if executed
                 else {'command': topics.command})
        roles = {role: name for role, name in roles.items() if name in have}
        states = ({'mode': label.vehicle_mode, 'source': label.hybrid_source}
                  if executed else {})
        states = {role: name for role, name in states.items() if name in have}
        for name in states.values():
            if have[name].msgtype != bagmsg.STRING:
                raise DatasetError(f'{path}: {name} is {have[name].msgtype}, not a '
                                   f'{bagmsg.STRING} (the bridge mode or the arbiter source)')
        wanted = [topics.camera, *sorted(set(roles.values()) | set(states.values()))]
        wanted += [topics.topology_map] if map_mode == 'topic' else [topics.pose]
        # A TF pose topic needs the static edges too (base_footprint -> base_link, say).
        static_tf = (map_mode == 'render' and pose_source.is_tf
                     and STATIC_TF_TOPIC in have and topics.pose != STATIC_TF_TOPIC)
        wanted += [STATIC_TF_TOPIC] if static_tf else []
        wanted += [topics.task] if has_task else []
        wanted += [topics.perturbing] if has_flag else []
        use_header = match.stamps == 'header'
        cam, cam_bag, maps, poses, pose_t, task_t, labels, flag_t, flags = (
            [] for _ in range(9))
        commands = {name: ([], [], []) for name in roles.values()}  # values, stamps, valid
        state_msgs = {name: ([], []) for name in states.values()}   # bag stamps, texts
        for m in bag.messages(wanted):
            if m.topic == topics.camera:
                cam.append(header_stamp_ns(m.data) if use_header else m.stamp_ns)
                cam_bag.append(m.stamp_ns)
            elif m.topic == topics.topology_map:
                maps.append(header_stamp_ns(m.data) if use_header else m.stamp_ns)
            elif m.topic in commands:
                cmd, cmd_t, cmd_ok = commands[m.topic]
                steer, throttle, stamp = bagmsg.msg_to_command(m.decode())
                cmd.append((steer, throttle))
                cmd_t.append(stamp if use_header else m.stamp_ns)
                cmd_ok.append(all(math.isfinite(v) and abs(v) <= 1.0 for v in (steer, throttle)))
            elif m.topic in state_msgs:
                state_msgs[m.topic][0].append(m.stamp_ns)
                state_msgs[m.topic][1].append(str(m.decode().data))
            elif m.topic == topics.pose or m.topic == STATIC_TF_TOPIC:
                for x, y, yaw, stamp in pose_source.poses(
                        m.decode(), static=m.topic != topics.pose):
                    poses.append((x, y, yaw))
                    pose_t.append(stamp if use_header else m.stamp_ns)
            elif m.topic == topics.task:
                task_t.append(m.stamp_ns)
                labels.append(m.decode().data)
            else:
                flag_t.append(m.stamp_ns)
                flags.append(bool(m.decode().data))
    if map_mode == 'render' and pose_source.is_tf and not poses:
        raise DatasetError(f'{path}: {pose_source.missing_chain()}')
    stamps = np.asarray(cam, dtype=np.int64)
    n = stamps.size
    reasons = [''] * n
    tol = lambda s: int(round(s * _NS))  # noqa: E731 - local shorthand
    # Which role labels each frame ('' where none may), and why not.
    role_of, role_reason = _label_roles(
        np.asarray(cam_bag, dtype=np.int64), label,
        {role: state_msgs[name] for role, name in states.items()})
    matched = {}  # role -> (index, reason, values, valid) of its command topic
    for role in set(role_of) - {''}:
        cmd, cmd_t, cmd_ok = commands.get(roles.get(role), ([], [], []))
        ci, creason = match_latest(stamps, cmd_t, tol(match.command_tolerance_s))
        matched[role] = (ci, creason, np.asarray(cmd, dtype=np.float64).reshape(-1, 2),
                         np.asarray(cmd_ok, dtype=bool))
    actions = np.zeros((n, 2), dtype=np.float32)
    map_index = np.full(n, -1, dtype=np.int64)
    pose_out = np.zeros((n, 3))
    route = None
    short = np.zeros(n, dtype=bool)
    if map_mode == 'topic':
        map_index = match_nearest(stamps, maps, tol(match.map_tolerance_s))
        map_found = map_index >= 0
    else:
        pose_out, map_found = interpolate_poses(stamps, pose_t, poses,
                                                tol(match.pose_tolerance_s))
        if pose_t:
            route = DrivenRoute(graph, pose_t, np.asarray(poses)[:, :2])
            short = route.ahead_m(stamps) < cfg.min_route_ahead_m
    perturbed = np.zeros(n, dtype=bool)
    if flags:
        fi = match_nearest(stamps, flag_t, tol(match.task_tolerance_s))
        perturbed[fi >= 0] = np.asarray(flags)[fi[fi >= 0]]
    for i in range(n):
        if not map_found[i]:
            reasons[i] = 'no_map' if map_mode == 'topic' else 'no_pose'
        elif map_mode == 'render' and short[i]:
            reasons[i] = 'route_ends'
        elif not role_of[i]:
            reasons[i] = role_reason[i]
        elif label.keep == 'interventions' and role_of[i] == 'monet':
            reasons[i] = 'not_intervention'
        elif matched[role_of[i]][1][i] == 1:
            reasons[i] = 'no_command'
        elif matched[role_of[i]][1][i] == 2:
            reasons[i] = 'stale_command'
        else:
            ci, _, cmd_arr, cmd_ok = matched[role_of[i]]
            if not cmd_ok[ci[i]]:
                reasons[i] = 'bad_command'
            elif perturbed[i]:
                reasons[i] = 'perturbation'
            else:
                actions[i] = cmd_arr[ci[i]]
    interventions = np.array([r in ('rc', 'controller') for r in role_of], dtype=bool)
    tasks = np.full(n, -1, dtype=np.int64)
    unknown = {}
    if has_task and labels:
        ids, unknown = _task_ids(labels)
        ti = match_nearest(stamps, task_t, tol(match.task_tolerance_s))
        tasks[ti >= 0] = ids[ti[ti >= 0]]
    snapshot = _snapshot_data(path)
    return _Plan(path=pathlib.Path(path), map_mode=map_mode, has_task=has_task, stamps=stamps,
                 reasons=reasons, actions=actions, tasks=tasks, map_index=map_index,
                 poses=pose_out, route=route, unknown_labels=unknown,
                 camera_info=camera_info, interventions=interventions,
                 trigger=snapshot.get(snapshots.TRIGGER, ''), snapshot=snapshot)


def sample_uniformly(plans, frames, seed):
    """Keep ``frames`` of the plans' kept frames, uniformly at random; drop the rest.

    The dropped ones get the reason 'sampled_out'. Fewer kept frames than ``frames``: all stay.
    """
    kept = [(b, i) for b, plan in enumerate(plans) for i, r in enumerate(plan.reasons) if not r]
    if len(kept) <= frames:
        return
    rng = np.random.default_rng(seed)
    keep = set(rng.choice(len(kept), size=frames, replace=False).tolist())
    for k, (b, i) in enumerate(kept):
        if k not in keep:
            plans[b].reasons[i] = 'sampled_out'


def _latest_text(queries, msgs):
    """Return the text of the latest (bag stamp, text) message at or before each query."""
    stamps, texts = msgs
    index, _ = match_latest(queries, stamps, np.iinfo(np.int64).max)
    return [texts[k] if k >= 0 else None for k in index]


def label_roles(modes, sources, handover):
    """Return (role, drop reason) per frame from its vehicle mode and hybrid source (pure).

    ``modes`` and ``sources`` hold per frame the /vehicle/mode text and the arbiter's source name
    in force (None: none seen yet; ``sources`` None as a whole: the bag ran no arbiter). The
    role is 'rc' (the person drives), 'controller' or 'monet', or '' with the drop reason.
    """
    out = []
    for k, mode in enumerate(modes):
        source = 'monet' if sources is None else sources[k]
        if mode is None:
            out.append(('', 'no_mode'))
        elif mode == RC_OVERRIDE_MODE:
            out.append(('rc', ''))
        elif mode != ARMED_MODE:
            out.append(('', 'not_driven'))
        elif source == CONTROLLER_SOURCE and handover == 'controller':
            out.append(('controller', ''))
        elif source == CONTROLLER_SOURCE and handover == 'drop':
            out.append(('', 'handover'))
        elif source is None and handover != 'monet':
            out.append(('', 'no_source'))
        else:
            out.append(('monet', ''))
    return out


def _label_roles(cam_bag, label, states):
    """Per frame the role whose command labels it ('' and a drop reason where none may)."""
    n = cam_bag.size
    if label.source != 'executed':
        return ['command'] * n, [''] * n
    modes = _latest_text(cam_bag, states['mode'])
    sources = None
    if 'source' in states:
        # '<source>: <why>' (docs/hybrid.md); the source name is what comes before the colon.
        sources = [None if t is None else t.split(':', 1)[0].strip()
                   for t in _latest_text(cam_bag, states['source'])]
    pairs = label_roles(modes, sources, label.handover)
    return [r for r, _ in pairs], [why for _, why in pairs]


def _snapshot_data(path):
    """Return the monet_ros.snapshot.* custom_data of a bag directory ({} for no snapshot)."""
    path = pathlib.Path(path)
    if not (path / 'metadata.yaml').is_file():
        return {}
    custom = snapshots.read_custom_data(path)
    return {k: v for k, v in custom.items() if k.startswith(snapshots.KEY_PREFIX)}


def _assign_splits(plans, split_cfg):
    blocks = {}
    keys = []
    block_ns = split_cfg.block_s * _NS
    for b, plan in enumerate(plans):
        kept = [i for i, r in enumerate(plan.reasons) if not r]
        start = int(plan.stamps.min()) if plan.stamps.size else 0
        plan_keys = [(b, int((int(s) - start) // block_ns)) for s in plan.stamps]
        for k in plan_keys:
            blocks.setdefault(k, 0)
        for i in kept:
            blocks[plan_keys[i]] += 1
        keys.append(plan_keys)
    chosen = split_blocks(blocks, split_cfg.val_fraction, split_cfg.seed)
    for plan, plan_keys in zip(plans, keys):
        plan.splits = [chosen[k] for k in plan_keys]
    return chosen


class _Batches:
    """Collects samples per split and appends them to the ShardWriter in batches."""

    def __init__(self, writer, size):
        self.writer = writer
        self.size = size
        self.rows = {'train': [], 'val': []}

    def add(self, split, image, topology_map, action, stamp, task, intervention, trigger):
        rows = self.rows[split]
        rows.append((image, topology_map, action, stamp, task, intervention, trigger))
        if len(rows) >= self.size:
            self.flush(split)

    def flush(self, split=None):
        for s in ([split] if split else list(self.rows)):
            rows = self.rows[s]
            if not rows:
                continue
            images, maps, actions, stamps, tasks, interventions, triggers = zip(*rows)
            self.writer.append_batch(s, images=np.stack(images), maps=np.stack(maps),
                                     actions=np.stack(actions),
                                     stamps=np.asarray(stamps, dtype=np.int64),
                                     tasks=np.asarray(tasks),
                                     interventions=np.asarray(interventions, dtype=bool),
                                     triggers=np.asarray(triggers, dtype=np.int8))
            self.rows[s] = []


def _camera_info(bag, path, camera_topic):
    """Return the Intrinsics of the first CameraInfo recorded beside the camera, or None."""
    name = camera_input.camera_info_topic(camera_topic)
    info = bag.topics.get(name)
    if info is None or info.msgtype != camera_input.CAMERA_INFO:
        return None
    for m in bag.messages([name]):
        msg = m.decode()
        try:
            return camera_input.Intrinsics.from_camera_info(msg.width, msg.height, msg.k)
        except ValueError as exc:
            raise DatasetError(f'{path}: {name}: {exc}') from None
    return None


def _image(message, camera, cfg):
    """Return the preprocessed uint8 image of a camera message (Image or CompressedImage)."""
    msg = message.decode()
    if message.msgtype == camera_input.COMPRESSED_IMAGE:
        view = camera.from_compressed(msg.format, msg.data)
    else:
        view = camera.from_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
    return to_uint8(preprocess_image(view, cfg))


def _map(msg, size):
    return bagmsg.image_to_numpy(msg, encoding='rgb8', height=size, width=size)


def _write_bag(plan, cfg, graph, batches, counts, first_errors, trigger_names):
    """Pass 2: decode, preprocess and write the kept frames of one bag, in bag order."""
    topics = cfg.topics
    trigger = trigger_names.index(plan.trigger)
    pre, tm = cfg.preprocess, cfg.topology_map
    kept = [i for i, r in enumerate(plan.reasons) if not r]
    wanted = [topics.camera] + ([topics.topology_map] if plan.map_mode == 'topic' else [])
    # Frames still to write per map: a map is kept in memory only while a frame needs it.
    needed_maps = {}
    for i in kept:
        needed_maps[int(plan.map_index[i])] = needed_maps.get(int(plan.map_index[i]), 0) + 1
    kept_set = set(kept)
    camera = camera_input.CameraInput(camera_input.intrinsics_for(cfg.camera_hfov_deg,
                                                                  plan.camera_info))
    maps = {}
    pending = deque()
    frame = map_no = 0

    def drop(i, reason, detail):
        plan.reasons[i] = reason
        first_errors.setdefault(reason, f'{plan.path}: frame {i}: {detail}')

    def emit(i, image, topology_map):
        split = plan.splits[i]
        intervention = bool(plan.interventions[i])
        batches.add(split, image, topology_map, plan.actions[i], int(plan.stamps[i]),
                    int(plan.tasks[i]), intervention, trigger)
        counts[split][int(plan.tasks[i])] = counts[split].get(int(plan.tasks[i]), 0) + 1
        counts['interventions'][split] += intervention
        by_trigger = counts['triggers'][split]
        by_trigger[plan.trigger] = by_trigger.get(plan.trigger, 0) + 1

    def release(i):
        m = int(plan.map_index[i])
        needed_maps[m] -= 1
        if not needed_maps[m]:
            del needed_maps[m]
            maps.pop(m, None)

    with open_bag(plan.path) as bag:
        for m in bag.messages(wanted):
            if m.topic == topics.camera:
                i, frame = frame, frame + 1
                if i not in kept_set:
                    continue
                try:
                    image = _image(m, camera, pre)
                except (ValueError, BagError) as exc:
                    drop(i, 'bad_image', exc)
                    release(i)
                    continue
                if plan.map_mode == 'render':
                    route, window = plan.route.route_at(int(plan.stamps[i]), tm.lookahead_m,
                                                        tm.route_behind_m)
                    emit(i, image, render_topology_map(plan.poses[i], graph, route, tm,
                                                       route_window=window))
                else:
                    pending.append((i, image))
            else:
                j, map_no = map_no, map_no + 1
                if j not in needed_maps:
                    continue
                try:
                    maps[j] = _map(m.decode(), tm.output_size)
                except (ValueError, BagError) as exc:
                    maps[j] = exc
            # Frames leave in bag order, each once the map it was matched to has been read.
            while pending and int(plan.map_index[pending[0][0]]) in maps:
                i, image = pending.popleft()
                topology_map = maps[int(plan.map_index[i])]
                if isinstance(topology_map, Exception):
                    drop(i, 'bad_map', topology_map)
                else:
                    emit(i, image, topology_map)
                release(i)
    if pending or frame != plan.stamps.size:
        raise DatasetError(f'{plan.path}: changed while it was read (the second pass found '
                           f'{frame} frames, the first {plan.stamps.size})')


def _is_bag(path):
    return path.is_file() or (path / 'metadata.yaml').is_file() or any(
        path.glob('*.mcap')) or any(path.glob('*.db3'))


def expand_bags(paths, log=None):
    """Return ``paths`` with each folder of bags (a folder of snapshots) replaced by its bags.

    A directory that is no bag itself (no metadata.yaml, no .mcap or .db3 file) stands for
    every sub-directory of it that is one, in name order (a snapshot's name starts with its
    UTC time, so that is oldest first). A bag left unfinished by a killed recorder is one
    too, so it fails as a single bag would, naming ``monet-ros recover-bag``.
    """
    out = []
    for path in map(pathlib.Path, paths):
        subs = [] if not path.is_dir() or _is_bag(path) else sorted(
            p for p in path.iterdir() if p.is_dir() and _is_bag(p))
        if subs and log is not None:
            log(f'{path}: a folder of {len(subs)} bags')
        out.extend(subs or [path])
    return out


def build_dataset(bags, out_dir, cfg=None, *, overwrite=False, log=None):
    """Build a shard directory at ``out_dir`` from the rosbag2 ``bags``; return its manifest meta.

    ``bags`` may name folders of bags (a flight recorder's snapshots, ``expand_bags``).

    Raises DatasetError (bad settings or topics), BagError (an unreadable bag: the text names
    the file and byte offset) or ShardError (output exists); nothing is left at ``out_dir`` then.
    """
    cfg = cfg or DatasetConfig()
    log = log or (lambda text: None)
    bags = expand_bags(bags, log)
    if not bags:
        raise DatasetError('no bags given')
    out_dir = pathlib.Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise ShardError(f'{out_dir}: already exists (pass overwrite to replace it)')
    if len(set(b.resolve() for b in bags)) != len(bags):
        raise DatasetError('the same bag is given twice')
    graph = None
    if cfg.world and map_files.is_road_graph_file(cfg.world):
        try:
            graph = map_files.load_road_graph(cfg.world)
        except map_files.MapFileError as exc:
            raise DatasetError(str(exc)) from None
    elif cfg.world:
        from monet_ros.sim.world import load_world, WorldError
        try:
            graph = load_world(cfg.world).road_graph()
        except (WorldError, configio.ConfigError) as exc:
            raise DatasetError(f'world {cfg.world!r}: {exc}') from None
    t0 = time.monotonic()
    plans = []
    for path in bags:
        plans.append(_plan_bag(path, cfg, graph))
        trigger = f', snapshot trigger {plans[-1].trigger}' if plans[-1].trigger else ''
        log(f'{path}: {plans[-1].stamps.size} camera frames, maps from {plans[-1].map_mode}'
            f'{trigger}')
    if cfg.sample_frames:
        sample_uniformly(plans, cfg.sample_frames, cfg.sample_seed)
    chosen = _assign_splits(plans, cfg.split)
    counts = {'train': {}, 'val': {}, 'interventions': {'train': 0, 'val': 0},
              'triggers': {'train': {}, 'val': {}}}
    first_errors = {}
    # The known triggers first, then any other a snapshot names (a newer recorder's).
    seen = {p.trigger for p in plans} - {''} - set(snapshots.TRIGGERS)
    trigger_names = ['', *snapshots.TRIGGERS, *sorted(seen)]
    writer = ShardWriter(out_dir, image_size=cfg.preprocess.output_size,
                         map_size=cfg.topology_map.output_size, task_names=list(TASK_NAMES),
                         overwrite=overwrite, trigger_names=trigger_names)
    with writer:
        batches = _Batches(writer, cfg.write_batch)
        for plan in plans:
            _write_bag(plan, cfg, graph, batches, counts, first_errors, trigger_names)
            log(f'{plan.path}: written')
        batches.flush()
        meta = _summary(plans, cfg, counts, chosen, first_errors)
        total = sum(meta['counts'][s]['total'] for s in ('train', 'val'))
        if total == 0:
            raise DatasetError('no frame could be matched: dropped ' + ', '.join(
                f'{k} {v}' for k, v in meta['dropped'].items() if v) + '; first problems: '
                + '; '.join(first_errors.values()))
        meta['build_s'] = round(time.monotonic() - t0, 3)
        writer.meta = meta
    return meta


def _summary(plans, cfg, counts, chosen, first_errors):
    def names(task_counts):
        out = {name: task_counts.get(i, 0) for i, name in enumerate(TASK_NAMES)}
        out['unknown'] = task_counts.get(-1, 0)
        return out

    dropped = {r: 0 for r in DROP_REASONS}
    sources = []
    unknown = {}
    for plan in plans:
        mine = {r: 0 for r in DROP_REASONS}
        for r in plan.reasons:
            if r:
                mine[r] += 1
                dropped[r] += 1
        for k, v in plan.unknown_labels.items():
            unknown[k] = unknown.get(k, 0) + v
        info = describe_source(plan.path, cfg.source_hash)
        info.update({
            'frames_in': int(plan.stamps.size),
            'frames_out': int(sum(1 for r in plan.reasons if not r)),
            'dropped': mine, 'map_source': plan.map_mode, 'has_task': plan.has_task,
            'trigger': plan.trigger, 'snapshot': plan.snapshot,
            'interventions': int(sum(1 for r, v in zip(plan.reasons, plan.interventions)
                                     if v and not r)),
            'first_stamp_ns': int(plan.stamps.min()) if plan.stamps.size else None,
            'last_stamp_ns': int(plan.stamps.max()) if plan.stamps.size else None,
        })
        sources.append(info)
    val_blocks = sorted([list(k) for k, v in chosen.items() if v == 'val'])
    return {
        'sources': sources,
        'frames_in': int(sum(p.stamps.size for p in plans)),
        'counts': {s: {'total': int(sum(counts[s].values())), 'tasks': names(counts[s]),
                       'interventions': int(counts['interventions'][s]),
                       'triggers': dict(sorted(counts['triggers'][s].items()))}
                   for s in ('train', 'val')},
        'dropped': dropped,
        'first_drop_reasons': first_errors,
        'unknown_task_labels': unknown,
        'blocks': {'total': len(chosen), 'val': val_blocks},
        'config': configio.to_dict(cfg),
    }

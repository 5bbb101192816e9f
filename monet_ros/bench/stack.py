"""The stack section: the real nodes over DDS on loopback, per variant of the levers.

What runs is the one stack description (bringup.specs.node_plans, as ``up sim``); the
nodes' traces give per-hop latencies and frame counts, /proc their CPU.
"""
import dataclasses
import json
import math
import os
import pathlib
import queue
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
import typing

import numpy as np

from monet_ros import bringup, realtime
from monet_ros.bench.harness import interleaved, ratio, row, summarise
from monet_ros.bringup.stack import FLIGHT_RECORDER_NODE


# ----- the stack over DDS ----------------------------------------------------------------------
# The hops a camera frame takes, by its stamp: (key, label, (role, event) from, (role, event) to);
# the events are those of monet_ros/nodes/trace.py, the role 'camera' is the node that publishes
# the frames (the camera node, or the sim).
STACK_HOPS = (
    ('render', 'camera: frame due -> publish (sim render)', ('camera', 'due'),
     ('camera', 'publish')),
    ('camera_to_monet', 'camera publish -> monet receive', ('camera', 'publish'),
     ('monet', 'receive')),
    ('monet_to_command', 'monet receive -> command publish', ('monet', 'receive'),
     ('monet', 'command')),
    # Within monet: the hand-over to its inference thread, the frame's conversion and the
    # network, and the command's making (nodes/monet.py's take and inferred events).
    ('monet_handoff', '  monet: receive -> inference thread takes it', ('monet', 'receive'),
     ('monet', 'take')),
    ('monet_infer', '  monet: taken -> network done (conversion + model)', ('monet', 'take'),
     ('monet', 'inferred')),
    ('monet_publish', '  monet: network done -> command publish', ('monet', 'inferred'),
     ('monet', 'command')),
    ('command_to_serial', 'command publish -> serial write', ('monet', 'command'),
     ('serial_bridge', 'write')),
    ('end_to_end', 'camera publish -> serial write', ('camera', 'publish'),
     ('serial_bridge', 'write')),
)
# Where a frame can be lost, in order: (key, what the count is, (role, event) that counts it).
STACK_STAGES = (
    ('due', 'camera frames due', ('camera', 'due')),
    ('published', 'published by the camera', ('camera', 'publish')),
    ('received', 'received by monet', ('monet', 'receive')),
    ('commanded', 'command published by monet', ('monet', 'command')),
    ('bridge_received', 'command received by the bridge', ('serial_bridge', 'receive')),
    ('written', 'written to the serial port', ('serial_bridge', 'write')),
)
# monet's reasons for not commanding a frame it received (monet_ros/nodes/monet.py trace events).
MONET_REFUSALS = ('superseded', 'no_map', 'stale', 'rejected', 'invalid')
# Which frames: 'node' plays frames the sim rendered beforehand through the camera node (the
# car's own node; the sim then renders nothing), 'sim' has the sim render and publish them
# (as `monet-ros up sim`). Either way the sim drives the car from its virtual Arduino.
STACK_CAMERAS = ('node', 'sim')
# 'minimal' has the sim publish the true pose in place of the pose node; 'full' runs what
# `monet-ros up sim` runs (monet_ros/bringup/stack.py MODES), pose and interpreter included.
STACK_NODE_SETS = ('minimal', 'full')
STACK_FRAMES = 30                # distinct frames the camera node plays, in a loop


@dataclasses.dataclass(frozen=True)
class CameraForm:
    """A camera stream as the car has it: the frames the camera node plays, and how they go.

    The frames are the sim's renders at the stream's size and field of view (sensors/
    camera_input.py D435I_HFOV_DEG), made before the run; the camera node publishes them in
    ``camera`` parameters' form, and the monet node converts each to its input (``monet``).
    """

    key: str
    label: str
    width: int
    height: int
    hfov_deg: float
    camera: dict = dataclasses.field(default_factory=dict)   # camera node parameters
    monet: dict = dataclasses.field(default_factory=dict)    # monet node parameters

    @property
    def frame_bytes(self):
        """Bytes of one raw frame on the wire (0 for JPEG: it fits any transport)."""
        if self.camera.get('transport') == 'compressed':
            return 0
        return self.width * self.height * (3 if self.camera.get('encoding') == 'rgb8' else 1)


# The training camera (the sim's own 640x480, passed through) and the D435i's streams as
# realsense-ros publishes them: infra1 mono8, colour rgb8, and colour through image_transport's
# compressed plugin (JPEG at its default quality 95, format 'rgb8; jpeg compressed bgr8').
STACK_FORMS = (
    CameraForm('mono8_640x480', 'mono8 640x480 (the training camera)', 640, 480, 87.0),
    CameraForm('mono8_848x480', 'mono8 848x480 (D435i infra1, 87 deg)', 848, 480, 87.0,
               camera={'encoding': 'mono8'}),
    CameraForm('rgb8_1280x720', 'rgb8 1280x720 (D435i colour, 69 deg)', 1280, 720, 69.0,
               camera={'encoding': 'rgb8'}),
    CameraForm('jpeg_1280x720', 'jpeg 1280x720 (D435i colour, image_transport compressed)',
               1280, 720, 69.0,
               camera={'encoding': 'rgb8', 'transport': 'compressed', 'jpeg_quality': 95},
               monet={'image_transport': 'compressed'}),
)
DEFAULT_FORM = 'mono8_640x480'
# monet_ros/nodes/runner.py reads the executor from this variable (EXECUTOR_ENV there).
EXECUTOR_ENV = 'MONET_ROS_EXECUTOR'
DDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
# Fast DDS transports: builtin (UDPv4 + shared memory, Fast DDS's default) or a profile file.
DDS_PROFILES = {'shm': 'fastdds_shm.xml', 'udp': 'fastdds_udp_loopback.xml'}
STACK_TARGET_MARGIN_MS = 5.0     # issue 11: end-to-end p99 <= model p50 + 5 ms
STACK_WINDOW_S = 10.0            # spreads are over windows of this length
# Issue 25, the flight recorder's cost (docs/flight_recorder.md): its snapshots go into this
# folder of the run's (a temporary one under the section); its ~/snapshot is called this far
# into the 'on' run's window, so that the snapshot's window (after_s, 5 s, past the call) closes
# and is written while the window is measured.
SNAPSHOT_FOLDER = 'snapshots'
SNAPSHOT_AT = 0.25
SNAPSHOT_TIMEOUT_S = 30.0        # to find the service, and for its reply
# `--flight-recorder-ab`: the recorder off, then on; the same stack otherwise.
FLIGHT_RECORDER_AB = ('shipped', 'flight_recorder')


def stack_node_names(nodes='minimal', camera='node'):
    """Return the nodes a stack run starts, in start order (sensors first, the bridge last)."""
    names = ['sim'] + (['camera'] if camera == 'node' else [])
    names += (['pose'] if nodes == 'full' else []) + ['topology_map', 'monet']
    return tuple(names + (['interpreter'] if nodes == 'full' else []) + ['serial_bridge'])


@dataclasses.dataclass(frozen=True)
class StackVariant:
    """One configuration of the stack: the four levers, None where the node's default holds."""

    key: str
    label: str
    executor: typing.Optional[str] = 'single'        # 'single' or 'events'
    send_on_command: typing.Optional[bool] = False   # the bridge writes a new command at once
    io_binding: typing.Optional[bool] = False        # ONNX Runtime on bound buffers
    # 'builtin', a key of DDS_PROFILES, or 'auto': what `monet-ros up` picks for the frame
    # size (bringup/transport.py: shared memory with 4 MiB segments for frames over 512 KiB)
    dds: str = 'builtin'
    direct_crop: typing.Optional[bool] = False       # the camera rule straight to the crop
    flight_recorder: bool = False                    # the flight recorder runs beside the stack
    # SCHED_FIFO of monet and serial_bridge (nodes/priority.py), as `up robot` sets it
    realtime_priority: typing.Optional[int] = None

    def params(self):
        """Return {node: {parameter: value}} this variant sets."""
        bridge = {key: value for key, value in (('send_on_command', self.send_on_command),
                                                ('realtime_priority', self.realtime_priority))
                  if value is not None}
        monet = {key: value for key, value in (('io_binding', self.io_binding),
                                               ('direct_crop', self.direct_crop),
                                               ('realtime_priority', self.realtime_priority))
                 if value is not None}
        return {node: values for node, values in (('serial_bridge', bridge), ('monet', monet))
                if values}

    def env(self, config):
        """Return {variable: value, or None to unset it} this variant sets for every node."""
        profile = (str(config / DDS_PROFILES[self.dds]) if self.dds in DDS_PROFILES
                   else None)
        return {EXECUTOR_ENV: self.executor, DDS_PROFILE_ENV: profile}


# The baseline is the stack before issue 11's levers; each lever changes one thing; 'shipped'
# runs the nodes' own defaults (the levers adopted).
STACK_VARIANTS = (
    StackVariant('baseline', 'baseline (single-threaded executor, tick-only bridge, feed '
                             'dict, builtin DDS transports)'),
    StackVariant('events_executor', 'rclpy EventsExecutor', executor='events'),
    StackVariant('send_on_command', 'bridge writes a new command at once',
                 send_on_command=True),
    StackVariant('io_binding', 'ONNX Runtime I/O binding', io_binding=True),
    StackVariant('shm', 'Fast DDS shared memory, 4 MiB segments (config/fastdds_shm.xml)',
                 dds='shm'),
    StackVariant('udp', 'Fast DDS UDP on loopback only (config/fastdds_udp_loopback.xml)',
                 dds='udp'),
    StackVariant('direct_crop', "camera rule straight to the model's crop (issue 24)",
                 direct_crop=True),
    StackVariant('two_step_view', 'as shipped but the two-step camera view (before issue 24)',
                 executor=None, send_on_command=None, io_binding=None, direct_crop=False,
                 dds='auto'),
    StackVariant('shipped', 'as shipped (node defaults, the transport `up` picks)',
                 executor=None, send_on_command=None, io_binding=None, direct_crop=None,
                 dds='auto'),
    StackVariant('shipped_shm', 'as shipped, Fast DDS shared memory with 4 MiB segments (an '
                                'rgb8 1280x720 frame is 2.7 MB)', executor=None,
                 send_on_command=None, io_binding=None, direct_crop=None, dds='shm'),
    # The control path on SCHED_FIFO as `up robot` runs it (MODE_PARAMS; docs/performance.md).
    StackVariant('realtime', f'as shipped, monet and serial_bridge on SCHED_FIFO '
                             f'{realtime.ROBOT_PRIORITY} (as up robot runs them)',
                 executor=None, send_on_command=None, io_binding=None, direct_crop=None,
                 dds='auto', realtime_priority=realtime.ROBOT_PRIORITY),
    # Issue 25: what keeping the stack's topics in memory costs the control path (beside
    # 'shipped'; docs/flight_recorder.md).
    StackVariant('flight_recorder', 'as shipped, with the flight recorder keeping every stack '
                                    'topic in memory', executor=None, send_on_command=None,
                 io_binding=None, direct_crop=None, flight_recorder=True, dds='auto'),
)


def read_trace(path):
    """Return {event: {stamp_ns: first t_ns}} of a trace file (monet_ros/nodes/trace.py).

    A missing file is empty; a malformed line is a ValueError naming the file and line, except
    a last line without its newline (the node was killed while writing it), which is skipped.
    """
    events = {}
    path = pathlib.Path(path)
    if not path.is_file():
        return events
    with open(path, encoding='ascii') as f:
        for n, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                kind, stamp, t = parts[0], int(parts[1]), int(parts[2])
            except (IndexError, ValueError):
                if not line.endswith('\n'):
                    break
                raise ValueError(f'{path}:{n}: not a trace line: {line.strip()[:80]!r}') from None
            first = events.setdefault(kind, {})
            if stamp not in first or t < first[stamp]:
                first[stamp] = t
    return events


def cpu_seconds(pid):
    """Return the user + system CPU seconds of process ``pid`` (/proc/<pid>/stat), or None."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    # After the command name: state is field 3 of proc(5), utime 14 and stime 15.
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def machine_busy():
    """Return (busy, total) jiffies of all CPUs from /proc/stat, or None."""
    try:
        with open('/proc/stat', encoding='ascii') as f:
            values = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = values[3] + (values[4] if len(values) > 4 else 0)   # idle + iowait
    total = sum(values[:8])                                   # guest time is inside user
    return total - idle, total


def _percentiles(values_ms):
    a = np.asarray(values_ms, dtype=np.float64)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def stack_figures(segments, *, window_s=STACK_WINDOW_S):
    """Per-hop latencies and per-stage frame counts of the frames due in each segment's window.

    ``segments`` is [(traces, t0_ns, t1_ns)], ``traces`` {role: read_trace(...)} with the roles
    of STACK_HOPS. A frame is keyed by its camera stamp and counts in the window its ``due``
    time falls in (its publication where the camera has no ``due``: the camera node). Each hop
    is a row (summarise's keys: p50/p99 over all its frames; spreads over windows of
    ``window_s``; ``segment_p50_ms`` per segment); ``frames`` counts every stage, ``lost`` what
    each stage lost, ``monet_refusals`` why monet commanded no frame it received, ``foreign``
    stamps the camera never made (another stack on this domain id). ``dropped`` counts the
    frames the stack lost (published, never written); ``not_rendered`` those the sim did not
    render in time (due, never published): the stand-in camera's, not the stack's.
    """
    per_hop = {key: [] for key, *_ in STACK_HOPS}   # [(segment, window, ms)]
    frames = dict.fromkeys((key for key, _, _ in STACK_STAGES), 0)
    refusals = dict.fromkeys(MONET_REFUSALS, 0)
    foreign = windows_total = 0
    for k, (traces, t0_ns, t1_ns) in enumerate(segments):
        def times(role, event, traces=traces, counting=True):
            # A camera without 'due' (the camera node) counts a frame from its publication;
            # its render hop has no samples.
            if (counting and role == 'camera' and event == 'due'
                    and 'due' not in traces.get('camera', {})):
                event = 'publish'
            return traces.get(role, {}).get(event, {})

        due = {s: t for s, t in times('camera', 'due').items() if t0_ns <= t < t1_ns}
        windows = max(1, int(round((t1_ns - t0_ns) / 1e9 / window_s)))
        windows_total += windows
        edges = np.linspace(t0_ns, t1_ns, windows + 1)
        slot = {s: min(windows - 1, int(np.searchsorted(edges, t, side='right')) - 1)
                for s, t in due.items()}
        for key, _, (src_role, src_event), (dst_role, dst_event) in STACK_HOPS:
            src = times(src_role, src_event, counting=False)
            dst = times(dst_role, dst_event, counting=False)
            per_hop[key] += [(k, slot[s], (dst[s] - src[s]) / 1e6) for s in due
                             if s in src and s in dst]
        for key, _, (role, event) in STACK_STAGES:
            seen = times(role, event)
            frames[key] += sum(1 for s in due if s in seen)
        for kind in MONET_REFUSALS:
            refusals[kind] += sum(1 for s in due if s in times('monet', kind))
        made = set(times('camera', 'due')) | set(times('camera', 'publish'))
        seen = set(times('monet', 'receive')) | set(times('serial_bridge', 'receive'))
        foreign += len(seen - made)
    rows = []
    for key, label, _, _ in STACK_HOPS:
        values = per_hop[key]
        if not values:
            rows.append({'key': key, 'name': label, 'samples': 0})
            continue
        p50, p99 = _percentiles([v for _, _, v in values])
        groups = {}
        for seg, win, v in values:
            groups.setdefault((seg, win), []).append(v)
        spread = [_percentiles(g) for g in groups.values()]
        by_segment = [[v for seg, _, v in values if seg == k] for k in range(len(segments))]
        rows.append({'key': key, 'name': label, 'p50_ms': p50, 'p99_ms': p99,
                     'p50_spread_ms': [min(s[0] for s in spread), max(s[0] for s in spread)],
                     'p99_spread_ms': [min(s[1] for s in spread), max(s[1] for s in spread)],
                     'mean_ms': float(np.mean([v for _, _, v in values])),
                     'max_ms': float(max(v for _, _, v in values)), 'samples': len(values),
                     'windows': len(spread),
                     'segment_p50_ms': [_percentiles(s)[0] if s else None
                                        for s in by_segment]})
    stages = [key for key, _, _ in STACK_STAGES]
    lost = {b: frames[a] - frames[b] for a, b in zip(stages, stages[1:])}
    return {'rows': rows, 'frames': frames, 'lost': lost, 'monet_refusals': refusals,
            'dropped': frames['published'] - frames['written'],
            'not_rendered': frames['due'] - frames['published'], 'foreign': foreign,
            'window_s': sum((t1 - t0) / 1e9 for _, t0, t1 in segments),
            'windows': windows_total, 'segments': len(segments)}


class _Stack:
    """The stack's node processes: each in its own process group, all stopped on exit."""

    def __init__(self, plans, env, folder):
        self.plans, self.env, self.folder = plans, env, folder
        self.names = tuple(plan.name for plan in plans)
        self.procs = {}
        self._logs = []

    def __enter__(self):
        try:
            for plan in self.plans:
                log = open(self.folder / f'{plan.name}.log', 'w', encoding='utf-8')
                self._logs.append(log)
                self.procs[plan.name] = subprocess.Popen(plan.command(), env=self.env,
                                                         stdout=log, stderr=subprocess.STDOUT,
                                                         start_new_session=True)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def ended(self):
        """Return (name, exit status) of a node that has ended, or None."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                return name, proc.returncode
        return None

    def tail(self, name, lines=8):
        """Return the last lines a node printed, indented."""
        try:
            text = (self.folder / f'{name}.log').read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join('    ' + line for line in text.splitlines()[-lines:])

    def stop(self, timeout_s=10.0):
        """SIGTERM every node (the bridge first: it disarms), then SIGKILL what is left."""
        for proc in reversed(list(self.procs.values())):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for proc in reversed(list(self.procs.values())):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=5.0)
        for log in self._logs:
            log.close()
        self._logs = []


def stack_environment(variant, config, domain_id=None):
    """Return the nodes' environment: loopback DDS, a domain id of this run, the variant's."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain_id is None:
        taken = os.environ.get('ROS_DOMAIN_ID')
        domain_id = random.SystemRandom().choice([d for d in range(10, 100)
                                                  if str(d) != taken])
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    for key, value in variant.env(config).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def _camera_frames(settings, folder, form=None):
    """Write STACK_FRAMES sim frames as PNG files for the camera node; return the folder.

    With a ``form`` other than the training camera, each pose is rendered at the form's size
    and field of view (the sim camera, principal point at the centre).
    """
    import cv2

    from monet_ros.sim.camera import Camera, CameraConfig
    from monet_ros.sim.realtime import RealtimeCar
    from monet_ros.sim.world import load_world
    world = load_world(settings.stack_world, seed=settings.seed)
    car = RealtimeCar(world, start_pose=world.spawn_pose('start'), seed=settings.seed)
    camera = None
    if form is not None and form.key != DEFAULT_FORM:
        camera = Camera(world, CameraConfig(width=form.width, height=form.height,
                                            hfov_deg=form.hfov_deg,
                                            horizon_row=form.height / 2))
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(STACK_FRAMES):
        for _ in range(4):
            car.step(0.2 * math.sin(k / 5.0), 0.3)
        pixels = car.render(car.pose) if camera is None else camera.render(car.pose)
        if not cv2.imwrite(str(folder / f'frame_{k:03d}.png'), pixels):
            raise OSError(f'cannot write {folder / f"frame_{k:03d}.png"}')
    return folder


def form_by_key(key):
    """Return the CameraForm of ``key`` (a KeyError names the known ones)."""
    for form in STACK_FORMS:
        if form.key == key:
            return form
    raise KeyError(f'camera form {key!r}: one of {", ".join(f.key for f in STACK_FORMS)}')


def plan_stack(variant, settings, folder, *, form=None):
    """Return (plans, traces, names) of one stack run of ``variant``, with nothing started.

    ``plans`` are the nodes' NodePlans in start order (the flight recorder last, with its
    snapshots in ``folder``/snapshots, when the variant has it); ``traces`` {role: trace file};
    ``names`` the plans' node names. The camera node's frames and the map files are written
    into ``folder``.
    """
    from monet_ros.bringup.specs import node_plans
    form = form_by_key(DEFAULT_FORM) if form is None else form
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if form.key != DEFAULT_FORM and settings.stack_camera != 'node':
        raise ValueError(f'camera form {form.key} needs --stack-camera node (the sim renders '
                         'the training camera only)')
    names = stack_node_names(settings.stack_nodes, settings.stack_camera)
    camera = 'camera' if settings.stack_camera == 'node' else 'sim'
    trace = {'camera': folder / f'{camera}.trace', 'monet': folder / 'monet.trace',
             'serial_bridge': folder / 'serial_bridge.trace'}
    # What `up sim` runs (bringup.specs.node_plans: config files, the sim's virtual Arduino on
    # its pty, the sim world as map files, pose at the spawn), with the bench's traces; the
    # camera node, when it plays the frames, is planned as the car runs it (robot mode).
    params = {
        'sim': {'world': settings.stack_world, 'seed': settings.seed,
                'publish_localization': 'pose' not in names},
        'monet': {'trace_file': str(trace['monet']), **form.monet},
        'serial_bridge': {'trace_file': str(trace['serial_bridge'])},
    }
    if camera == 'camera':
        params['sim']['publish_camera'] = False
        params['camera'] = {'source': str(_camera_frames(settings, folder / 'frames', form)),
                            'kind': 'folder', 'loop': True,
                            'rate_hz': settings.stack_rate_hz,
                            'trace_file': str(trace['camera']), **form.camera}
    else:
        params['sim'].update({'camera_rate_hz': settings.stack_rate_hz,
                              'trace_file': str(trace['camera'])})
    for node, values in variant.params().items():
        params[node].update(values)
    sim_params = {node: values for node, values in params.items() if node != 'camera'}
    plans = node_plans('sim', params=sim_params, nodes=names, map_dir=folder / 'maps')
    if camera == 'camera':
        plans[1:1] = node_plans('robot', params={'camera': params['camera']},
                                nodes=('camera',))
    if tuple(plan.name for plan in plans) != names:
        raise RuntimeError(f'bench: the stack description plans {[p.name for p in plans]} '
                           f'for {names}')
    if variant.flight_recorder:     # started last, as `up --flight-recorder`
        plans += node_plans('sim', params={FLIGHT_RECORDER_NODE: {
            'output_dir': str(folder / SNAPSHOT_FOLDER)}}, nodes=(), flight_recorder=True)
    return plans, trace, tuple(plan.name for plan in plans)


class _Probes:
    """The bench's own ROS participants beside a stack run, each a process of its own.

    The /diagnostics listener of ``up`` (nodes/stack_summary.py, through bringup.summary) keeps
    the flight recorder's newest status; the snapshot caller (nodes/snapshot_caller.py) asks the
    recorder's ~/snapshot when told to. Both run in every run of a section that has a flight
    recorder variant, the recorder on or off, so the two sides carry the same extra
    participants; only an 'on' run asks for a snapshot.
    """

    def __init__(self, env, folder, timeout_s):
        from monet_ros.bringup.summary import start_summary
        self.timeout_s = timeout_s
        self.replies = []
        self._log = open(folder / 'snapshot_caller.log', 'w', encoding='utf-8')
        self.listener = start_summary(env, None, [FLIGHT_RECORDER_NODE])
        self.caller = subprocess.Popen(
            [sys.executable, '-m', 'monet_ros.nodes.snapshot_caller',
             f'/{FLIGHT_RECORDER_NODE}/snapshot', f'{timeout_s:g}'],
            env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, text=True,
            start_new_session=True)
        self._lines = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.caller.stdout:
            try:
                self._lines.put(json.loads(line))
            except ValueError:
                continue

    def ask(self, what):
        """Send ``what`` ('wait': find the service; 'call': a snapshot) and return the reply.

        The reply is {'t_ns', 'reply_ns', 'service', 'success', 'message'} (None: no answer
        within the timeout, or the caller has ended).
        """
        try:
            self.caller.stdin.write(what + '\n')
            self.caller.stdin.flush()
        except (OSError, ValueError):
            return None
        try:
            reply = self._lines.get(timeout=2 * self.timeout_s + 5.0)
        except queue.Empty:
            return None
        reply['asked'] = what
        self.replies.append(reply)
        return reply

    def diagnostics(self):
        """Stop the listener; return the recorder's newest status values (numbers), or {}."""
        from monet_ros.bringup.summary import stop_summary
        found, _ = stop_summary(self.listener)
        values = ((found or {}).get(FLIGHT_RECORDER_NODE) or {}).get('values', {})
        return {key: _number(value) for key, value in values.items()}

    def stop(self):
        """End both processes: the caller at the end of its input, the listener by SIGTERM."""
        from monet_ros.bringup.summary import stop_summary
        if self.listener.poll() is None:
            stop_summary(self.listener)
        try:
            self.caller.stdin.close()
            self.caller.wait(timeout=5.0)
        except (OSError, subprocess.TimeoutExpired):
            try:
                os.killpg(self.caller.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.caller.wait(timeout=5.0)
        self._log.close()

    def tail(self):
        """Return the caller's last stderr lines."""
        text = pathlib.Path(self._log.name).read_text(encoding='utf-8', errors='replace')
        return '\n'.join('    ' + line for line in text.splitlines()[-8:])


def _number(text):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return text
    return int(value) if value.is_integer() else value


def _finished_snapshots(folder):
    """Return the names of the snapshot directories in ``folder`` whose metadata.yaml is there.

    BagWriter writes metadata.yaml last (docs/flight_recorder.md), so these are written.
    """
    try:
        return {p.name for p in pathlib.Path(folder).iterdir() if (p / 'metadata.yaml').is_file()}
    except OSError:
        return set()


def recorder_figures(folder, diagnostics, replies, seen_s, wall_s):
    """Return what the flight recorder did in one run: its status, the snapshots on disk.

    ``diagnostics``: its newest /diagnostics values; ``replies``: the snapshot caller's replies
    (times made relative to the window); ``seen_s``: {snapshot name: seconds into the window
    when the bench first saw it written}; ``wall_s``: the window's length. A snapshot counts
    as written inside the window when it was seen there.
    """
    from monet_ros.bags.snapshots import list_snapshots
    snapshots = []
    for info in list_snapshots(folder) if pathlib.Path(folder).is_dir() else ():
        seen = seen_s.get(info.path.name)
        snapshots.append({'name': info.path.name, 'triggers': list(info.triggers),
                          'duration_s': info.duration_s, 'messages': info.messages,
                          'bytes': info.size_bytes, 'problem': info.problem,
                          'written_by_s': seen,
                          'written_in_window': seen is not None and seen <= wall_s})
    return {'diagnostics': diagnostics, 'snapshot_calls': replies, 'snapshots': snapshots,
            'manual_written_in_window': any(
                'manual' in s['triggers'] and s['written_in_window'] for s in snapshots)}


def run_stack(variant, settings, folder, *, log=None, form=None, probes=None):
    """Run the stack once in ``variant`` for ``settings.stack_duration`` s; return the segment.

    The nodes start with their traces in ``folder``; the window opens ``stack_settle_s`` after
    the first command reached the serial port and lasts the duration; the nodes get
    ``stack_grace_s`` more for the window's last frames, then all are stopped (also on failure).
    ``probes`` (default: whether the variant runs the flight recorder) starts ``_Probes``
    beside the nodes; with the recorder on, its ~/snapshot is called ``SNAPSHOT_AT`` of the way
    into the window, so a snapshot is written while the window is measured.
    Returns {'traces', 't0_ns', 't1_ns', 'cpu_s', 'wall_s', 'busy', 'loadavg', 'domain_id',
    'nodes', 'probes', 'scheduling'} (and 'flight_recorder': ``recorder_figures``, with the
    recorder on), the input of ``variant_figures``.
    """
    log = log or (lambda text: None)
    form = form_by_key(DEFAULT_FORM) if form is None else form
    folder = pathlib.Path(folder)
    config = bringup.config_dir()
    plans, trace, names = plan_stack(variant, settings, folder, form=form)
    probes = variant.flight_recorder if probes is None else probes
    snapshots = folder / SNAPSHOT_FOLDER
    env = stack_environment(variant, config, settings.stack_domain_id)
    if variant.dds == 'auto':
        from monet_ros.bringup.transport import large_frame_transport
        extra, note = large_frame_transport(form.frame_bytes, config, env)
        env.update(extra)
        if note:
            log(f'bench: {note}')
    log(f'bench: stack {variant.key}, {form.key}: {", ".join(names)} on ROS_DOMAIN_ID='
        f'{env["ROS_DOMAIN_ID"]}')
    seen = {}
    probe = None
    try:
        with _Stack(plans, env, folder) as stack:
            probe = _Probes(env, folder, SNAPSHOT_TIMEOUT_S) if probes else None

            def check(when):
                ended = stack.ended()
                if ended is not None:
                    raise RuntimeError(f'stack {variant.key}: node {ended[0]} exited with '
                                       f'status {ended[1]} {when}:\n' + stack.tail(ended[0]))

            deadline = time.monotonic() + settings.stack_start_timeout_s
            while not read_trace(trace['serial_bridge']).get('write'):
                check('before the first command was written')
                if time.monotonic() > deadline:
                    raise RuntimeError(
                        f'stack {variant.key}: no command reached the serial port within '
                        f'{settings.stack_start_timeout_s:g} s; the nodes said:\n'
                        + '\n'.join(f'  {n}:\n{stack.tail(n, 4)}' for n in names))
                time.sleep(0.2)
            if probe is not None and variant.flight_recorder:
                found = probe.ask('wait')      # the service found before the window opens
                if not (found and found['service']):
                    raise RuntimeError(f'stack {variant.key}: no /{FLIGHT_RECORDER_NODE}/'
                                       f'snapshot service in {SNAPSHOT_TIMEOUT_S:g} s:\n'
                                       + probe.tail())
            time.sleep(settings.stack_settle_s)
            pids = {name: proc.pid for name, proc in stack.procs.items()}
            # What each node runs on, as the kernel has it (a refused realtime_priority shows)
            scheduling = {name: realtime.summary(pid) for name, pid in pids.items()}
            cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
            busy0, load0 = machine_busy(), os.getloadavg()
            t0 = time.monotonic_ns()
            end = time.monotonic() + settings.stack_duration
            call_at = time.monotonic() + SNAPSHOT_AT * settings.stack_duration
            called = probe is None or not variant.flight_recorder
            while time.monotonic() < end:
                check('during the measurement')
                if not called and time.monotonic() >= call_at:
                    called = True
                    probe.ask('call')
                if variant.flight_recorder:
                    for name in _finished_snapshots(snapshots) - set(seen):
                        seen[name] = (time.monotonic_ns() - t0) / 1e9
                wake = min(end, call_at) if not called else end
                time.sleep(min(0.5, max(0.0, wake - time.monotonic())))
            t1 = time.monotonic_ns()
            cpu1 = {name: cpu_seconds(pid) for name, pid in pids.items()}
            busy1, load1 = machine_busy(), os.getloadavg()
            time.sleep(settings.stack_grace_s)
            check('after the measurement')
            diagnostics = probe.diagnostics() if probe is not None else {}
    finally:
        if probe is not None:
            probe.stop()
    cpu = {name: (cpu1[name] - cpu0[name]) if None not in (cpu0[name], cpu1[name]) else None
           for name in names}
    busy = ([busy1[0] - busy0[0], busy1[1] - busy0[1]]
            if busy0 is not None and busy1 is not None else None)
    out = {'traces': {role: read_trace(path) for role, path in trace.items()},
           't0_ns': t0, 't1_ns': t1, 'cpu_s': cpu, 'wall_s': (t1 - t0) / 1e9, 'busy': busy,
           'loadavg': [list(load0), list(load1)], 'domain_id': int(env['ROS_DOMAIN_ID']),
           'nodes': list(names), 'probes': bool(probes), 'scheduling': scheduling}
    if variant.flight_recorder:
        replies = [dict(r, at_s=(r['t_ns'] - t0) / 1e9, reply_ms=r['reply_ns'] / 1e6)
                   for r in (probe.replies if probe is not None else ())]
        for r in replies:
            del r['t_ns'], r['reply_ns']
        out['flight_recorder'] = recorder_figures(snapshots, diagnostics, replies, seen,
                                                  out['wall_s'])
    return out


def variant_figures(variant, runs, config=None):
    """Return the JSON-safe figures of one variant from its ``run_stack`` results."""
    figures = stack_figures([(r['traces'], r['t0_ns'], r['t1_ns']) for r in runs])
    wall = sum(r['wall_s'] for r in runs)
    names = runs[0]['nodes']
    cpu = {}
    for name in names:
        values = [r['cpu_s'].get(name) for r in runs]
        cpu[name] = None if None in values else sum(values) / wall
    busy = [r['busy'] for r in runs]
    machine = None
    if None not in busy and sum(b[1] for b in busy) > 0:
        machine = sum(b[0] for b in busy) / sum(b[1] for b in busy) * (os.cpu_count() or 1)
    figures.update({
        'key': variant.key, 'label': variant.label, 'nodes': list(names),
        'params': variant.params(), 'env': variant.env(config or bringup.config_dir()),
        'domain_ids': [r['domain_id'] for r in runs],
        'cpu_cores': cpu,      # CPU seconds per second: 1.0 is one core busy all the time
        'machine_busy_cores': machine, 'loadavg': [runs[0]['loadavg'][0],
                                                   runs[-1]['loadavg'][1]],
        'probes': any(r.get('probes') for r in runs),
        # {node: {policy: threads}} per run, read from the kernel once the window opened
        'scheduling': [r.get('scheduling') for r in runs],
    })
    if variant.flight_recorder:
        figures['flight_recorder'] = [r.get('flight_recorder') for r in runs]
    return figures


def _image_copy_rows(settings):
    """Time the monet node's frame read (a validated copy) against a view of the same bytes."""
    from monet_ros.bags import messages as bagmsg
    from monet_ros.training.cli_export import sim_frames
    frames = [f for f, _ in sim_frames(4, worlds=('heldout',), seed=settings.seed)]
    msgs = [bagmsg.numpy_to_image(f, stamp_ns=k, frame_id='camera') for k, f in enumerate(frames)]

    def view(i):
        msg = msgs[i % len(msgs)]
        # The zero-copy read: the same bytes as (H, step) rows, no copy.
        return np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, :msg.width]

    runs = interleaved({
        'copy': lambda i: bagmsg.image_to_numpy(msgs[i % len(msgs)], encoding='mono8',
                                                height=480, width=640),
        'view': view}, settings)
    return [row('image_copy', 'frame read: image_to_numpy, validated copy (as now)',
                runs['copy']),
            row('image_view', 'frame read: a view of msg.data (zero-copy)', runs['view'],
                ratios={'image_copy': ratio(runs['copy'], runs['view'])})]


def _model_timer(settings):
    """Return a function that times the shipped ONNX fp32 model's p50 per frame, now."""
    from monet_ros import reference
    from monet_ros.model.inference import Policy
    from monet_ros.training.cli_export import sim_frames
    policy = Policy.load(reference.verify(['monet_ref.onnx'])['monet_ref.onnx'],
                         num_threads=settings.threads)
    prepared = [policy.prepare(f, m) for f, m in sim_frames(4, worlds=('heldout',),
                                                            seed=settings.seed)]

    def p50_ms():
        runs = interleaved({'fp32': lambda i: policy.run_prepared(
            *prepared[i % len(prepared)])}, settings)
        return summarise(runs['fp32'])['p50_ms']
    return p50_ms


def _end_to_end(figures):
    return next(r for r in figures['rows'] if r['key'] == 'end_to_end')


def _baseline_ratio(base, figures):
    """Baseline end-to-end p50 / this variant's: pooled, and its spread over the repeats.

    Each repeat runs every variant once, back to back, so a repeat's pair shares the load of
    its minutes; with one repeat the spread is that of the window p50s instead.
    """
    b, r = _end_to_end(base), _end_to_end(figures)
    if not (b.get('samples') and r.get('samples')):
        return None
    pairs = [x / y for x, y in zip(b['segment_p50_ms'], r['segment_p50_ms'])
             if x is not None and y]
    if len(pairs) > 1:
        spread = [min(pairs), max(pairs)]
    else:
        spread = [b['p50_spread_ms'][0] / r['p50_spread_ms'][1],
                  b['p50_spread_ms'][1] / r['p50_spread_ms'][0]]
    return {'median': b['p50_ms'] / r['p50_ms'], 'spread': spread}


def run_key(variant_key, form_key):
    """Return the key of a (variant, camera form) run: the variant's for the training camera."""
    return variant_key if form_key == DEFAULT_FORM else f'{variant_key}.{form_key}'


def stack_section(settings, *, log=None):
    """Run the stack over DDS in each variant and camera form: hop latencies, drops, CPU.

    Each run's target (issues 11 and 24: end-to-end p99 <= model p50 + 5 ms, no drop) takes the
    model p50 timed in this process right before and right after that run (their mean), so a
    load that changes over the section moves both sides alike.
    """
    known = {v.key: v for v in STACK_VARIANTS}
    variants = [known[k] for k in (list(settings.stack_variants) or list(known))]
    forms = [form_by_key(k) for k in (list(settings.stack_forms) or [DEFAULT_FORM])]
    policy_timer = _model_timer(settings)
    model_p50 = policy_timer()
    target_ms = model_p50 + STACK_TARGET_MARGIN_MS
    pairs = [(v, f) for f in forms for v in variants]
    # With the recorder in the section every run carries its probes, the recorder on or off.
    probes = any(v.flight_recorder for v in variants)
    runs = {run_key(v.key, f.key): [] for v, f in pairs}
    around = {key: [] for key in runs}     # the model p50 before and after each run
    with tempfile.TemporaryDirectory(prefix='monet_bench_stack_') as tmp:
        before = model_p50
        for k in range(settings.stack_repeats):
            # The order rotates per repeat: no variant always runs first, or last.
            shift = k % len(pairs)
            for variant, form in pairs[shift:] + pairs[:shift]:
                key = run_key(variant.key, form.key)
                runs[key].append(run_stack(
                    variant, settings, pathlib.Path(tmp) / f'{key}_{k}', log=log, form=form,
                    probes=probes))
                after = policy_timer()
                around[key].append([before, after])
                before = after
    results = {}
    for variant, form in pairs:
        key = run_key(variant.key, form.key)
        results[key] = variant_figures(variant, runs[key])
        results[key].update({'variant': variant.key, 'form': form.key, 'form_label': form.label,
                             'model_p50_ms_around': around[key]})
    rows = []
    for key, figures in results.items():
        base = results.get(run_key('baseline', figures['form']))
        run_model = float(np.mean(figures['model_p50_ms_around']))
        run_target = run_model + STACK_TARGET_MARGIN_MS
        for r in figures['rows']:
            if r['key'] == 'render' and not r.get('samples'):
                continue    # the camera node renders nothing
            entry = dict(r, key=f'{key}.{r["key"]}', name=f'{key}: {r["name"]}')
            if r['key'] == 'end_to_end':
                entry['target_ms'] = run_target
                if base is not None and base is not figures:
                    found = _baseline_ratio(base, figures)
                    if found is not None:
                        entry['ratios'] = {'baseline': found}
                off = recorder_off(known[figures['variant']])
                off_figures = results.get(run_key(off.key, figures['form'])) if off else None
                if off_figures is not None:
                    # The recorder's 'on' run against its 'off' run: off p50 / on p50.
                    found = _baseline_ratio(off_figures, figures)
                    if found is not None:
                        entry.setdefault('ratios', {})[off.key] = found
            rows.append(entry)
        e2e = _end_to_end(figures)
        figures['target'] = {
            'model_p50_ms': run_model, 'p99_ms_max': run_target, 'p99_ms': e2e.get('p99_ms'),
            'p50_ms': e2e.get('p50_ms'),
            'latency_met': bool(e2e.get('samples') and e2e['p99_ms'] <= run_target),
            'no_drop_met': figures['dropped'] == 0 and figures['frames']['published'] > 0}
    paired = flight_recorder_pairs(results, known)
    if paired:
        # The CPU table's columns are the first variant's: the recorder's column everywhere,
        # None where it did not run.
        for figures in results.values():
            figures['cpu_cores'].setdefault(FLIGHT_RECORDER_NODE, None)
    rows += _image_copy_rows(settings)
    names = stack_node_names(settings.stack_nodes, settings.stack_camera)
    camera = ('camera node playing sim frames' if settings.stack_camera == 'node'
              else 'sim camera')
    return {
        'title': f'stack over DDS on loopback: {camera} at {settings.stack_rate_hz:g} Hz, '
                 f'{settings.stack_repeats} x {settings.stack_duration:g} s per variant and '
                 f'camera form ({", ".join(names)}; forms {", ".join(f.key for f in forms)})',
        'rows': rows, 'variants': results, 'model_p50_ms': model_p50,
        'verdicts': verdicts(results) + [pair_line(pair) for pair in paired],
        'flight_recorder_ab': paired,
        'target': {'p99_ms_max': target_ms, 'rule': 'end-to-end p99 <= model p50 (ONNX fp32, '
                   f'timed here before and after each run) + {STACK_TARGET_MARGIN_MS:g} ms, '
                   'and no published frame dropped'},
    }


def recorder_off(variant):
    """Return the variant that is ``variant`` with the flight recorder off, or None.

    None too for a variant without the recorder. The pair differ only in the recorder: every
    lever, the transport and so the nodes' parameters are the same.
    """
    if not variant.flight_recorder:
        return None
    want = dataclasses.replace(variant, flight_recorder=False)
    for other in STACK_VARIANTS:
        if dataclasses.replace(other, key=want.key, label=want.label) == want:
            return other
    return None


PAIR_HOPS = ('end_to_end', 'camera_to_monet', 'monet_to_command', 'command_to_serial',
             'monet_infer')


def flight_recorder_pairs(results, known=None):
    """Pair each run with the flight recorder on with its run with the recorder off.

    ``results`` {run key: figures with 'variant' and 'form'} (as in ``stack_section``). One entry
    per pair, off first: per hop of ``PAIR_HOPS`` p50 and p99 off and on and their difference
    (on - off, ms), the per-repeat p50s end to end, the frames dropped by the stack, the CPU of
    the stack's processes (the recorder's apart) and the recorder's own figures per 'on' run.
    """
    known = known or {v.key: v for v in STACK_VARIANTS}
    out = []
    for key, on in results.items():
        off_variant = recorder_off(known[on['variant']])
        off = results.get(run_key(off_variant.key, on['form'])) if off_variant else None
        if off is None:
            continue
        hops = {}
        for hop in PAIR_HOPS:
            a, b = _row(off, hop), _row(on, hop)
            if not (a.get('samples') and b.get('samples')):
                continue
            hops[hop] = {'off': [a['p50_ms'], a['p99_ms']], 'on': [b['p50_ms'], b['p99_ms']],
                         'diff_ms': [b['p50_ms'] - a['p50_ms'], b['p99_ms'] - a['p99_ms']],
                         'max_ms': [a['max_ms'], b['max_ms']]}

        def stack_cpu(fig):
            values = [c for n, c in fig['cpu_cores'].items() if n != FLIGHT_RECORDER_NODE]
            return None if None in values else sum(values)
        e2e_off, e2e_on = _row(off, 'end_to_end'), _row(on, 'end_to_end')
        out.append({
            'form': on['form'], 'off': run_key(off_variant.key, on['form']), 'on': key,
            'hops': hops,
            'segment_p50_ms': {'off': e2e_off.get('segment_p50_ms'),
                               'on': e2e_on.get('segment_p50_ms')},
            'dropped': {'off': off['dropped'], 'on': on['dropped']},
            'published': {'off': off['frames']['published'], 'on': on['frames']['published']},
            'monet_refusals': {'off': off['monet_refusals'], 'on': on['monet_refusals']},
            'stack_cpu_cores': {'off': stack_cpu(off), 'on': stack_cpu(on)},
            'recorder_cpu_cores': on['cpu_cores'].get(FLIGHT_RECORDER_NODE),
            'machine_busy_cores': {'off': off['machine_busy_cores'],
                                   'on': on['machine_busy_cores']},
            'loadavg': {'off': off['loadavg'], 'on': on['loadavg']},
            'recorder': on.get('flight_recorder') or [],
        })
    return out


def _row(figures, key):
    return next((r for r in figures['rows'] if r['key'] == key), {'samples': 0})


def pair_line(pair):
    """One line on a recorder pair: end to end and monet's hop off -> on, drops, the recorder."""
    def hop(key, label):
        h = pair['hops'].get(key)
        if h is None:
            return f'{label} no samples'
        return (f'{label} p50 {h["off"][0]:.2f} -> {h["on"][0]:.2f} ({h["diff_ms"][0]:+.2f}), '
                f'p99 {h["off"][1]:.2f} -> {h["on"][1]:.2f} ({h["diff_ms"][1]:+.2f}) ms')
    recorded = []
    for k, run in enumerate(pair['recorder'], 1):
        if not run:
            continue
        d = run['diagnostics']
        calls = ', '.join(f'{c["asked"]} at {c["at_s"]:.1f} s '
                          f'{"ok" if c["success"] else "FAILED"} in {c["reply_ms"]:.1f} ms'
                          for c in run['snapshot_calls'] if c['asked'] == 'call') or 'none'
        written = ', '.join(f'{"+".join(s["triggers"])} {s["messages"]} msgs '
                            f'{s["bytes"] / 2**20:.0f} MiB '
                            + (f'written by {s["written_by_s"]:.1f} s' if s['written_in_window']
                               else 'written after the window')
                            for s in run['snapshots']) or 'none'
        recorded.append(f'run {k}: buffered {d.get("buffered_messages", "?")} msgs / '
                        f'{_mib(d.get("buffered_bytes"))} MiB, received {d.get("received", "?")}, '
                        f'snapshots {d.get("snapshots", "?")}, dropped {d.get("dropped", "?")}; '
                        f'snapshot calls: {calls}; on disk: {written}')
    return (f'flight recorder {pair["off"]} -> {pair["on"]}: '
            + '; '.join([hop('end_to_end', 'end to end'), hop('monet_to_command', 'monet hop')])
            + f'; dropped {pair["dropped"]["off"]} -> {pair["dropped"]["on"]} of '
              f'{pair["published"]["off"]} / {pair["published"]["on"]}; recorder '
            + (f'{pair["recorder_cpu_cores"]:.2f} cores; '
               if pair['recorder_cpu_cores'] is not None else '? cores; ')
            + ('; '.join(recorded) or 'no recorder figures'))


def _mib(value):
    return f'{value / 2**20:.1f}' if isinstance(value, (int, float)) else '?'


def verdicts(results):
    """One line per run: form, variant, frames, drops, end to end, model p50, the verdict."""
    lines = []
    for key, fig in results.items():
        t, f = fig['target'], fig['frames']
        hops = {r['key']: r for r in fig['rows'] if r.get('samples')}
        hop_text = ', '.join(f'{k} {hops[k]["p50_ms"]:.2f}/{hops[k]["p99_ms"]:.2f}'
                             for k in ('camera_to_monet', 'monet_to_command',
                                       'command_to_serial') if k in hops)
        e2e = ('no samples' if t['p99_ms'] is None
               else f'e2e p50/p99 {t["p50_ms"]:.2f}/{t["p99_ms"]:.2f} ms')
        met = t['latency_met'] and t['no_drop_met']
        lines.append(
            f'{key}: due {f["due"]}, published {f["published"]}, written {f["written"]}, '
            f'dropped {fig["dropped"]}; {hop_text}; {e2e} against model p50 '
            f'{t["model_p50_ms"]:.2f} + {STACK_TARGET_MARGIN_MS:g} = {t["p99_ms_max"]:.2f} ms: '
            f'{"MET" if met else "NOT MET"}')
    return lines

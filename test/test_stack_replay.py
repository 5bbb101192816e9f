"""Whole-stack replay, run as a user runs it: ``monet-ros up replay BAG``, default parameters.

Three kinds of bag of one simulated drive go through replay, pose, topology_map, monet and
interpreter as real processes on the shipped reference model and decoder, and each gets a
decision for at least 95% of its camera frames once the stack is up (after its first decision,
which must come within 5 s of the bag's start):
- a ``monet-ros collect`` bag (sim time from 0, no /route/goal, and a /rc/command that must not
  be replayed);
- the bag the ``record`` node writes on the car (wall-clock stamps five hours old, camera, scan
  and pose only: no /topology_map, no /route/goal);
- a bag of camera + scan laid out as ROS's C++ recorder writes MCAP (test/rosbag2_files.py:
  zstd chunks, channels written before their first message, a summary-only topic, /rosout and a
  service-event topic beside the sensors), stamped three hours ago.
The drives are in world env1 with its boxes of seed 0. The collect bag names that world in its
collect.yaml, so `up replay` exports it for pose and topology_map by itself; the car's bags name
none, so they are given env1's map files as a user gives the car's: written by `monet-ros
export-map env1`, passed as --param pose.map_file and topology_map.graph_file (and, for the bag
without a recorded pose, the start pose).
"""
import math
import pathlib
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, NodeProcess, Probe
import rosbag2_files as r2
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros.bags import messages as bagmsg
from monet_ros.bags.reader import open_bag
from monet_ros.bags.writer import BagWriter
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim import collect as col

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

SECONDS = 20.0
DECIDE_RATE = 0.5     # replay rate of test_up_replay_decides_nearly_every_frame
CAMERA, SCAN, POSE = '/camera/image_raw', '/scan', '/localization/pose'
PROB, ENT, LABEL, CMD = ('/monet/decision/probabilities', '/monet/decision/entropy',
                         '/monet/decision/label', '/monet/command')
CLASSES = ('ST', 'LT', 'RT', 'CA')
HOUR_NS = 3600 * 10**9
# A wall-clock origin in the past: the car's bags are replayed hours after they were recorded.
WALL_NS = (time.time_ns() // 10**9) * 10**9
DEEP_RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
DEEP_BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


def _collect(path, seed):
    """20 s of expert driving in env1 (boxes of seed 0; collect.yaml names them)."""
    cfg = col.load_collect_config(overrides={'minutes': SECONDS / 60.0, 'fsync': False,
                                             'seed': seed, 'world_seed': 0})
    col.collect(cfg, path)
    return path


def _restamped(msg, stamp_ns):
    """The raw CDR of ``msg`` (a BagMessage) with its header stamp set to ``stamp_ns``."""
    decoded = msg.decode()
    decoded.header.stamp = bagmsg.ns_to_time(stamp_ns)
    return bagmsg.serialize(decoded, msg.msgtype)


def _receive_delays(n, seed):
    """Receive latency of each message, 1-4 ms, as a recorder sees it."""
    return np.random.default_rng(seed).integers(1_000_000, 4_000_000, n)


def _car_bag(source, path):
    """The record node's bag on the car: wall-clock stamps 5 h old, camera, scan and pose."""
    shift = WALL_NS - 5 * HOUR_NS
    with open_bag(source) as bag:
        msgs = list(bag.messages([CAMERA, SCAN, POSE]))
    delays = _receive_delays(len(msgs), 1)
    received = sorted(((m.stamp_ns + shift + int(d), k) for k, (m, d) in
                       enumerate(zip(msgs, delays))))
    with BagWriter(path) as writer:
        for name, msgtype in ((CAMERA, bagmsg.IMAGE), (SCAN, bagmsg.LASER_SCAN),
                              (POSE, bagmsg.POSE_STAMPED)):
            writer.add_topic(name, msgtype, 'sensor')
        for t, k in received:
            m = msgs[k]
            writer.write(m.topic, t, _restamped(m, m.stamp_ns + shift))
    return path


def _cpp_recorder_bag(source, path):
    """``ros2 bag record -a`` on the car: camera + scan and the usual extras, 3 h old."""
    shift = WALL_NS - 3 * HOUR_NS
    with open_bag(source) as bag:
        msgs = list(bag.messages([CAMERA, SCAN]))
    delays = _receive_delays(len(msgs), 2)
    sensor = r2.sensor_qos()
    topics = [r2.Topic(CAMERA, bagmsg.IMAGE, [sensor]),
              r2.Topic(SCAN, bagmsg.LASER_SCAN, [sensor]),
              r2.Topic('/rosout', 'rcl_interfaces/msg/Log', [r2.reliable_qos()]),
              r2.Topic('/pose/set_parameters/_service_event',
                       'rcl_interfaces/srv/SetParameters_Event', [r2.reliable_qos()]),
              # Registered, never published: it exists only in the MCAP summary.
              r2.Topic('/route/goal', bagmsg.POSE_STAMPED, [r2.latched_qos()])]
    received = sorted(((m.stamp_ns + shift + int(d), k) for k, (m, d) in
                       enumerate(zip(msgs, delays))))
    log = bagmsg.typestore().types['rcl_interfaces/msg/Log']
    rosout = bagmsg.serialize(log(stamp=bagmsg.ns_to_time(shift), level=20, name='camera',
                                  msg='streaming', file='', function='', line=0),
                              'rcl_interfaces/msg/Log')
    records = [('/rosout', shift, rosout)]
    records += [(msgs[k].topic, t, _restamped(msgs[k], msgs[k].stamp_ns + shift))
                for t, k in received]
    r2.write_mcap_bag(path, topics, records)
    return path


class _Drives:
    """The bags of the test, each made on first use, with its camera header stamps."""

    def __init__(self, root):
        self.root = root
        self._made = {}

    def _source(self, name, seed):
        path = self.root / name
        return path if path.exists() else _collect(path, seed)

    def __getitem__(self, kind):
        if kind not in self._made:
            # Seed 3 starts at the 'west' spawn (the bag's first pose seeds localisation);
            # seed 15 at 'start', where pose begins when the bag holds no pose.
            if kind == 'collect':
                path = self._source('collect', 3)
            elif kind == 'car':
                path = _car_bag(self._source('car_drive', 15), self.root / 'car')
            else:
                path = _cpp_recorder_bag(self._source('car_drive', 15), self.root / 'cpp')
            with open_bag(path) as bag:
                frames = [bagmsg.time_to_ns(m.decode().header.stamp)
                          for m in bag.messages([CAMERA])]
                poses = {}
                if POSE in bag.topics:
                    for m in bag.messages([POSE]):
                        pose = bagmsg.msg_to_pose(m.decode())
                        poses[pose[3]] = pose
            self._made[kind] = {'bag': path, 'frames': frames, 'poses': poses}
        return self._made[kind]


@pytest.fixture(scope='module')
def drives(tmp_path_factory):
    """Bags of one simulated drive, by kind: 'collect', 'car', 'cpp'."""
    return _Drives(tmp_path_factory.mktemp('stack_replay'))


@pytest.fixture(scope='module')
def car_maps(tmp_path_factory):
    """--param arguments for env1's map files (boxes of seed 0), from `monet-ros export-map`."""
    out = tmp_path_factory.mktemp('maps')
    subprocess.run([*_monet_ros(), 'export-map', 'env1', '--out', str(out)], check=True)
    return ['--param', f'pose.map_file={out / "env1.yaml"}',
            '--param', f'topology_map.graph_file={out / "env1_graph.geojson"}']


def _start_params():
    """The cpp bag holds no pose: pose starts at env1's 'start' spawn, where its drive starts."""
    from monet_ros.sim.world import load_world
    x, y, yaw = (float(v) for v in load_world('env1').spawn_pose('start'))
    return ['--param', 'pose.use_initial_pose=true', '--param', f'pose.initial_x={x}',
            '--param', f'pose.initial_y={y}', '--param', f'pose.initial_yaw={yaw}']


def _monet_ros():
    """The installed ``monet-ros`` command beside this interpreter (as the README runs it)."""
    exe = pathlib.Path(sys.executable).parent / 'monet-ros'
    return [str(exe)] if exe.exists() else [sys.executable, '-c',
                                            'import sys; from monet_ros.cli import main; '
                                            'sys.exit(main())']


@pytest.mark.parametrize('kind', ['collect', 'car', 'cpp'])
def test_up_replay_decides_nearly_every_frame(drives, car_maps, kind):
    """``monet-ros up replay BAG``: >= 95% of frames after the first decision get all outputs."""
    d = drives[kind]
    extra = {'collect': [], 'car': car_maps, 'cpp': car_maps + _start_params()}[kind]
    # At half the recorded pace: the stack must keep up with the replay, and a CI machine
    # starved for seconds (the collect bag's pose and maps stopped 14.6 s into one such run,
    # 65 frames undecided) gets twice the CPU per frame it would have at rate 1.
    extra = [*extra, '--param', f'replay.rate={DECIDE_RATE}']
    with Probe(f'replay_probe_{kind}') as probe:
        for msg_type, topic in ((Float32MultiArray, PROB), (Float32, ENT), (String, LABEL),
                                (TwistStamped, CMD)):
            probe.subscribe(msg_type, topic, DEEP_RELIABLE)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        probe.subscribe(PoseStamped, POSE, DEEP_BEST_EFFORT)
        with NodeProcess('up', cmd=[*_monet_ros(), 'up', 'replay', str(d['bag']),
                                    *extra]) as up:
            code = up.wait(SECONDS / DECIDE_RATE + 180.0)
        text = up.output
        # The stack's last outputs were sent before the supervisor stopped it; let them land.
        probe.wait_for(lambda: len(probe.messages(LABEL)) >= len(probe.messages(CMD)), 5.0)
    assert code == 0, text[-4000:]
    assert 'serial_bridge' not in text
    frames = d['frames']
    n = len(frames)
    assert n == round(SECONDS * 12)
    probs, ents, labels, cmds = (probe.messages(t) for t in (PROB, ENT, LABEL, CMD))
    cmd_stamps = [conv.stamp_to_ns(m.header.stamp) for m in cmds]
    missed = sorted(set(frames) - set(cmd_stamps))
    print(f'{kind}: {n} frames, {len(probs)} probabilities, {len(ents)} entropies, '
          f'{len(labels)} labels, {len(cmds)} commands; monet {_status(probe, "monet")}; '
          f'missed frames at {[frames.index(s) for s in missed]}')
    # The stack decides nearly every frame once it is up. Before pose's first localisation
    # there is no topology map (monet counts no_map); on a loaded host that start-up takes
    # longer, so the frames before the first decision are excused, up to 5 s of them.
    first = min((frames.index(s) for s in cmd_stamps if s in frames), default=n)
    assert first <= 5 * 12, (first, text[-4000:])
    # What pose and topology_map said (the map's upstream) with the tail, should it fail.
    upstream = '\n'.join(ln for ln in text.splitlines()
                         if ln.startswith(('[pose', '[topology_map')))[-3000:]
    for got in (probs, ents, labels, cmds):
        assert 0.95 * (n - first) <= len(got) <= n, (len(got), n, first, upstream,
                                                     text[-3000:])
    # Commands carry the stamp of the frame they were computed from, each at most once.
    assert set(cmd_stamps) <= set(frames) and len(set(cmd_stamps)) == len(cmd_stamps)
    for m in cmds:
        assert conv.command_is_valid(*conv.msg_to_command(m)[:2])
    for m in probs:
        values, names = conv.float_array_values(m)
        assert names == list(CLASSES)
        assert np.all(np.isfinite(values)) and abs(float(np.sum(values)) - 1.0) < 1e-4
    assert all(0.0 <= m.data <= math.log(len(CLASSES)) + 1e-6 for m in ents)
    assert {m.data for m in labels} <= set(CLASSES)
    if kind == 'collect':
        assert 'on the recorded world env1 seed 0' in text, text[-4000:]
        # The stack localised itself from the scans: its poses match the recorded ones.
        truth = d['poses']
        errors = [math.hypot(x - truth[s][0], y - truth[s][1]) for x, y, _, s in
                  (conv.msg_to_pose(m) for m in probe.messages(POSE)) if s in truth]
        print(f'stack poses vs recorded: median {np.median(errors):.3f} m, max '
              f'{max(errors):.3f} m over {len(errors)} poses')
        assert len(errors) >= 0.8 * len(truth)
        assert float(np.median(errors)) < 0.05 and max(errors) < 0.3
        assert '/rc/command' not in text.split('replaying', 1)[1].split('\n', 1)[0]
    if kind == 'cpp':
        # The extras of `ros2 bag record -a` are not the stack's inputs: they are not played.
        assert '_service_event' not in text.split('replaying', 1)[1].split('\n', 1)[0]


@pytest.fixture(scope='module')
def looped_in_car1(drives):
    """One run of ``up replay BAG --namespace car1 --param replay.loop=true`` (two passes).

    The namespace test and the loop test read this one run (a stack run is about 20 s of CPU on
    two cores): each asserts its own property of it, the names under /car1 and nothing at the
    root, the clock's jump back and a decision in every pass.
    """
    d = drives['collect']
    label, cmd = f'/car1{LABEL}', f'/car1{CMD}'
    with Probe('replay_probe_car1_loop') as probe:
        for msg_type, topic in ((String, label), (TwistStamped, cmd), (String, LABEL),
                                (TwistStamped, CMD)):
            probe.subscribe(msg_type, topic, DEEP_RELIABLE)
        with NodeProcess('up', cmd=[*_monet_ros(), 'up', 'replay', str(d['bag']),
                                    '--namespace', 'car1', '--param', 'replay.loop=true',
                                    '--param', 'replay.max_loops=2']) as up:
            code = up.wait(2 * SECONDS + 180.0)
        text = up.output
        probe.wait_quiet(cmd, 2.0)     # the last commands land
        messages = {t: probe.messages(t) for t in (label, cmd, LABEL, CMD)}
    return {'code': code, 'text': text, 'messages': messages, 'frames': d['frames'],
            'label': label, 'cmd': cmd}


def test_up_replay_in_a_namespace_decides_under_it(looped_in_car1):
    """``up replay BAG --namespace car1``: the root-namespace bag drives the stack in /car1.

    The replay publishes the recorded /camera/image_raw, /scan, ... as /car1/...; the stack's
    decisions are on /car1/monet/..., none at the root.
    """
    run = looped_in_car1
    text, got = run['text'], run['messages']
    assert run['code'] == 0, text[-4000:]
    assert 'namespace /car1' in text and "'/car1/camera/image_raw'" in text, text[-4000:]
    n = len(run['frames'])
    # The names are what this test is about; the >= 95% coverage of the same replay is
    # test_up_replay_decides_nearly_every_frame's, in the root namespace. Two passes: each
    # frame's label and command at most once a pass.
    first_pass = _passes([conv.stamp_to_ns(m.header.stamp) for m in got[run['cmd']]])[0]
    assert 0.5 * n <= len(first_pass) <= n, (len(first_pass), n, text[-4000:])
    assert 0.5 * n <= len(got[run['label']]) <= 2 * n, (len(got[run['label']]), n)
    assert got[LABEL] == [] and got[CMD] == []


def _status(probe, name):
    """The newest /diagnostics values of node ``name`` (less the rates)."""
    status = diagnostic(probe, name)
    return {} if status is None else {k: v for k, v in status.values.items()
                                      if not k.endswith('_per_s')}


def _passes(stamps):
    """Split arrival-ordered frame stamps into passes: a pass ends where the stamps run back.

    Within a pass commands come in stamp order (the worker takes the newest frame, never an
    older one, and the topic is reliable).
    """
    passes = [[]]
    for a, b in zip([None] + stamps, stamps):
        if a is not None and b < a:
            passes.append([])
        passes[-1].append(b)
    return passes


def test_up_replay_loop_decides_in_every_pass(looped_in_car1):
    """``up replay BAG --param replay.loop=true``: /clock jumps back at the loop, and every node
    on bag time says so in one line, clears what it keeps by stamp and carries on.

    Before the nodes handled the jump, monet kept the last pass's topology maps (stamped later
    than anything the second pass brings), dropped each new one as the oldest, and decided
    almost no frame of the second pass ("no topology map within 0.2 s (20 maps buffered)").
    The run is in /car1 (the namespace test reads it too); /clock stays absolute.
    """
    run = looped_in_car1
    text = run['text']
    assert run['code'] == 0, text[-4000:]
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in run['messages'][run['cmd']]]
    passes = _passes(stamps)
    counts = [len(p) for p in passes]
    print(f'commands per pass: {counts}')
    jumps = [ln for ln in text.splitlines() if 'clock jumped back' in ln]
    print('\n'.join(jumps))
    assert len(passes) == 2, (counts, text[-4000:])
    n = len(run['frames'])
    # Loose bounds (a shared machine drops frames in either pass); before the fix: [239, 8].
    assert counts[0] >= 0.5 * n and counts[1] >= 0.5 * counts[0], (counts, text[-4000:])
    # One line per node on bag time for the one jump (the logger names carry the namespace).
    for node in ('pose', 'topology_map', 'monet', 'interpreter'):
        mine = [ln for ln in jumps if f'[car1.{node}]:' in ln]
        assert len(mine) == 1, (node, jumps, text[-4000:])

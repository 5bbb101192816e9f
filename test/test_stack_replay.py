"""Whole-stack replay: a recorded sim drive (camera + scan only) through pose, topology_map,
monet and interpreter as real processes; a decision for nearly every replayed camera frame.

The bag comes from monet_ros.sim.collect (20 s of sim driving); the model is a tiny MoNet at
the paper's 224 input and the decoder is fitted on synthetic latent vectors of its size, so the
test checks the plumbing, stamps and rates, not driving skill. The replay runs at half speed
(rate 0.5) so a loaded 2-core machine keeps up; every node uses the replay's /clock.
"""
import io
import math
import time

import numpy as np
import pytest
import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros import bringup
from monet_ros.bags import messages as bagmsg
from monet_ros.bags.reader import open_bag
from monet_ros.interpret.decoder import fit_decoder
from monet_ros.model.config import ModelConfig
from monet_ros.model.network import build_model
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim import collect as col
from monet_ros.sim.world import load_world
from monet_ros.training.checkpoint import file_sha256, make_checkpoint, save_checkpoint
from ros_harness import NodeProcess, Probe

SECONDS = 20.0
SEED = 3
RATE = 0.5
TINY = dict(cnn_channels=8, planning_token_dim=8, attn_dim=8, control_pre_hidden=(32, 32))
CAMERA, SCAN = '/camera/image_raw', '/scan'
PROB, ENT, LABEL, CMD = ('/monet/decision/probabilities', '/monet/decision/entropy',
                         '/monet/decision/label', '/monet/command')
POSE, MAP = '/localization/pose', '/topology_map'
CLASSES = ('ST', 'LT', 'RT', 'CA')
# Reliable and deep for what the probe counts: a busy probe slows down instead of losing.
DEEP_RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
DEEP_BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.fixture(scope='module')
def artefacts(tmp_path_factory):
    """The recorded bag, a tiny checkpoint (and its SHA) and a decoder fitted for it."""
    root = tmp_path_factory.mktemp('stack_replay')
    cfg = col.load_collect_config(overrides={'minutes': SECONDS / 60.0, 'fsync': False,
                                             'seed': SEED})
    col.collect(cfg, root / 'bag')
    torch.manual_seed(0)
    model_cfg = ModelConfig(**TINY)
    model = build_model(model_cfg).eval()
    ckpt = save_checkpoint(make_checkpoint(model=model, model_cfg=model_cfg), root / 'm.pt')
    sha = file_sha256(ckpt)
    # Synthetic latent decisions of the model's size: one cluster per class.
    rng = np.random.default_rng(0)
    centres = rng.normal(0.0, 3.0, (len(CLASSES), model_cfg.latent_dim))
    x = np.concatenate([c + rng.normal(0.0, 1.0, (20, model_cfg.latent_dim)) for c in centres])
    decoder = fit_decoder(x, np.repeat(CLASSES, 20), checkpoint_sha256=sha,
                          checkpoint_name='m.pt', classes=CLASSES, c_grid=(1.0,), n_folds=2)
    decoder_path = root / 'decoder.json'
    decoder.save(decoder_path)
    with open_bag(root / 'bag') as bag:
        frames = [m.stamp_ns for m in bag.messages([CAMERA])]
        poses = {m.stamp_ns: bagmsg.msg_to_pose(m.decode()) for m in bag.messages([POSE])}
    return {'bag': root / 'bag', 'model': ckpt, 'sha': sha, 'decoder': decoder_path,
            'frames': frames, 'poses': poses, 'latent_dim': model_cfg.latent_dim}


def _stack_params(a):
    """Per-node parameters of `monet-ros up replay` for this bag (sim time from /clock)."""
    first = a['poses'][min(a['poses'])]
    return {
        'replay': {'bag': str(a['bag']), 'rate': RATE, 'topics': f'{CAMERA},{SCAN}',
                   'publish_clock': True, 'wait_for_subscribers': 1, 'wait_timeout_s': 60.0},
        'pose': {'use_sim_time': True, 'world': 'env1', 'seed': SEED,
                 'use_initial_pose': True, 'initial_x': first[0], 'initial_y': first[1],
                 'initial_yaw': first[2]},
        'topology_map': {'use_sim_time': True, 'world': 'env1'},
        # One intra-op thread: on a busy 2-core machine a second one mostly waits for a core.
        'monet': {'use_sim_time': True, 'model_path': str(a['model']),
                  'model_sha256': a['sha'], 'num_threads': 1},
        'interpreter': {'decoder_path': str(a['decoder']), 'checkpoint_sha256': a['sha']},
    }


def _goal_near(xy):
    """The road-graph node of env1 nearest ``xy`` (a goal the topology map node accepts)."""
    nodes = load_world('env1', SEED).road_graph().nodes
    return nodes[int(np.argmin(np.hypot(*(nodes - np.asarray(xy)).T)))]


def _ready(probe):
    """Every stack node is up and wired: the replay may start."""
    n = probe.node
    return (n.count_subscribers(CAMERA) >= 1 and n.count_subscribers(SCAN) >= 1
            and n.count_subscribers(POSE) >= 2 and n.count_subscribers(MAP) >= 2
            and n.count_subscribers('/monet/latent_decision') >= 1
            and bool(probe.messages('/monet/decision/classes')))


def test_replayed_drive_gets_a_decision_for_nearly_every_frame(artefacts):
    """>= 95% of the replayed frames give probabilities, entropy, label and a command."""
    a = artefacts
    specs = bringup.node_specs('replay', params=_stack_params(a))
    names = [s.name for s in specs]
    assert names == list(bringup.MODES['replay']) and 'serial_bridge' not in names
    replay_spec = specs[0]
    assert replay_spec.name == 'replay' and replay_spec.finite
    out = io.StringIO()
    # The stack first, the replay once every node is wired (a node starting late would miss
    # the first frames: that is start-up, not the replay path this test is about).
    sup = bringup.Supervisor(specs[1:], out=out)
    with Probe('stack_probe') as probe:
        for msg_type, topic in ((Float32MultiArray, PROB), (Float32, ENT), (String, LABEL),
                                (TwistStamped, CMD)):
            probe.subscribe(msg_type, topic, DEEP_RELIABLE)
        probe.subscribe(String, '/monet/decision/classes', qos.LATCHED)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        probe.subscribe(PoseStamped, POSE, DEEP_BEST_EFFORT)
        probe.subscribe(Image, MAP, DEEP_BEST_EFFORT)
        goal_pub = probe.publisher(PoseStamped, '/route/goal', qos.LATCHED)
        last_pose = a['poses'][max(a['poses'])]
        gx, gy = _goal_near(last_pose[:2])
        goal_pub.publish(conv.pose_to_msg(gx, gy, 0.0, stamp_ns=0, frame_id='map'))
        try:
            sup.start()
            assert probe.wait_for(lambda: _ready(probe) or any(
                p.poll() is not None for p in sup.procs.values()), 60.0), out.getvalue()
            assert all(p.poll() is None for p in sup.procs.values()), out.getvalue()
            with NodeProcess('replay', cmd=replay_spec.cmd) as replay:
                code = replay.wait(SECONDS / RATE + 60.0)
                assert code == 0, replay.output
            # The last frames' decisions are on their way: wait until the count settles.
            _settle(probe, PROB)
            alive = {name: p.poll() is None for name, p in sup.procs.items()}
        finally:
            sup.stop()
    text = out.getvalue()
    assert all(alive.values()), f'{alive}\n{text}'
    assert 'serial_bridge' not in sup.procs
    frames = a['frames']
    n = len(frames)
    assert n == round(SECONDS * 12)
    probs, ents, labels = (probe.messages(t) for t in (PROB, ENT, LABEL))
    cmds = probe.messages(CMD)
    print(f'{n} frames replayed at rate {RATE}: {len(probs)} probabilities, {len(ents)} '
          f'entropies, {len(labels)} labels, {len(cmds)} commands')
    missed = [k for k, f in enumerate(frames) if f not in set(
        conv.stamp_to_ns(m.header.stamp) for m in cmds)]
    print('missed frame indices:', missed)
    print('monet:', _status(probe, 'monet'))
    print('pose:', _status(probe, 'pose'))
    for got in (probs, ents, labels, cmds):
        assert 0.95 * n <= len(got) <= n, (len(got), n, text[-3000:])
    # Commands carry the stamp of the frame they were computed from, each at most once.
    cmd_stamps = [conv.stamp_to_ns(m.header.stamp) for m in cmds]
    assert set(cmd_stamps) <= set(frames) and len(set(cmd_stamps)) == len(cmd_stamps)
    for m in cmds:
        steering, throttle, _ = conv.msg_to_command(m)
        assert conv.command_is_valid(steering, throttle)
    # Labelled probability vectors, entropy in nats, a label of the decoder's classes.
    for m in probs:
        values, labels_ = conv.float_array_values(m)
        assert labels_ == list(CLASSES)
        assert np.all(np.isfinite(values)) and abs(float(np.sum(values)) - 1.0) < 1e-4
    assert all(0.0 <= m.data <= math.log(len(CLASSES)) + 1e-6 for m in ents)
    assert {m.data for m in labels} <= set(CLASSES)
    # The stack localised itself from the scans: its poses match the recorded true poses.
    truth = a['poses']
    errors = [math.hypot(x - truth[s][0], y - truth[s][1]) for x, y, _, s in
              (conv.msg_to_pose(m) for m in probe.messages(POSE)) if s in truth]
    assert len(errors) >= 0.8 * len(truth), (len(errors), len(truth))
    print(f'stack poses vs truth: median {np.median(errors):.3f} m, max {max(errors):.3f} m '
          f'over {len(errors)} poses')
    assert float(np.median(errors)) < 0.05 and max(errors) < 0.3
    maps = probe.messages(MAP)
    assert len(maps) >= 0.8 * len(truth)
    assert (maps[0].encoding, maps[0].height, maps[0].width) == ('rgb8', 64, 64)


def _status(probe, name):
    """The newest /diagnostics values of node ``name``."""
    for msg in reversed(probe.messages('/diagnostics')):
        for status in msg.status:
            if status.name == name:
                return {kv.key: kv.value for kv in status.values if not kv.key.endswith('_per_s')}
    return {}


def _settle(probe, topic, quiet_s=2.0, timeout_s=20.0):
    """Wait until nothing new arrived on ``topic`` for ``quiet_s`` (or ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    count, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        now_count = len(probe.messages(topic))
        if now_count != count:
            count, since = now_count, time.monotonic()
        elif time.monotonic() - since > quiet_s:
            return
        time.sleep(0.1)

"""monet node contract: the real node over loopback DDS, fed frames and maps by a probe."""
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, diagnostic_value, fifo_permitted, NodeProcess, Probe
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, String
import torch

from monet_ros import realtime
from monet_ros.hashing import file_sha256
from monet_ros.interpret.saliency import saliency_mono8
from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.inference import Policy
from monet_ros.model.network import build_model
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.stamps import stamp_of
from monet_ros.training.export_onnx import export_onnx

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

TINY = dict(cnn_channels=8, planning_token_dim=8, attn_dim=8, control_pre_hidden=(32, 32))
CMD, LATENT, SAL, DIAG = ('/monet/command', '/monet/latent_decision', '/monet/saliency',
                          '/diagnostics')


@pytest.fixture(scope='module')
def models(tmp_path_factory):
    """A tiny MoNet at image size 224 as a checkpoint and as ONNX, and one that outputs NaN."""
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY)
    model = build_model(cfg).eval()
    root = tmp_path_factory.mktemp('monet_node')
    ckpt = save_checkpoint(make_checkpoint(model=model, model_cfg=cfg), root / 'm.pt')
    export_onnx(model, root / 'm.onnx')
    # As monet-ros export-onnx writes it: the checkpoint's SHA-256 in the metadata.
    export_onnx(model, root / 'bound.onnx', metadata={'checkpoint_sha256': file_sha256(ckpt)})
    with torch.no_grad():
        last = [m for m in model.control.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias.fill_(math.nan)
    nan = save_checkpoint(make_checkpoint(model=model, model_cfg=cfg), root / 'nan.pt')
    return {'pt': ckpt, 'onnx': root / 'm.onnx', 'bound_onnx': root / 'bound.onnx', 'nan': nan}


def _frame(seed):
    return np.random.default_rng(seed).integers(0, 256, (480, 640), dtype=np.uint8)


def _map(seed):
    return np.random.default_rng(1000 + seed).integers(0, 256, (64, 64, 3), dtype=np.uint8)


class Rig:
    """A probe wired to the monet node's topics, with the helpers the tests share."""

    def __init__(self, probe):
        self.probe = probe
        for msg_type, topic, profile in ((TwistStamped, CMD, qos.COMMAND),
                                         (Float32MultiArray, LATENT, qos.DECISION),
                                         (Image, SAL, qos.SENSOR),
                                         (DiagnosticArray, DIAG, qos.DIAGNOSTICS)):
            probe.subscribe(msg_type, topic, profile)
        self.image_pub = probe.publisher(Image, '/camera/image_raw', qos.SENSOR)
        self.map_pub = probe.publisher(Image, '/topology_map', qos.SENSOR)
        self.newest_map_ns = 0

    def now(self):
        return self.probe.node.get_clock().now().nanoseconds

    def send_map(self, pixels, stamp_ns):
        self.newest_map_ns = max(self.newest_map_ns, stamp_ns)
        self.map_pub.publish(conv.numpy_to_image(pixels, stamp_ns=stamp_ns, frame_id='map'))

    def send_frame(self, frame, stamp_ns, **fields):
        msg = conv.numpy_to_image(frame, stamp_ns=stamp_ns, frame_id='camera')
        for key, value in fields.items():
            setattr(msg, key, value)
        self.image_pub.publish(msg)

    def stamped(self, topic, stamp_ns):
        return [m for m in self.probe.messages(topic) if conv.stamp_to_ns(m.header.stamp)
                == stamp_ns]

    def counter(self, key):
        """The node's latest reported value of diagnostics counter ``key`` (-1 before any)."""
        return int(diagnostic_value(self.probe, 'monet', key, -1))

    def wait_counter(self, key, at_least, timeout=20.0):
        return self.probe.wait_for(lambda: self.counter(key) >= at_least, timeout)

    def drive(self, frame, topology_map, timeout=25.0):
        """Send map + frame under one fresh stamp (again, in case of loss) until a command.

        Every earlier map is first let age past the node's 0.2 s tolerance, so a frame that
        overtakes its map finds none (and is sent again) instead of pairing with an old one.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            while self.now() - self.newest_map_ns < 300_000_000:
                time.sleep(0.02)
            stamp = self.now()
            self.send_map(topology_map, stamp)
            self.send_frame(frame, stamp)
            if self.probe.wait_for(lambda: self.stamped(CMD, stamp), 0.5):
                return stamp, self.stamped(CMD, stamp)[0]
        raise AssertionError('no /monet/command within the timeout')


def _assert_command(msg, expected, stamp):
    assert conv.stamp_to_ns(msg.header.stamp) == stamp
    assert msg.header.frame_id == 'base_link'
    steering, throttle, _ = conv.msg_to_command(msg)
    assert -1.0 <= steering <= 1.0 and -1.0 <= throttle <= 1.0
    assert steering == pytest.approx(expected.steering, abs=1e-5)
    assert throttle == pytest.approx(expected.throttle, abs=1e-5)


def test_commands_match_the_policy_and_bad_frames_are_rejected(models):
    """Outputs equal Policy on the same inputs, stamped with the frame; bad frames publish nothing.

    Then: the map nearest in stamp is the one used; wrong encoding, size and step and a stale
    frame give no command and a diagnostic; no map within the tolerance gives none either, nor
    does a refused map; the node is still alive and still drives afterwards.
    """
    policy = Policy.load(models['pt'])
    with Probe('monet_probe') as probe, NodeProcess('monet', params={
            'model_path': str(models['pt']), 'num_threads': 1,
            'map_tolerance_s': 0.2, 'max_frame_age_s': 2.0}) as node:
        rig = Rig(probe)
        for seed in range(3):
            stamp, cmd = rig.drive(_frame(seed), _map(0))
            expected = policy(_frame(seed), _map(0))
            _assert_command(cmd, expected, stamp)
        assert probe.wait_for(lambda: len(probe.messages(LATENT)) >= 3
                              and rig.stamped(SAL, stamp), 20.0)
        latent, labels = conv.float_array_values(probe.messages(LATENT)[-1])
        np.testing.assert_allclose(latent, expected.latent_decision, atol=1e-5)
        # The latent decision carries its frame's stamp (a size-0 dim[1]), dim[0] unchanged.
        dims = probe.messages(LATENT)[-1].layout.dim
        assert [d.size for d in dims] == [latent.size, 0] and dims[0].label == ''
        assert stamp_of(probe.messages(LATENT)[-1]) == stamp
        sal = conv.image_to_numpy(rig.stamped(SAL, stamp)[0], encoding='mono8')
        assert sal.shape == (224, 224)
        want = saliency_mono8(expected.attention, policy.image_size)
        assert np.abs(sal.astype(int) - want).max() <= 1

        # Nearest map in stamp: B (30 ms after the frame) beats A (100 ms before).
        stamp = rig.now()
        maps_before = rig.counter('maps_in')
        rig.send_map(_map(1), stamp - 100_000_000)
        rig.send_map(_map(2), stamp + 30_000_000)
        assert rig.wait_counter('maps_in', maps_before + 2)
        rig.send_frame(_frame(7), stamp)
        assert probe.wait_for(lambda: rig.stamped(CMD, stamp), 20.0)
        with_a, with_b = policy(_frame(7), _map(1)), policy(_frame(7), _map(2))
        assert abs(with_a.steering - with_b.steering) > 1e-4  # the test can tell them apart
        _assert_command(rig.stamped(CMD, stamp)[0], with_b, stamp)

        # Bad frames: each must be rejected (counted) and publish nothing.
        rejected = rig.counter('rejected_frames')
        bad = []
        for kind in ('encoding', 'size', 'step'):
            stamp = rig.now()
            rig.send_map(_map(0), stamp)
            # Same byte count as a good frame where possible: only the checked field is wrong.
            if kind == 'encoding':
                rig.send_frame(_frame(5), stamp, encoding='rgb8')
            elif kind == 'size':
                rig.send_frame(np.zeros((240, 320), np.uint8), stamp)
            else:
                rig.send_frame(np.zeros((480, 600), np.uint8), stamp, width=640)
            bad.append(stamp)
            assert rig.wait_counter('rejected_frames', rejected + 1), (kind, node.output)
            rejected = rig.counter('rejected_frames')
        stale = rig.counter('stale_frames')
        stamp = rig.now()
        rig.send_map(_map(0), stamp - 5_000_000_000)
        rig.send_frame(_frame(8), stamp - 5_000_000_000)
        bad.append(stamp - 5_000_000_000)
        assert rig.wait_counter('stale_frames', stale + 1)
        no_map = rig.counter('no_map')
        stamp = rig.now()  # the newest map is now far older than the 0.2 s tolerance
        rig.send_frame(_frame(9), stamp)
        bad.append(stamp)
        assert rig.wait_counter('no_map', no_map + 1)
        assert not any(rig.stamped(CMD, s) or rig.stamped(SAL, s) for s in bad)
        # A map of the wrong size or encoding is refused before it can be matched.
        rejected_maps = rig.counter('rejected_maps')
        stamp = rig.now()
        rig.send_map(_map(0)[:32, :32], stamp)
        rig.send_map(_map(0)[:, :, 0], stamp)
        assert rig.wait_counter('rejected_maps', rejected_maps + 2)
        rig.send_frame(_frame(11), stamp)
        assert rig.wait_counter('no_map', no_map + 2)
        assert not rig.stamped(CMD, stamp)

        assert node.alive()
        stamp, cmd = rig.drive(_frame(10), _map(3))
        _assert_command(cmd, policy(_frame(10), _map(3)), stamp)
        assert rig.counter('commands') >= 5 or rig.wait_counter('commands', 5)


@pytest.mark.parametrize('io_binding', [False, True])
def test_onnx_backend_gives_the_same_command(models, tmp_path, io_binding):
    """The ONNX export run by the node gives the checkpoint's command within 1e-4.

    With I/O binding too; trace_file records each frame's arrival and its command under the
    frame's stamp, and a stale frame as refused.
    """
    policy = Policy.load(models['pt'])
    trace = tmp_path / 'monet.trace'
    with Probe('monet_probe_onnx') as probe, NodeProcess('monet', params={
            'model_path': str(models['onnx']), 'num_threads': 1, 'io_binding': io_binding,
            'model_sha256': file_sha256(models['onnx']), 'trace_file': str(trace)}) as node:
        rig = Rig(probe)
        commanded = []
        for seed in (0, 1, 2):
            stamp, cmd = rig.drive(_frame(seed), _map(seed))
            expected = policy(_frame(seed), _map(seed))
            steering, throttle, got_stamp = conv.msg_to_command(cmd)
            assert got_stamp == stamp
            assert steering == pytest.approx(expected.steering, abs=1e-4)
            assert throttle == pytest.approx(expected.throttle, abs=1e-4)
            commanded.append(stamp)
        stale = rig.now() - 5_000_000_000
        rig.send_frame(_frame(3), stale)
        assert rig.wait_counter('stale_frames', 1)
        assert node.stop() == 0
    events = {}
    for line in trace.read_text().splitlines():
        kind, stamp, t = line.split()
        events.setdefault(kind, {}).setdefault(int(stamp), int(t))
    assert set(commanded) <= set(events['command']) <= set(events['receive'])
    assert all(events['command'][s] >= events['receive'][s] for s in commanded)
    assert set(events['stale']) == {stale} and stale in events['receive']


def test_realtime_priority_puts_the_inference_worker_and_the_rest_on_fifo(models):
    """realtime_priority 5: after a frame is decided every thread of the node (the worker that
    ran it among them) is on SCHED_FIFO 5, and /diagnostics' ``realtime`` says so; where the
    system refuses it the node decides on at the normal priority, with one WARN."""
    permitted = fifo_permitted(5)
    with Probe('monet_probe_rt') as probe, NodeProcess('monet', params={
            'model_path': str(models['onnx']), 'num_threads': 1,
            'realtime_priority': 5}) as node:
        rig = Rig(probe)
        stamp, cmd = rig.drive(_frame(4), _map(4))
        assert conv.msg_to_command(cmd)[2] == stamp
        assert probe.wait_for(lambda: diagnostic_value(probe, 'monet', 'realtime') is not None,
                              30.0), node.output
        text = diagnostic_value(probe, 'monet', 'realtime')
        kinds = realtime.summary(node.proc.pid)
        if permitted:
            assert text.startswith('SCHED_FIFO 5 on '), text
            assert list(kinds) == ['SCHED_FIFO 5'] and kinds['SCHED_FIFO 5'] > 2, kinds
        else:
            assert text.startswith('SCHED_FIFO 5 refused') and 'normal scheduler' in node.output
            assert list(kinds) == ['SCHED_OTHER'], kinds


@pytest.mark.parametrize('kind', ['pt', 'onnx', 'bound_onnx'])
def test_the_model_s_checkpoint_sha256_is_announced_latched(models, kind):
    """/monet/model_sha256: a .pt's own hash; an ONNX export's recorded checkpoint, else its own.

    Subscribed after the node started (latched: late subscribers get it).
    """
    expected = file_sha256(models['onnx' if kind == 'onnx' else 'pt'])
    with Probe(f'monet_probe_sha_{kind}') as probe, NodeProcess('monet', params={
            'model_path': str(models[kind]), 'num_threads': 1}) as node:
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        assert probe.wait_for(lambda: diagnostic(probe, 'monet') is not None, 30.0), \
            node.output
        probe.subscribe(String, '/monet/model_sha256', qos.LATCHED)
        msgs = probe.wait_for_messages('/monet/model_sha256', 1, timeout=20.0)
        assert [m.data for m in msgs] == [expected], node.output


def test_non_finite_network_output_is_never_published(models):
    """A network that outputs NaN: no command, an invalid_commands diagnostic, node alive."""
    with Probe('monet_probe_nan') as probe, NodeProcess('monet', params={
            'model_path': str(models['nan']), 'num_threads': 1}) as node:
        rig = Rig(probe)
        deadline = time.monotonic() + 25.0
        while rig.counter('invalid_commands') < 2 and time.monotonic() < deadline:
            stamp = rig.now()
            rig.send_map(_map(0), stamp)
            rig.send_frame(_frame(0), stamp)
            time.sleep(0.3)
        assert rig.counter('invalid_commands') >= 2
        assert not probe.messages(CMD) and rig.counter('commands') == 0
        assert node.alive()


@pytest.mark.parametrize('case', ['missing', 'not_a_checkpoint', 'sha_mismatch', 'unset'])
def test_unusable_model_fails_at_start_with_one_line(models, tmp_path, case):
    """Missing file, foreign file, SHA mismatch, no model_path: exit 1, one line naming it."""
    params = {'model_path': str(tmp_path / 'absent.pt')}
    if case == 'not_a_checkpoint':
        (tmp_path / 'junk.pt').write_text('hello')
        params = {'model_path': str(tmp_path / 'junk.pt')}
    elif case == 'sha_mismatch':
        params = {'model_path': str(models['pt']), 'model_sha256': 'ab' * 32}
    elif case == 'unset':
        params = {'model_path': ''}
    with NodeProcess('monet', params=params) as node:
        assert node.wait(timeout=30.0) == 1
    lines = [line for line in node.output.splitlines() if line.strip()]
    fatal = [line for line in lines if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and 'Traceback' not in node.output, node.output
    assert (params.get('model_path') or 'model_path') in fatal[0]


def test_the_last_status_counts_the_commands_decided_after_the_last_tick(models):
    """On bag time a stopped /clock stops the diagnostics timer, not the worker: the status
    the node sends as it stops counts every command it published (up's summary reads it).

    The clock is held at 100 s: the timer ticks once when it jumps there, before any frame,
    and never again; three frames are then decided. Before the fix the last status the node
    sent counted none of their commands.
    """
    t_ns = 100_000_000_000
    with Probe('monet_probe_last') as probe, NodeProcess('monet', params={
            'model_path': str(models['pt']), 'num_threads': 1, 'use_sim_time': True,
            'map_tolerance_s': 0.2, 'max_frame_age_s': 2.0}) as node:
        rig = Rig(probe)
        clock = probe.publisher(Clock, '/clock', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE))

        def on_bag_time():
            clock.publish(Clock(clock=conv.ns_to_stamp(t_ns)))
            status = [m for m in probe.messages(DIAG) for s in m.status if s.name == 'monet']
            return bool(status) and conv.stamp_to_ns(status[-1].header.stamp) == t_ns
        assert probe.wait_for(on_bag_time, 30.0, poll=0.1), node.output
        sent = []
        for k in range(3):
            stamp = t_ns + (k + 1) * 1_000_000
            deadline = time.monotonic() + 20.0
            while not rig.stamped(CMD, stamp) and time.monotonic() < deadline:
                rig.send_map(_map(0), stamp)
                rig.send_frame(_frame(k), stamp)
                probe.wait_for(lambda: rig.stamped(CMD, stamp), 0.5)
            assert rig.stamped(CMD, stamp), node.output
            sent.append(stamp)
        assert rig.counter('commands') < len(sent)   # the timer sent nothing since the jump
        assert node.stop() == 0, node.output
        # A frame sent again before its command came may be decided twice: every command
        # received is counted, whatever their number.
        assert probe.wait_for(lambda: rig.counter('commands') == len(probe.messages(CMD)),
                              10.0), (rig.counter('commands'), len(probe.messages(CMD)),
                                      node.output)
        assert len(probe.messages(CMD)) >= len(sent)

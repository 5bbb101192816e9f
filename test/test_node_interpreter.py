"""interpreter node contract: the real node over loopback DDS, fed latent decisions by a probe."""
import json
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, diagnostic_value, diagnostics, NodeProcess, Probe
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros.interpret.decoder import fit_decoder
from monet_ros.interpret.live_view import LiveView
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.stamps import stamp_dimension, stamp_of

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

SHA = 'c0ffee' * 10 + 'beef'
CLASSES = ('ST', 'LT', 'RT', 'CA')
DIM = 16
PROB, ENT, LABEL, CLS, DIAG = ('/monet/decision/probabilities', '/monet/decision/entropy',
                               '/monet/decision/label', '/monet/decision/classes',
                               '/diagnostics')
STAMPED, MODEL_SHA = '/monet/decision/stamped', '/monet/model_sha256'


def _clusters(n_per_class, seed):
    """Gaussian clusters in DIM dimensions around one fixed, well-separated centre per class."""
    centres = np.random.default_rng(123).normal(0.0, 4.0, (len(CLASSES), DIM))
    rng = np.random.default_rng(seed)
    x = np.concatenate([c + rng.normal(0.0, 1.0, (n_per_class, DIM)) for c in centres])
    return x, np.repeat(CLASSES, n_per_class), centres


@pytest.fixture(scope='module')
def decoder_file(tmp_path_factory):
    """A decoder fitted on synthetic clusters, saved as JSON; returns (path, decoder)."""
    x, y, _ = _clusters(25, seed=0)
    decoder = fit_decoder(x, y, checkpoint_sha256=SHA, checkpoint_name='m.pt', classes=CLASSES,
                          c_grid=(0.1, 1.0), n_folds=3)
    path = tmp_path_factory.mktemp('interpreter') / 'decoder.json'
    decoder.save(path)
    return path, decoder


def _value(probe, key):
    return diagnostic_value(probe, 'interpreter', key)


def _counter(probe, key):
    value = _value(probe, key)
    return -1 if value is None else int(value)


def _status(probe):
    """The interpreter's latest (level, message) on /diagnostics, or None."""
    status = diagnostic(probe, 'interpreter')
    return None if status is None else (status.level, status.message)


def _latent(values, stamp_ns):
    """A latent decision as the monet node publishes it: the frame stamp in dim[1]."""
    msg = conv.float_array(values)
    msg.layout.dim.append(stamp_dimension(stamp_ns))
    return msg


def _announce(probe, sha):
    """Announce ``sha`` as the running model, latched, as the monet node does."""
    pub = probe.publisher(String, MODEL_SHA, qos.LATCHED)
    pub.publish(String(data=sha))
    return pub


def test_outputs_equal_the_decoder_and_bad_vectors_are_refused(decoder_file):
    """Probabilities (labelled), entropy (nats) and label equal the decoder's; classes latched.

    A vector of the wrong length or with NaN publishes nothing and is counted; the node stays up.
    """
    path, decoder = decoder_file
    with Probe('interp_probe') as probe, NodeProcess('interpreter', params={
            'decoder_path': str(path), 'checkpoint_sha256': SHA}) as node:
        subs = [probe.subscribe(t, topic, qos.DECISION) for t, topic in (
            (Float32MultiArray, PROB), (Float32, ENT), (String, LABEL), (String, STAMPED))]
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(Float32MultiArray, '/monet/latent_decision', qos.DECISION)
        _announce(probe, SHA)
        # Reliable topics: once both ends are matched, nothing published is lost; the node
        # publishes decisions once it knows the model is the decoder's.
        assert probe.wait_for(lambda: pub.get_subscription_count() > 0
                              and all(s.get_publisher_count() > 0 for s in subs)
                              and _value(probe, 'model_sha256') == SHA, 30.0), node.output
        # A late subscriber to the latched topic still gets the class names.
        probe.subscribe(String, CLS, qos.LATCHED)
        classes = probe.wait_for_messages(CLS, 1, timeout=20.0)
        assert [m.data for m in classes] == [','.join(CLASSES)]

        _, _, centres = _clusters(1, seed=0)
        x, y, _ = _clusters(2, seed=5)
        # Cluster samples, an ambiguous point between two centres, and a far-out one.
        vectors = [*x, (centres[0] + centres[1]) / 2.0, centres[2] * 10.0]
        vectors = [np.asarray(v, np.float32) for v in vectors]
        # Stamps across a second boundary, with nanoseconds that need all 9 digits.
        stamps = [1_700_000_000_999_999_990 + 7 * i for i in range(len(vectors))]
        for i, (v, stamp) in enumerate(zip(vectors, stamps)):
            pub.publish(_latent(v, stamp))
            for topic in (PROB, ENT, LABEL, STAMPED):
                assert len(probe.wait_for_messages(topic, i + 1, timeout=20.0)) == i + 1, topic
        for i, (v, stamp) in enumerate(zip(vectors, stamps)):
            expected = decoder.predict_proba(v)
            values, labels = conv.float_array_values(probe.messages(PROB)[i])
            assert labels == list(CLASSES)
            # Each output carries its frame's stamp: the probabilities in dim[1] ...
            dims = probe.messages(PROB)[i].layout.dim
            assert [d.size for d in dims] == [len(CLASSES), 0] and stamp_of(probe.messages(
                PROB)[i]) == stamp, dims
            assert dims[1].label == f'stamp={stamp // 10**9}.{stamp % 10**9:09d}'
            # ... and the stamped record, with the same entropy, label and probabilities.
            record = json.loads(probe.messages(STAMPED)[i].data)
            assert record['stamp_ns'] == stamp and record['stamp'] == dims[1].label[6:]
            assert record['label'] == probe.messages(LABEL)[i].data
            assert record['entropy'] == pytest.approx(probe.messages(ENT)[i].data, rel=1e-6)
            assert list(record['probabilities']) == list(CLASSES)
            np.testing.assert_allclose(list(record['probabilities'].values()), values,
                                       rtol=1e-6)
            np.testing.assert_allclose(values, expected, rtol=1e-6, atol=1e-7)
            assert values.sum() == pytest.approx(1.0, abs=1e-5)
            entropy = probe.messages(ENT)[i].data
            assert entropy == pytest.approx(decoder.entropy(expected), rel=1e-5, abs=1e-6)
            assert 0.0 <= entropy <= math.log(len(CLASSES)) + 1e-6
            assert probe.messages(LABEL)[i].data == decoder.label(expected)
        # The decoder reads the clusters: each sample's label is its cluster's class.
        assert [m.data for m in probe.messages(LABEL)[:len(x)]] == list(y)
        assert probe.messages(ENT)[len(x)].data > max(m.data for m in probe.messages(ENT)[:len(x)])

        n = len(vectors)
        for bad in (np.zeros(DIM // 2, np.float32), np.full(DIM, np.nan, np.float32)):
            pub.publish(conv.float_array(bad))
        assert probe.wait_for(lambda: _counter(probe, 'rejected') >= 2, 20.0), node.output
        pub.publish(conv.float_array(vectors[0]))    # no stamp dimension: none passed on
        assert len(probe.wait_for_messages(LABEL, n + 1, timeout=20.0)) == n + 1
        assert probe.wait_for(lambda: len(probe.messages(PROB)) == n + 1, 20.0)
        assert stamp_of(probe.messages(PROB)[-1]) is None
        # Exactly one more output of each: the bad vectors produced none.
        assert probe.wait_for(lambda: _counter(probe, 'decisions') >= n + 1, 20.0)
        assert len(probe.messages(PROB)) == len(probe.messages(ENT)) == n + 1
        assert probe.messages(LABEL)[-1].data == y[0]
        assert node.alive()


@pytest.mark.parametrize('case', ['missing', 'not_json', 'sha_mismatch', 'unset'])
def test_unusable_decoder_fails_at_start_with_one_line(decoder_file, tmp_path, case):
    """Missing or malformed file, another checkpoint's decoder, no path: exit 1, one line."""
    path, _ = decoder_file
    params = {'decoder_path': str(tmp_path / 'absent.json')}
    expect = 'not found'
    if case == 'not_json':
        (tmp_path / 'bad.json').write_text('{"format": ')
        params, expect = {'decoder_path': str(tmp_path / 'bad.json')}, 'not valid JSON'
    elif case == 'sha_mismatch':
        params, expect = {'decoder_path': str(path), 'checkpoint_sha256': 'ab' * 32}, SHA
    elif case == 'unset':
        params, expect = {'decoder_path': ''}, 'decoder_path'
    with NodeProcess('interpreter', params=params) as node:
        assert node.wait(timeout=30.0) == 1
    fatal = [line for line in node.output.splitlines() if line.startswith('[FATAL]')]
    assert len(fatal) == 1 and 'Traceback' not in node.output, node.output
    assert expect in fatal[0] and params.get('decoder_path', 'decoder_path') in fatal[0]


@pytest.mark.parametrize('case', ['other_model', 'not_announced', 'not_required'])
def test_decisions_only_for_the_decoder_s_model(decoder_file, case):
    """Another model announced: ERROR, zero decisions. None yet: zero. Not required: decisions.

    The announcement is latched (published before the node starts); the latent decisions are
    sent only once the node reports what it knows, so nothing depends on arrival order.
    """
    path, _ = decoder_file
    params = {'decoder_path': str(path)}
    if case == 'not_required':
        params['require_model_sha256'] = False
    with Probe('interp_probe_bind') as probe:
        probe.subscribe(Float32MultiArray, PROB, qos.DECISION)
        probe.subscribe(String, LABEL, qos.DECISION)
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(Float32MultiArray, '/monet/latent_decision', qos.DECISION)
        if case == 'other_model':
            _announce(probe, 'ab' * 32)
        with NodeProcess('interpreter', params=params) as node:
            known = 'ab' * 32 if case == 'other_model' else 'not announced yet'
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0
                                  and _value(probe, 'model_sha256') == known, 30.0), node.output
            x, _, _ = _clusters(2, seed=9)
            for i, v in enumerate(x):
                pub.publish(_latent(np.asarray(v, np.float32), 10**18 + i))
            if case == 'not_required':
                assert len(probe.wait_for_messages(LABEL, len(x), timeout=20.0)) == len(x)
                assert stamp_of(probe.messages(PROB)[0]) == 10**18
                return
            key = 'refused_latents' if case == 'other_model' else 'unbound_latents'
            assert probe.wait_for(lambda: _counter(probe, key) >= len(x), 20.0), node.output
            assert _counter(probe, 'decisions') == 0
            assert not probe.messages(PROB) and not probe.messages(LABEL)
            level, message = _status(probe)
            if case == 'other_model':
                assert level == 2 and 'ab' * 32 in message and SHA in message, message
            else:
                assert level == 1 and MODEL_SHA in message, message
            assert node.alive()


def test_in_a_namespace_every_topic_is_under_it_but_diagnostics(decoder_file):
    """Started with ``__ns:=/car1``: inputs and outputs on /car1/monet/..., none at the root.

    Two such stacks share one network; /diagnostics stays absolute (ROS convention), the
    status's hardware_id naming the node in full.
    """
    path, decoder = decoder_file
    x, y, _ = _clusters(1, seed=5)
    with Probe('interp_probe_ns') as probe:
        for topic in ('/car1' + LABEL, LABEL):
            probe.subscribe(String, topic, qos.DECISION)
        for topic in ('/car1' + CLS, CLS):
            probe.subscribe(String, topic, qos.LATCHED)
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        inside = probe.publisher(Float32MultiArray, '/car1/monet/latent_decision', qos.DECISION)
        root = probe.publisher(Float32MultiArray, '/monet/latent_decision', qos.DECISION)
        with NodeProcess('interpreter', params={'decoder_path': str(path),
                                                'require_model_sha256': False},
                         ros_args=('-r', '__ns:=/car1')) as node:
            assert probe.wait_for(lambda: inside.get_subscription_count() > 0
                                  and _value(probe, 'decisions') is not None, 30.0), node.output
            assert root.get_subscription_count() == 0
            root.publish(_latent(x[0], 1))
            inside.publish(_latent(x[0], 2))
            got = probe.wait_for_messages('/car1' + LABEL, 1, timeout=20.0)
            assert [m.data for m in got] == [decoder.label(decoder.predict_proba(x[0]))]
            assert probe.wait_for_messages('/car1' + CLS, 1, timeout=20.0)[0].data == \
                ','.join(CLASSES)
            time.sleep(1.0)       # anything the root latent would have caused has arrived
            assert probe.messages(LABEL) == [] and probe.messages(CLS) == []
            assert len(probe.messages('/car1' + LABEL)) == 1
            status = diagnostics(probe, 'interpreter')[0]
            assert status.hardware_id == '/car1/interpreter'
            assert node.alive()


# ---- the live Fig. 7 ---------------------------------------------------------------------------
IMAGE, SALIENCY, SOURCE, LIVE = ('/camera/image_raw', '/monet/saliency', '/hybrid/source',
                                 '/monet/live_view')


def test_live_view_is_off_by_default(decoder_file):
    """Without live_view: camera, saliency and source unsubscribed, no live-view publisher."""
    path, _ = decoder_file
    with Probe('interp_probe_live_off') as probe, NodeProcess('interpreter', params={
            'decoder_path': str(path), 'require_model_sha256': False}) as node:
        probe.subscribe(Image, LIVE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        latent = probe.publisher(Float32MultiArray, '/monet/latent_decision', qos.DECISION)
        inputs = [probe.publisher(Image, IMAGE, qos.SENSOR),
                  probe.publisher(Image, SALIENCY, qos.SENSOR),
                  probe.publisher(String, SOURCE, qos.LATCHED)]
        # Once the node subscribes its latent decisions and reports, its endpoints all exist.
        assert probe.wait_for(lambda: latent.get_subscription_count() > 0
                              and _value(probe, 'decisions') is not None, 30.0), node.output
        assert [pub.get_subscription_count() for pub in inputs] == [0, 0, 0]
        assert probe.node.count_publishers(LIVE) == 0
        assert _value(probe, 'live_views') is None
        assert node.alive()


def _frame(value, stamp_ns):
    """A 640x480 mono8 camera frame: a gradient offset by ``value``, so frames differ."""
    pixels = ((np.arange(640)[None, :] // 3 + np.arange(480)[:, None] // 2 + value) % 256)
    return conv.numpy_to_image(pixels.astype(np.uint8), stamp_ns=stamp_ns, frame_id='camera')


def test_live_view_draws_each_decision_with_the_frame_and_saliency_of_its_stamp(decoder_file):
    """One rgb8 image per decision, stamped like it, equal to the drawing core's for the same
    inputs: the frame and saliency of the decision's stamp (not the newest), the active source
    from the latched /hybrid/source; a saliency that never comes is replaced by the newest.
    """
    path, decoder = decoder_file
    s1, s2, s3 = 1_700_000_000_100_000_000, 1_700_000_000_166_666_667, 1_700_000_000_233_333_333
    frames = {s: _frame(40 * k, s) for k, s in enumerate((s1, s2, s3))}
    saliency = np.zeros((224, 224), np.uint8)
    saliency[20:80, 120:200] = 255
    with Probe('interp_probe_live') as probe, NodeProcess('interpreter', params={
            'decoder_path': str(path), 'require_model_sha256': False,
            'live_view': True}) as node:
        live_sub = probe.subscribe(Image, LIVE, qos.SENSOR)
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        latent = probe.publisher(Float32MultiArray, '/monet/latent_decision', qos.DECISION)
        image_pub = probe.publisher(Image, IMAGE, qos.SENSOR)
        saliency_pub = probe.publisher(Image, SALIENCY, qos.SENSOR)
        source_pub = probe.publisher(String, SOURCE, qos.LATCHED)
        source_pub.publish(String(data='controller: entropy above 0.9 for 5 decisions'))
        assert probe.wait_for(lambda: latent.get_subscription_count() > 0
                              and image_pub.get_subscription_count() > 0
                              and saliency_pub.get_subscription_count() > 0
                              and live_sub.get_publisher_count() > 0
                              and _value(probe, 'live_view_source') == 'controller',
                              30.0), node.output
        # Best-effort inputs: a round of the three frames and the saliency is sent again until
        # the node counted all of one round (s3 is the newest frame: s1 must not take it).
        for _ in range(10):
            frames_in = _counter(probe, 'live_view_frames_in')
            saliency_in = _counter(probe, 'live_view_saliency_in')
            for s in (s1, s2, s3):
                image_pub.publish(frames[s])
                time.sleep(0.1)
            saliency_pub.publish(conv.numpy_to_image(saliency, stamp_ns=s1, frame_id='camera'))
            if probe.wait_for(lambda: _counter(probe, 'live_view_frames_in') == frames_in + 3
                              and _counter(probe, 'live_view_saliency_in') == saliency_in + 1,
                              3.0):
                break
        else:
            pytest.fail(f'the node did not receive one whole round of inputs\n{node.output}')

        x, _, _ = _clusters(2, seed=11)
        core = LiveView(CLASSES)
        latent.publish(_latent(np.asarray(x[0], np.float32), s1))
        got = probe.wait_for_messages(LIVE, 1, timeout=20.0)
        assert len(got) == 1, node.output
        p1 = decoder.predict_proba(np.asarray(x[0], np.float32))
        want = core.draw(conv.image_to_numpy(frames[s1]), saliency, p1, decoder.entropy(p1),
                         source='controller', reason='entropy above 0.9 for 5 decisions',
                         stamp_ns=s1)
        msg = got[0]
        assert (msg.encoding, msg.height, msg.width) == ('rgb8', *want.shape[:2])
        assert conv.stamp_to_ns(msg.header.stamp) == s1 and msg.header.frame_id == 'camera'
        np.testing.assert_array_equal(conv.image_to_numpy(msg, encoding='rgb8'), want)

        # MoNet drives again; the next decision's saliency never comes: the newest one is used.
        source_pub.publish(String(data='monet: handback'))
        assert probe.wait_for(lambda: _value(probe, 'live_view_source') == 'monet', 20.0)
        latent.publish(_latent(np.asarray(x[1], np.float32), s2))
        got = probe.wait_for_messages(LIVE, 2, timeout=20.0)
        assert len(got) == 2, node.output
        p2 = decoder.predict_proba(np.asarray(x[1], np.float32))
        want = core.draw(conv.image_to_numpy(frames[s2]), saliency, p2, decoder.entropy(p2),
                         source='monet', reason='handback', stamp_ns=s2,
                         notes=['saliency: the most recent, not the decision stamp'])
        assert conv.stamp_to_ns(got[1].header.stamp) == s2
        np.testing.assert_array_equal(conv.image_to_numpy(got[1], encoding='rgb8'), want)
        assert probe.wait_for(lambda: _counter(probe, 'live_views') == 2
                              and _counter(probe, 'live_view_inexact') == 1, 20.0)
        assert _counter(probe, 'decisions') == 2 and _counter(probe, 'live_view_errors') == 0
        assert node.alive()


def test_the_last_status_counts_the_decisions_made_after_the_last_tick(decoder_file):
    """On bag time a stopped /clock stops the diagnostics timer; the status the node sends as
    it stops counts every decision it published (up's summary reads it).

    The clock is held at 100 s: the timer ticks once when it jumps there, and never again.
    """
    path, _ = decoder_file
    t_ns = 100_000_000_000
    with Probe('interp_probe_last') as probe, NodeProcess('interpreter', params={
            'decoder_path': str(path), 'checkpoint_sha256': SHA, 'use_sim_time': True}) as node:
        probe.subscribe(Float32MultiArray, PROB, qos.DECISION)
        probe.subscribe(DiagnosticArray, DIAG, qos.DIAGNOSTICS)
        pub = probe.publisher(Float32MultiArray, '/monet/latent_decision', qos.DECISION)
        clock = probe.publisher(Clock, '/clock', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE))

        def on_bag_time():
            clock.publish(Clock(clock=conv.ns_to_stamp(t_ns)))
            status = [m for m in probe.messages(DIAG) for s in m.status
                      if s.name == 'interpreter']
            return bool(status) and conv.stamp_to_ns(status[-1].header.stamp) == t_ns
        assert probe.wait_for(on_bag_time, 30.0, poll=0.1), node.output
        _announce(probe, SHA)
        x, _, _ = _clusters(1, seed=3)
        deadline = time.monotonic() + 30.0
        while len(probe.messages(PROB)) < 3 and time.monotonic() < deadline:
            pub.publish(_latent(np.asarray(x[0], np.float32), t_ns))
            probe.wait_for(lambda: False, 0.2)
        assert len(probe.messages(PROB)) >= 3, node.output
        assert _counter(probe, 'decisions') < 3      # the timer sent nothing since the jump
        assert node.stop() == 0, node.output
        assert probe.wait_for(lambda: _counter(probe, 'decisions')
                              == len(probe.messages(PROB)), 10.0), \
            (_counter(probe, 'decisions'), len(probe.messages(PROB)), node.output)

"""The live Fig. 7 drawing core (interpret/live_view.py): layout, overlay, pairing by stamp."""
import math

import numpy as np
import pytest

from monet_ros.interpret.decoder import entropy as entropy_of
from monet_ros.interpret.live_view import (bench_call, CLASS_COLOURS, LivePairing, LiveView,
                                           LiveViewConfig, MAX_IMAGE_BYTES, parse_source,
                                           shade_colour, source_colour)
from monet_ros.sensors.preprocess import PreprocessConfig

CLASSES = ('ST', 'LT', 'RT', 'CA')
PRE = PreprocessConfig()
H, W = PRE.raw_height, PRE.raw_width
P = np.array([0.5, 0.25, 0.2, 0.05])


def _grey(value=128):
    return np.full((H, W), value, np.uint8)


def _draw(view=None, frame=None, saliency=None, p=P, **kw):
    view = view or LiveView(CLASSES)
    return view.draw(_grey() if frame is None else frame, saliency, p, entropy_of(p), **kw)


def test_output_is_the_crop_beside_the_panel_and_fits_shared_memory():
    """(240, 440 + 200, 3) uint8: the window the network sees at camera resolution, the panel
    to its right; small enough for Fast DDS's shared memory (larger best-effort images were
    mostly lost across processes).
    """
    cfg = LiveViewConfig()
    out = _draw(saliency=np.zeros((224, 224), np.uint8))
    assert out.shape == (PRE.crop_height, PRE.crop_width + cfg.side_width, 3)
    assert out.dtype == np.uint8 and LiveView(CLASSES).shape == out.shape
    assert out.nbytes <= MAX_IMAGE_BYTES < 512 * 1024


def test_the_view_is_the_crop_window_with_the_saliency_over_it():
    """A hot top-left quarter of the 224 px map is red on the crop's top-left, blue elsewhere.

    The map is the crop resized to a square, so it is stretched back over the 440x240 window;
    the pixels shown are the frame's inside the window (a frame brighter outside it changes
    nothing), and with no saliency they are the frame's own.
    """
    saliency = np.zeros((224, 224), np.uint8)
    saliency[:112, :112] = 255
    x, y, w, h = PRE.crop_x, PRE.crop_y, PRE.crop_width, PRE.crop_height
    frame = np.full((H, W), 250, np.uint8)
    frame[y:y + h, x:x + w] = 128
    out = _draw(frame=frame, saliency=saliency)
    hot = out[h // 4, w // 4 + 40].astype(int)           # inside the hot quarter
    cold = out[7 * h // 8 - 10, 7 * w // 8].astype(int)  # far from it
    assert hot[0] > hot[2] + 40, hot     # red over blue (JET: 0 blue, 255 red)
    assert cold[2] > cold[0] + 40, cold  # blue over red
    np.testing.assert_array_equal(out[:h, :w], _draw(frame=np.where(frame == 250, 0, frame)
                                                     .astype(np.uint8), saliency=saliency)[:h, :w])
    gradient = (np.arange(W)[None, :] + np.arange(H)[:, None]) % 256
    plain = _draw(frame=gradient.astype(np.uint8))
    # Below the badge and above the stamp: the frame's pixels, grey as they are.
    rows = slice(h // 2 - 20, h // 2 + 20)
    np.testing.assert_array_equal(plain[rows, :w, 0], gradient[y:y + h, x:x + w][rows])
    assert np.array_equal(plain[rows, :w, 0], plain[rows, :w, 2])


def test_float_saliency_equals_its_mono8_form():
    """A [0, 1] float map draws as the uint8 map the monet node would publish for it."""
    rng = np.random.default_rng(0)
    as_u8 = rng.integers(0, 256, (224, 224)).astype(np.uint8)
    a = _draw(saliency=as_u8)
    b = _draw(saliency=as_u8.astype(np.float32) / 255.0)
    np.testing.assert_array_equal(a, b)


def test_bars_are_proportional_to_the_probabilities():
    """Each class's bar (its colour, left half of the panel) is p times the full width."""
    p = np.array([0.6, 0.3, 0.1, 0.0])
    out = _draw(p=p)
    panel = out[:out.shape[0] // 2, PRE.crop_width:]      # the bars sit above the strip chart
    widths = []
    for k in range(len(CLASSES)):
        mask = np.all(panel == CLASS_COLOURS[k], axis=2)
        widths.append(int(mask.any(axis=0).sum()))
    assert widths[3] == 0 and widths[2] > 0
    assert widths[0] == pytest.approx(2 * widths[1], abs=2)
    assert widths[0] == pytest.approx(6 * widths[2], abs=6)


@pytest.mark.parametrize('source', ['monet', 'controller', 'none'])
def test_the_badge_has_the_source_colour(source):
    """Top-left badge in the source's colour: MoNet green, controller orange, none red."""
    out = _draw(source=source, reason='why')
    assert tuple(out[8, 8]) == source_colour(source)
    assert len({source_colour(s) for s in ('monet', 'controller', 'none')}) == 3


def test_strip_chart_shades_hand_overs():
    """Decisions driven by the controller are shaded in the strip chart; MoNet's are not."""
    shade = shade_colour('controller')
    view = LiveView(CLASSES)
    for _ in range(5):
        out = _draw(view, source='monet')
    assert not np.all(out[:, PRE.crop_width:] == shade, axis=2).any()
    for _ in range(5):
        out = _draw(view, source='controller')
    assert np.all(out[:, PRE.crop_width:] == shade, axis=2).any()
    assert view.history_length == 10


def test_history_is_bounded_and_drawing_is_deterministic():
    """The strip chart keeps ``history`` decisions; the same sequence draws the same images."""
    cfg = LiveViewConfig(history=5)
    a, b = LiveView(CLASSES, config=cfg), LiveView(CLASSES, config=cfg)
    rng = np.random.default_rng(1)
    for i in range(8):
        p = rng.dirichlet(np.ones(4))
        frame = rng.integers(0, 256, (H, W)).astype(np.uint8)
        sal = rng.integers(0, 256, (224, 224)).astype(np.uint8)
        kw = dict(source='controller' if i % 3 else 'monet', stamp_ns=10**18 + i)
        np.testing.assert_array_equal(a.draw(frame, sal, p, entropy_of(p), **kw),
                                      b.draw(frame, sal, p, entropy_of(p), **kw))
    assert a.history_length == 5


def test_missing_frame_and_saliency_still_draw_the_decision():
    """No frame: a black camera area (noted); no saliency: the plain window; bars as ever."""
    view = LiveView(CLASSES)
    out = view.draw(None, None, P, entropy_of(P))
    w, h = PRE.crop_width, PRE.crop_height
    assert out.shape == view.shape
    assert not out[h // 2:h - 30, w // 2].any()           # black, away from the text
    with_bars = _draw(saliency=None)
    np.testing.assert_array_equal(out[:, w:], with_bars[:, w:])
    assert list(with_bars[h // 2, w // 2]) == [128, 128, 128]   # the frame, no heat


@pytest.mark.parametrize('bad', ['frame_shape', 'frame_dtype', 'p_length', 'p_nan', 'entropy',
                                 'saliency_3d', 'saliency_nan'])
def test_bad_inputs_raise_clear_errors(bad):
    """Wrong frame size or type, probabilities, entropy or saliency: ValueError naming it."""
    view = LiveView(CLASSES)
    frame, sal, p, h = _grey(), np.zeros((224, 224), np.uint8), P, float(entropy_of(P))
    expect = {'frame_shape': 'frame', 'frame_dtype': 'frame', 'p_length': 'probabilities',
              'p_nan': 'probabilities', 'entropy': 'entropy', 'saliency_3d': 'saliency',
              'saliency_nan': 'saliency'}[bad]
    if bad == 'frame_shape':
        frame = np.zeros((240, 320), np.uint8)
    elif bad == 'frame_dtype':
        frame = frame.astype(np.float32)
    elif bad == 'p_length':
        p = P[:3]
    elif bad == 'p_nan':
        p = np.array([np.nan, 0.5, 0.25, 0.25])
    elif bad == 'entropy':
        h = math.nan
    elif bad == 'saliency_3d':
        sal = np.zeros((224, 224, 3), np.uint8)
    else:
        sal = np.full((224, 224), np.nan, np.float32)
    with pytest.raises(ValueError, match=expect):
        view.draw(frame, sal, p, h)


def test_config_and_classes_are_checked():
    with pytest.raises(ValueError, match='class'):
        LiveView(())
    with pytest.raises(ValueError, match='alpha'):
        LiveViewConfig(alpha=1.5)
    with pytest.raises(ValueError, match='bytes'):
        LiveView(CLASSES, config=LiveViewConfig(side_width=2000))
    with pytest.raises(ValueError, match='crop'):
        LiveView(CLASSES, config=LiveViewConfig(preprocess=PreprocessConfig(crop_x=400)))


@pytest.mark.parametrize('text, expected', [
    ('', ('monet', '')),
    ('monet', ('monet', '')),
    ('controller: entropy above 0.9 for 5 decisions', ('controller',
                                                       'entropy above 0.9 for 5 decisions')),
    ('none: controller stale (0.52 s old, limit 0.5 s): neutral',
     ('none', 'controller stale (0.52 s old, limit 0.5 s): neutral')),
    ('Controller (ttc 0.4 s)', ('controller', 'ttc 0.4 s')),
    ('{"source": "controller", "reason": "collision"}', ('controller', 'collision')),
])
def test_parse_source(text, expected):
    """The arbiter's 'source: reason' text, JSON, parentheses, a bare name; empty is MoNet."""
    assert parse_source(text) == expected


# ---- pairing by stamp ---------------------------------------------------------------------------
def test_a_decision_takes_the_frame_and_saliency_of_its_stamp():
    pairing = LivePairing(wait_ns=100)
    for s in (1, 2, 3):
        pairing.add_frame(s, f'frame{s}')
        pairing.add_saliency(s, f'sal{s}')
    (out,) = pairing.add_decision(2, 'd2', now_ns=0)
    assert (out.decision, out.stamp_ns, out.frame, out.saliency) == ('d2', 2, 'frame2', 'sal2')
    assert out.frame_exact and out.saliency_exact and not pairing.pending


def test_a_decision_waits_for_its_saliency_then_is_released_once():
    """The monet node publishes the latent first: the saliency completes the decision."""
    pairing = LivePairing(wait_ns=100)
    pairing.add_frame(5, 'frame5')
    pairing.add_saliency(4, 'sal4')
    assert pairing.add_decision(5, 'd5', now_ns=1000) == []
    assert pairing.pending and pairing.poll(1050) == []
    (out,) = pairing.add_saliency(5, 'sal5')
    assert (out.frame, out.saliency, out.saliency_exact) == ('frame5', 'sal5', True)
    assert pairing.poll(10**9) == [] and pairing.add_saliency(5, 'again') == []


def test_past_the_wait_the_most_recent_are_used():
    """No saliency for the stamp within the wait: the newest one, marked as not exact."""
    pairing = LivePairing(wait_ns=100)
    pairing.add_frame(7, 'frame7')
    pairing.add_saliency(6, 'sal6')
    assert pairing.add_decision(7, 'd7', now_ns=1000) == []
    assert pairing.poll(1099) == []
    (out,) = pairing.poll(1100)
    assert (out.frame, out.frame_exact, out.saliency, out.saliency_exact) == (
        'frame7', True, 'sal6', False)


def test_the_next_decision_releases_a_waiting_one_first():
    pairing = LivePairing(wait_ns=10**9)
    pairing.add_frame(1, 'frame1')
    assert pairing.add_decision(1, 'd1', now_ns=0) == []
    pairing.add_saliency(2, 'sal2')
    pairing.add_frame(2, 'frame2')
    first, second = pairing.add_decision(2, 'd2', now_ns=1)
    assert (first.decision, first.frame, first.saliency, first.saliency_exact) == (
        'd1', 'frame1', 'sal2', False)
    assert (second.decision, second.frame_exact, second.saliency_exact) == ('d2', True, True)


def test_unstamped_decisions_and_empty_buffers():
    """A decision without a stamp goes at once with the newest; with nothing buffered, None."""
    pairing = LivePairing()
    (out,) = pairing.add_decision(None, 'd', now_ns=0)
    assert out.frame is None and out.saliency is None and not out.frame_exact
    pairing.add_frame(3, 'frame3')
    (out,) = pairing.add_decision(None, 'd', now_ns=0)
    assert out.frame == 'frame3' and out.stamp_ns is None


def test_buffers_keep_only_the_last_frames():
    pairing = LivePairing(capacity=3, wait_ns=0)
    for s in range(10):
        pairing.add_frame(s, f'frame{s}')
        pairing.add_saliency(s, f'sal{s}')
    assert pairing.add_decision(2, 'old', now_ns=0) == []
    (out,) = pairing.poll(0)
    assert out.frame == 'frame9' and not out.frame_exact
    with pytest.raises(ValueError):
        LivePairing(capacity=0)


def test_bench_call_draws_prepared_decisions():
    """The function ``monet-ros bench`` times: one live view per call, reproducible by seed."""
    a, b = bench_call(count=4, seed=3), bench_call(count=4, seed=3)
    for i in range(6):
        img = a(i)
        assert img.shape == LiveView(CLASSES).shape and img.dtype == np.uint8
        np.testing.assert_array_equal(img, b(i))
    assert not np.array_equal(bench_call(count=4, seed=4)(0), bench_call(count=4, seed=3)(0))

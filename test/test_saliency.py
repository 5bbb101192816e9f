"""Saliency (Eq. 9) on hand-built attention matrices: hot-spot position, flat maps, helpers."""
import cv2
import numpy as np
import pytest

from monet_ros.interpret.saliency import overlay, saliency_maps, to_mono8, token_weights


def attention_on(token, num_tokens=36):
    """Every query puts all its attention on key ``token``: A[:, token] = 1."""
    a = np.zeros((num_tokens, num_tokens), dtype=np.float32)
    a[:, token] = 1.0
    return a


def test_token_weights_average_over_queries():
    """A_bar[j] is the mean of column j (the mean over rows / queries), not of row j."""
    rng = np.random.default_rng(0)
    a = rng.random((3, 36, 36)).astype(np.float32)
    a /= a.sum(axis=-1, keepdims=True)  # row-stochastic, as a softmax over keys is
    w = token_weights(a)
    assert w.shape == (3, 36)
    np.testing.assert_allclose(w[1, 7], a[1, :, 7].mean(), rtol=1e-6)
    # Row-stochastic A: the column means sum to 1.
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-5)
    # All queries on key 7 -> weight 1 on token 7; a row-wise mean would give a flat 1/36.
    np.testing.assert_array_equal(token_weights(attention_on(7)), np.eye(36)[7])


@pytest.mark.parametrize('token', [0, 5, 7, 20, 30, 35])
def test_hot_spot_lies_in_the_tokens_cell(token):
    """One attended token -> the map's maximum is inside that token's 1/6 x 1/6 image cell."""
    s = saliency_maps(attention_on(token))
    assert s.shape == (224, 224) and s.dtype == np.float32
    assert s.min() == 0.0 and s.max() == 1.0
    row, col = divmod(token, 6)  # tokens are the 6x6 feature map in row-major order
    r, c = np.unravel_index(np.argmax(s), s.shape)
    cell = 224 / 6
    assert row * cell <= r < (row + 1) * cell
    assert col * cell <= c < (col + 1) * cell
    # Far from the cell (more than one cell away) nothing is lit.
    rr, cc = np.mgrid[0:224, 0:224]
    far = ((np.abs(rr - (row + 0.5) * cell) > 1.6 * cell)
           | (np.abs(cc - (col + 0.5) * cell) > 1.6 * cell))
    assert np.all(s[far] == 0.0)


def test_uniform_attention_gives_a_flat_map():
    """Uniform attention has no region that stands out: a flat map under every mode."""
    a = np.full((2, 36, 36), 1.0 / 36, dtype=np.float32)
    for mode, level in (('minmax', 0.0), ('max', 1.0)):
        s = saliency_maps(a, normalise=mode)
        assert s.shape == (2, 224, 224)
        np.testing.assert_array_equal(s, level)
    np.testing.assert_array_equal(saliency_maps(np.zeros((36, 36)), normalise='max'), 0.0)
    raw = saliency_maps(a, normalise='none')
    np.testing.assert_allclose(raw, 1.0 / 36, rtol=1e-5)


def test_normalisation_is_per_frame_and_modes_differ():
    """Each frame is scaled on its own; 'max' keeps the floor that 'minmax' removes."""
    a = np.stack([attention_on(3) * 10.0, attention_on(20)])
    s = saliency_maps(a)
    assert s[0].max() == 1.0 and s[1].max() == 1.0
    w = np.full((1, 36, 36), 1.0, dtype=np.float32)
    w[0, :, 0] = 3.0  # token 0: 3x the others
    by_max = saliency_maps(w, normalise='max')[0]
    by_minmax = saliency_maps(w, normalise='minmax')[0]
    np.testing.assert_allclose(by_max.min(), 1.0 / 3.0, rtol=1e-5)
    assert by_minmax.min() == 0.0
    assert by_max.max() == pytest.approx(1.0) and by_minmax.max() == pytest.approx(1.0)


def test_other_grid_sizes_and_torch_input():
    """T = 16 (4x4) at another output size; torch tensors are accepted."""
    s = saliency_maps(attention_on(15, 16), size=64)
    r, c = np.unravel_index(np.argmax(s), s.shape)
    assert r >= 48 and c >= 48  # token 15 is the bottom-right cell of 4x4
    import torch
    t = torch.from_numpy(attention_on(7))
    np.testing.assert_array_equal(saliency_maps(t), saliency_maps(attention_on(7)))


@pytest.mark.parametrize('bad, message', [
    (np.zeros((35, 35)), 'square grid'),
    (np.zeros((36, 35)), 'square'),
    (np.zeros(36), r'\(T, T\)'),
    (np.full((36, 36), np.nan), 'non-finite'),
])
def test_bad_attention_is_refused(bad, message):
    """Wrong shapes and non-finite values fail with a clear message."""
    with pytest.raises(ValueError, match=message):
        saliency_maps(bad)


def test_bad_mode_and_size():
    """Unknown normalisation modes and empty sizes are refused."""
    with pytest.raises(ValueError, match='normalise'):
        saliency_maps(attention_on(0), normalise='softmax')
    with pytest.raises(ValueError, match='size'):
        saliency_maps(attention_on(0), size=0)


def test_to_mono8_known_values():
    """0 -> 0, 1 -> 255, 0.5 -> 128 (rounded), out-of-range clipped; NaN refused."""
    m = to_mono8(np.array([[0.0, 1.0], [0.5, 2.0]]))
    assert m.dtype == np.uint8
    np.testing.assert_array_equal(m, [[0, 255], [128, 255]])
    with pytest.raises(ValueError, match='non-finite'):
        to_mono8(np.array([np.nan]))


def test_overlay_blends_heat_over_the_image():
    """alpha = 0 gives the image, alpha = 1 the colour-mapped heat; float [-1, 1] input works."""
    gray = np.full((224, 224), 100, dtype=np.uint8)
    s = saliency_maps(attention_on(0))
    plain = overlay(gray, s, alpha=0.0)
    assert plain.shape == (224, 224, 3) and plain.dtype == np.uint8
    np.testing.assert_array_equal(plain, 100)
    heat = overlay(gray, s, alpha=1.0)
    hot_bgr = cv2.applyColorMap(np.array([[255]], dtype=np.uint8), cv2.COLORMAP_JET)[0, 0]
    r, c = np.unravel_index(np.argmax(s), s.shape)
    np.testing.assert_array_equal(heat[r, c], hot_bgr[::-1])  # RGB out
    # The model's float scale: -1 -> 0 and 1 -> 255; a smaller saliency map is resized.
    img = np.full((50, 80), -1.0, dtype=np.float32)
    img[:, 40:] = 1.0
    out = overlay(img, np.zeros((6, 6)), alpha=0.0)
    assert out.shape == (50, 80, 3)
    assert out[0, 0, 0] == 0 and out[0, 79, 0] == 255
    with pytest.raises(ValueError, match='alpha'):
        overlay(gray, s, alpha=1.5)
    with pytest.raises(ValueError, match='image'):
        overlay(np.zeros((4, 4, 2), dtype=np.uint8), s)

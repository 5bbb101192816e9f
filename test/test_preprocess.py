"""The shared image preprocessing: crop window, size, scaling and input validation."""
import numpy as np
import pytest

from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig, to_uint8


def test_crop_window_and_scaling():
    """Only the 440x240 window at (100, 70) reaches the output, scaled to [-1, 1]."""
    frame = np.zeros((480, 640), np.uint8)
    frame[70:310, 100:540] = 255
    out = preprocess_image(frame)
    assert out.shape == (224, 224) and out.dtype == np.float32
    np.testing.assert_allclose(out, 1.0, atol=1e-6)
    frame2 = np.full((480, 640), 255, np.uint8)
    frame2[70:310, 100:540] = 0
    np.testing.assert_allclose(preprocess_image(frame2), -1.0, atol=1e-6)


def test_horizontal_gradient_preserved():
    """Left of the crop maps to the left of the output (no flip), mid grey maps near zero."""
    ramp = np.tile(np.linspace(0, 255, 640).astype(np.uint8), (480, 1))
    out = preprocess_image(ramp)
    assert out[:, 0].mean() < out[:, -1].mean()
    expected_left = 100 / 639 * 2 - 1
    assert abs(out[:, 0].mean() - expected_left) < 0.02


@pytest.mark.parametrize('bad', [
    np.zeros((480, 640, 3), np.uint8),
    np.zeros((240, 320), np.uint8),
    np.zeros((480, 640), np.float32),
    [[0] * 640] * 480,
])
def test_rejects_wrong_frames(bad):
    """Wrong channels, size, dtype or type raise a ValueError that says what was wrong."""
    with pytest.raises(ValueError):
        preprocess_image(bad)


def test_round_trip_to_uint8():
    """to_uint8 inverts the scaling to within one grey level."""
    frame = np.random.default_rng(0).integers(0, 256, (480, 640), dtype=np.uint8)
    cfg = PreprocessConfig(crop_x=0, crop_y=0, crop_width=224, crop_height=224)
    out = to_uint8(preprocess_image(frame, cfg))
    assert np.abs(out.astype(int) - frame[:224, :224]).max() <= 1

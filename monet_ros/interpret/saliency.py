"""Perceptual saliency (paper Eq. 9): perception attention -> per-token weights -> image-size map.

Plus the two helpers a node and a figure need: a mono8 image and a camera-image overlay.
"""
import math

import cv2
import numpy as np

from monet_ros.model.arrays import as_numpy

NORMALISE_MODES = ('minmax', 'max', 'none')


def token_weights(attention):
    """Return the per-token weights of Eq. 9: the mean of ``A`` over its rows (the query axis).

    ``attention`` is (T, T) or (B, T, T) with rows = queries and columns = keys, so the result
    ``A_bar[j] = mean_i A[i, j]`` says how much token ``j`` is attended to on average. The
    result is (T,) or (B, T), float32. Torch tensors are accepted.
    """
    a = as_numpy(attention)
    if a.ndim not in (2, 3):
        raise ValueError(f'attention must be (T, T) or (B, T, T), got shape {a.shape}')
    if a.shape[-1] != a.shape[-2]:
        raise ValueError(f'attention must be square in its last two axes, got shape {a.shape}')
    if a.shape[-1] == 0:
        raise ValueError('attention has no tokens')
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f'attention must be real-valued, got dtype {a.dtype}')
    a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)):
        raise ValueError('attention contains non-finite values')
    return a.mean(axis=-2)


def grid_side(num_tokens):
    """Return ``h`` with ``h * h == num_tokens`` (6 for the paper's 36 tokens), else raise."""
    side = math.isqrt(int(num_tokens))
    if side * side != num_tokens:
        raise ValueError(f'{num_tokens} tokens do not form a square grid (expected e.g. 36 = 6x6)')
    return side


def _normalise(maps, mode):
    """Scale each (H, W) map of ``maps`` (B, H, W) into [0, 1] according to ``mode``."""
    if mode == 'none':
        return maps
    flat = maps.reshape(maps.shape[0], -1)
    hi = flat.max(axis=1)
    if mode == 'minmax':
        lo = flat.min(axis=1)
    else:
        lo = np.zeros_like(hi)
    span = hi - lo
    # A zero span (flat minmax frame, all-zero max frame) maps to zeros instead of dividing by 0.
    safe = np.where(span > 0, span, 1.0)
    out = (maps - lo[:, None, None]) / safe[:, None, None]
    out[span <= 0] = 0.0
    return np.clip(out, 0.0, 1.0)


def saliency_maps(attention, *, size=224, normalise='minmax'):
    """Turn perception attention into saliency maps at the model's input size.

    ``attention`` (T, T) or (B, T, T), T a perfect square (36 = 6x6 at the paper size) ->
    token weights (Eq. 9) -> (B, h, h) grid in row-major token order -> bilinear upsampling
    (OpenCV ``INTER_LINEAR``) to ``size`` x ``size`` -> per-frame normalisation. Returns float32
    (B, size, size), or (size, size) for a single (T, T) matrix.

    ``normalise``: ``'minmax'`` (default) maps each frame's minimum to 0 and maximum to 1;
    ``'max'`` divides by the frame's maximum (attention weights are non-negative, so the
    result is in [0, 1] and a near-uniform attention stays near-flat instead of being
    stretched to full contrast); ``'none'`` keeps the raw mean attention weights. A perfectly
    flat frame (uniform attention) stays flat: all zeros under ``'minmax'``, all ones under
    ``'max'`` (all zeros if the weights are all zero).
    """
    if normalise not in NORMALISE_MODES:
        raise ValueError(f'normalise must be one of {NORMALISE_MODES}, got {normalise!r}')
    size = int(size)
    if size < 1:
        raise ValueError(f'size must be >= 1, got {size}')
    weights = token_weights(attention)
    single = weights.ndim == 1
    if single:
        weights = weights[None]
    side = grid_side(weights.shape[1])
    if normalise == 'max' and np.any(weights < 0):
        raise ValueError("normalise='max' needs non-negative attention weights")
    grids = weights.reshape(weights.shape[0], side, side)  # (B, T) -> (B, h, h)
    # Bilinear interpolation is a convex combination of grid values, so each map keeps its
    # grid's range and normalising after upsampling equals normalising the grid.
    maps = np.stack([cv2.resize(g, (size, size), interpolation=cv2.INTER_LINEAR)
                     for g in grids]).astype(np.float32)
    maps = _normalise(maps, normalise)
    return maps[0] if single else maps


def to_mono8(saliency):
    """Return a [0, 1] saliency map (any shape) as uint8 0..255 (``sensor_msgs/Image`` mono8)."""
    s = as_numpy(saliency).astype(np.float32)
    if not np.all(np.isfinite(s)):
        raise ValueError('saliency contains non-finite values')
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


def _image_to_rgb8(image):
    """Return ``image`` as (H, W, 3) uint8 RGB; floats are taken as the model's [-1, 1] scale."""
    img = as_numpy(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f'image must be (H, W), (H, W, 1) or (H, W, 3), got shape {img.shape}')
    if img.dtype != np.uint8:
        if not np.issubdtype(img.dtype, np.floating):
            raise ValueError(f'image must be uint8 or float in [-1, 1], got dtype {img.dtype}')
        if not np.all(np.isfinite(img)):
            raise ValueError('image contains non-finite values')
        # The inverse of preprocess_image's scaling: [-1, 1] -> 0..255.
        img = np.clip((img.astype(np.float32) + 1.0) * 127.5 + 0.5, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)  # (H, W) -> (H, W, 3)
    return img


def overlay(image, saliency, *, alpha=0.5, colormap=cv2.COLORMAP_JET):
    """Blend a saliency heat map over a camera image for figures; returns (H, W, 3) uint8 RGB.

    ``image``: uint8 grayscale (H, W) / RGB (H, W, 3), or a float image in the model's [-1, 1]
    scale (the output of ``preprocess_image``). ``saliency``: (h, w) in [0, 1], resized
    bilinearly to the image size when it differs. ``alpha`` is the heat map's weight.
    """
    if not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f'alpha must be in [0, 1], got {alpha}')
    rgb = _image_to_rgb8(image)
    s = as_numpy(saliency).astype(np.float32)
    if s.ndim != 2:
        raise ValueError(f'saliency must be one (H, W) map, got shape {s.shape}')
    height, width = rgb.shape[:2]
    if s.shape != (height, width):
        s = cv2.resize(s, (width, height), interpolation=cv2.INTER_LINEAR)
    heat_bgr = cv2.applyColorMap(to_mono8(s), colormap)
    heat = cv2.cvtColor(heat_bgr, cv2.COLOR_BGR2RGB)
    blended = (1.0 - alpha) * rgb.astype(np.float32) + alpha * heat.astype(np.float32)
    return np.clip(np.rint(blended), 0, 255).astype(np.uint8)


def saliency_mono8(attention, size):
    """Return the saliency map (Eq. 9) of one (T, T) attention at ``size`` px as (S, S) uint8."""
    return to_mono8(saliency_maps(attention, size=size))

"""The one image-preprocessing function, shared by inference, dataset export and the simulator.

MONET_SPEC: crop a 440x240 window whose top-left corner is (x=100, y=70) from the 640x480
grayscale frame, resize it to 224x224, scale to [-1, 1].
"""
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PreprocessConfig:
    """Crop window (x, y, width, height) in the raw frame and the model's input size."""

    crop_x: int = 100
    crop_y: int = 70
    crop_width: int = 440
    crop_height: int = 240
    raw_width: int = 640
    raw_height: int = 480
    output_size: int = 224


def check_frame(frame, cfg=PreprocessConfig()):
    """Raise ValueError unless ``frame`` is a raw (H, W) uint8 frame of the configured size."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f'frame must be a numpy array, got {type(frame).__name__}')
    if frame.ndim != 2:
        raise ValueError(f'frame must be single-channel (H, W), got shape {frame.shape}')
    if frame.dtype != np.uint8:
        raise ValueError(f'frame must be uint8, got {frame.dtype}')
    if frame.shape != (cfg.raw_height, cfg.raw_width):
        raise ValueError(f'frame must be {cfg.raw_height}x{cfg.raw_width} (HxW), '
                         f'got {frame.shape[0]}x{frame.shape[1]}')


def preprocess_image(frame, cfg=PreprocessConfig()):
    """Turn a raw (480, 640) uint8 grayscale frame into a (224, 224) float32 array in [-1, 1]."""
    check_frame(frame, cfg)
    crop = frame[cfg.crop_y:cfg.crop_y + cfg.crop_height,
                 cfg.crop_x:cfg.crop_x + cfg.crop_width]
    # INTER_AREA averages when shrinking, so the result does not alias across the crop.
    resized = cv2.resize(crop, (cfg.output_size, cfg.output_size), interpolation=cv2.INTER_AREA)
    return to_model_range(resized)


def to_model_range(resized):
    """Scale an (S, S) uint8 crop, already resized to the model's input, to float32 [-1, 1]."""
    return resized.astype(np.float32) * (2.0 / 255.0) - 1.0


def to_uint8(image):
    """Inverse scaling: a [-1, 1] float image back to uint8 (for figures and saliency overlays)."""
    return np.clip((np.asarray(image, dtype=np.float32) + 1.0) * 127.5 + 0.5, 0, 255).astype(
        np.uint8)

"""Load-time augmentation: random horizontal image shift with a matching steering correction.

Bojarski et al. 2016 (paper appendix): a camera displaced sideways sees the road shifted the
other way, so a shifted frame is labelled with the steering that brings the car back.

Sign convention (steering + = left, REP-103). A shift of ``dx > 0`` pixels moves the image
content to the right (column ``x`` shows what column ``x - dx`` showed). Seeing the road
further to the right is what the camera sees when the car sits to the left of its usual line
(or is yawed left), so the recovering command turns right: the label becomes
``steer - steer_per_px * dx``. A shift to the left (``dx < 0``) adds left steering.
"""
from dataclasses import dataclass

import numpy as np


@dataclass
class AugmentConfig:
    """Which samples are shifted, by how much, and the pixel-to-steering gain."""

    enabled: bool = True
    # Chance that an eligible (near-straight) sample is shifted at all.
    probability: float = 0.5
    # Shift magnitude range in pixels of the stored model-input image; the sign is random.
    # The authors shift by 50-100 px; the image they shifted is not stated, so the px are ours.
    min_shift_px: int = 50
    max_shift_px: int = 100
    # Normalised steering per pixel of shift. A guess until calibrated on the car: 100 px of a
    # 224 px image (about 45 % of the view) maps to 0.4 of full steering lock.
    steer_per_px: float = 0.004
    # Only samples with |steering| <= this are shifted (the authors: near-straight only).
    straight_threshold: float = 0.1

    def __post_init__(self):
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f'augment.probability must be in [0, 1], got {self.probability}')
        if not 0 <= self.min_shift_px <= self.max_shift_px:
            raise ValueError('augment: need 0 <= min_shift_px <= max_shift_px, got '
                             f'{self.min_shift_px}, {self.max_shift_px}')
        if self.steer_per_px < 0:
            raise ValueError('augment.steer_per_px must be >= 0 (the sign is fixed by the '
                             'convention in augment.py)')
        if self.straight_threshold < 0:
            raise ValueError('augment.straight_threshold must be >= 0')


def shift_image(image, dx):
    """Shift ``image`` (..., H, W) right by ``dx`` px (left if negative), replicating the edge.

    Edge replication keeps the vacated columns plausible (a constant fill would add a hard
    vertical line the network could learn to read the shift from).
    """
    image = np.asarray(image)
    dx = int(dx)
    width = image.shape[-1]
    if abs(dx) >= width:
        raise ValueError(f'shift {dx} px does not fit an image {width} px wide')
    if dx == 0:
        return image.copy()
    out = np.empty_like(image)
    if dx > 0:
        out[..., dx:] = image[..., :width - dx]
        out[..., :dx] = image[..., :1]
    else:
        out[..., :width + dx] = image[..., -dx:]
        out[..., width + dx:] = image[..., -1:]
    return out


def corrected_steering(steer, dx, steer_per_px):
    """Steering label for a frame shifted by ``dx`` px (see the module docstring), in [-1, 1]."""
    return float(np.clip(steer - steer_per_px * dx, -1.0, 1.0))


class ShiftAugment:
    """Callable ``(image, action, rng) -> (image, action, dx)`` applying :class:`AugmentConfig`.

    The caller passes the generator, so a sample's augmentation depends only on the seed, the
    epoch and the sample index (reproducible across workers, ranks and resumed runs).
    """

    def __init__(self, cfg):
        self.cfg = cfg

    def draw_shift(self, steer, rng, width):
        """Return the shift in px for a sample with steering ``steer`` (0 = leave it alone)."""
        cfg = self.cfg
        if not cfg.enabled or abs(steer) > cfg.straight_threshold:
            return 0
        if cfg.max_shift_px >= width:
            raise ValueError(f'augment.max_shift_px={cfg.max_shift_px} does not fit an image '
                             f'{width} px wide')
        if rng.random() >= cfg.probability:
            return 0
        magnitude = int(rng.integers(cfg.min_shift_px, cfg.max_shift_px + 1))
        return magnitude if rng.random() < 0.5 else -magnitude

    def __call__(self, image, action, rng):
        """Shift ``image`` (C, H, W) and correct ``action`` [steer, throttle] (a new action)."""
        action = np.array(action, dtype=np.float32)
        dx = self.draw_shift(float(action[0]), rng, np.shape(image)[-1])
        if dx == 0:
            return image, action, 0
        action[0] = corrected_steering(float(action[0]), dx, self.cfg.steer_per_px)
        return shift_image(image, dx), action, dx

"""Checkpoints: a plain versioned dict, saved atomically, loaded without running code.

Keys: version, model (state_dict), model_cfg (plain dict), train_cfg, optimizer, scheduler,
step, metrics, versions (monet_ros, torch, python), plus optional extras (rng, world_size).
Loading uses ``torch.load(weights_only=True)``: tensors and plain containers only, no pickle
code is run; every failure is one CheckpointError line naming the file.
"""
import os
import pathlib
import platform
import tempfile

import torch

import monet_ros
from monet_ros import configio
from monet_ros.hashing import file_sha256

CHECKPOINT_VERSION = 1
REQUIRED_KEYS = ('version', 'model', 'model_cfg', 'step')


class CheckpointError(RuntimeError):
    """A checkpoint file that is missing, foreign, of an unknown version or tampered with."""


def software_versions():
    """Versions recorded in every checkpoint (what produced it)."""
    # str(): torch.__version__ is a TorchVersion, which weights_only loading refuses.
    return {'monet_ros': monet_ros.__version__, 'torch': str(torch.__version__),
            'python': platform.python_version()}


def make_checkpoint(*, model, model_cfg, train_cfg=None, optimizer=None, scheduler=None,
                    step=0, metrics=None, **extra):
    """Assemble the checkpoint dict; dataclass configs become plain dicts."""
    def plain(cfg):
        if cfg is None or isinstance(cfg, dict):
            return cfg
        return configio.to_dict(cfg)
    ckpt = {
        'version': CHECKPOINT_VERSION,
        # Contiguous whatever layout the model trained in (TrainConfig.memory_format): the
        # same bytes for the same weights.
        'model': {k: v.detach().cpu().clone(memory_format=torch.contiguous_format)
                  for k, v in model.state_dict().items()},
        'model_cfg': plain(model_cfg),
        'train_cfg': plain(train_cfg),
        'optimizer': optimizer.state_dict() if optimizer is not None else None,
        'scheduler': scheduler.state_dict() if scheduler is not None else None,
        'step': int(step),
        'metrics': dict(metrics or {}),
        'versions': software_versions(),
    }
    ckpt.update(extra)
    return ckpt


def strip_training_state(ckpt):
    """Drop optimizer, scheduler and RNG state from ``ckpt`` (in place; returned): a file to ship.

    Such a checkpoint still loads for inference and fine-tuning (init_checkpoint), not --resume.
    """
    for key in ('optimizer', 'scheduler', 'rng'):
        ckpt[key] = None
    return ckpt


def save_checkpoint(ckpt, path):
    """Write ``ckpt`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            torch.save(ckpt, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _first_line(exc):
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    for line in lines:
        # weights_only refusals bury the reason ("Unsupported global: ...") mid-message.
        if 'WeightsUnpickler error:' in line:
            return line.split('WeightsUnpickler error:', 1)[1].strip().split('. ')[0][:200]
    return (lines[0] if lines else type(exc).__name__)[:200]


def load_checkpoint(path, expected_sha256=None, map_location='cpu'):
    """Load and validate a checkpoint dict; refuse a SHA-256 mismatch when one is expected."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f'{path}: checkpoint file not found')
    if expected_sha256 is not None:
        try:
            actual = file_sha256(path)
        except OSError as exc:
            raise CheckpointError(f'{path}: unreadable ({_first_line(exc)})') from None
        if actual.lower() != str(expected_sha256).strip().lower():
            raise CheckpointError(f'{path}: SHA-256 {actual} does not match the expected '
                                  f'{expected_sha256}; refusing to load it')
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except OSError as exc:
        raise CheckpointError(f'{path}: unreadable ({_first_line(exc)})') from None
    except Exception as exc:  # torch raises several unrelated types for foreign files
        raise CheckpointError(f'{path}: not a monet_ros checkpoint ({type(exc).__name__}: '
                              f'{_first_line(exc)})') from None
    if not isinstance(ckpt, dict) or 'version' not in ckpt:
        raise CheckpointError(f'{path}: not a monet_ros checkpoint (no version key)')
    if ckpt['version'] != CHECKPOINT_VERSION:
        raise CheckpointError(f'{path}: checkpoint version {ckpt["version"]!r} is not supported '
                              f'(this code reads version {CHECKPOINT_VERSION})')
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f'{path}: checkpoint lacks {missing}')
    return ckpt


def model_config_of(ckpt, path='checkpoint'):
    """Rebuild the ModelConfig stored in ``ckpt``."""
    from monet_ros.model.config import ModelConfig
    try:
        return configio.from_dict(ModelConfig, ckpt['model_cfg'])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f'{path}: model_cfg does not fit ModelConfig '
                              f'({_first_line(exc)})') from None


def load_model(path, expected_sha256=None):
    """Return ``(model, ckpt)``: the network rebuilt from model_cfg with the stored weights.

    The model is on the CPU in eval mode.
    """
    from monet_ros.model.network import build_model
    ckpt = load_checkpoint(path, expected_sha256)
    model = build_model(model_config_of(ckpt, path))
    try:
        model.load_state_dict(ckpt['model'])
    except RuntimeError as exc:
        raise CheckpointError(f'{path}: weights do not fit the stored model_cfg '
                              f'({_first_line(exc)})') from None
    model.eval()
    return model, ckpt

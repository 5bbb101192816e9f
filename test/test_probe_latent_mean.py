"""tools/probe_latent_mean.py: the held-out scores, and the mean-moved checkpoint it writes."""
import importlib.util
import json
import pathlib

import numpy as np
import pytest
import torch

from monet_ros.model.checkpoint import load_model, make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.network import build_model
from monet_ros.training.shards import ShardDataset, ShardWriter

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = dict(image_size=96, cnn_channels=8, map_feature_dim=8, planning_token_dim=8,
            attn_dim=8, latent_dim=4, control_pre_hidden=(16,))
NAMES = ['ST', 'SI', 'LT', 'RT', 'CA']


def _probe():
    spec = importlib.util.spec_from_file_location('probe', ROOT / 'tools' / 'probe_latent_mean.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _shards(path, n, seed):
    rng = np.random.default_rng(seed)
    with ShardWriter(path, image_size=96, task_names=NAMES) as w:
        w.append_batch('train', images=rng.integers(0, 256, (n, 96, 96), dtype=np.uint8),
                       maps=rng.integers(0, 256, (n, 64, 64, 3), dtype=np.uint8),
                       actions=rng.uniform(-1, 1, (n, 2)).astype(np.float32),
                       stamps=np.arange(n, dtype=np.int64) * 83_000_000,
                       tasks=np.tile(np.array([0, 1, 2, 3, 4], dtype=np.int8), n // 5))
    return path


def _actions_and_hd(model, data):
    images = torch.stack([data[i]['image'] for i in range(len(data))])
    maps = torch.stack([data[i]['map'] for i in range(len(data))])
    with torch.no_grad():
        out = model.eval()(images, maps)
    return out.action, out.latent_decision


def test_written_checkpoint_drives_the_same_with_h_d_centred(tmp_path):
    """--write: same actions to 1e-6, h_d's training mean 0; --out holds both scores."""
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY)
    model = build_model(cfg)
    save_checkpoint(make_checkpoint(model=model, model_cfg=cfg, step=7), tmp_path / 'in.pt')
    train = _shards(tmp_path / 'train', 40, 1)
    held = _shards(tmp_path / 'held', 30, 2)
    rc = _probe().main([str(tmp_path / 'in.pt'), '--data', str(train), '--heldout', str(held),
                        '--frames', '30', '--mean-frames', '40', '--out',
                        str(tmp_path / 'probe.json'), '--write', str(tmp_path / 'out.pt')])
    assert rc == 0
    figures = json.loads((tmp_path / 'probe.json').read_text())
    assert set(figures) >= {'as it is', 'mean moved', 'max_action_change'}
    assert figures['max_action_change'] < 1e-5
    moved, ckpt = load_model(tmp_path / 'out.pt')
    assert ckpt['step'] == 7 and ckpt['optimizer'] is None
    assert len(ckpt['latent_mean_moved']['mean']) == cfg.latent_dim
    base_actions, base_hd = _actions_and_hd(model, ShardDataset(train))
    actions, hd = _actions_and_hd(moved, ShardDataset(train))
    torch.testing.assert_close(actions, base_actions, rtol=0, atol=1e-6)
    torch.testing.assert_close(hd.mean(dim=0), torch.zeros(cfg.latent_dim), rtol=0, atol=1e-5)
    assert float((base_hd.mean(dim=0)).abs().max()) > 1e-3  # there was a mean to move

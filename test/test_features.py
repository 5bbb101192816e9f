"""Feature extraction for the decoder and the RSM analysis, and its CLI."""
import numpy as np
import pytest
import torch

from monet_ros import cli
from monet_ros.interpret.features import extract_features, similarity_table
from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.network import build_model
from monet_ros.training.shards import ShardDataset, ShardWriter

TASKS = ('ST', 'SI', 'LT', 'RT', 'CA')
TINY = ModelConfig(image_size=96, cnn_channels=8, planning_token_dim=8, attn_dim=8,
                   control_pre_hidden=(16, 16))


@pytest.fixture
def shard_dir(tmp_path):
    rng = np.random.default_rng(0)
    out = tmp_path / 'ds'
    with ShardWriter(out, image_size=96, task_names=list(TASKS)) as w:
        for i in range(40):
            w.append('val', image=rng.integers(0, 256, (96, 96), dtype=np.uint8),
                     topology_map=rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
                     action=np.array([0.1 * (i % 3 - 1), 0.5], np.float32), stamp=i,
                     task=i % 5)
            w.append('train', image=np.zeros((96, 96), np.uint8),
                     topology_map=np.zeros((64, 64, 3), np.uint8),
                     action=np.zeros(2, np.float32), stamp=i, task=0)
    return out


def test_extract_matches_the_forward_and_keeps_labels(shard_dir):
    """Features equal a direct forward pass, in dataset order, with the stored task labels."""
    torch.manual_seed(0)
    model = build_model(TINY).eval()
    ds = ShardDataset(shard_dir, 'val')
    feats = extract_features(model, ds, batch_size=16, threads=1)
    assert feats['latent_decision'].shape == (40, TINY.latent_dim)
    assert feats['z_p'].shape == (40, TINY.fusion_dim)
    np.testing.assert_array_equal(feats['task'], np.arange(40) % 5)
    with torch.no_grad():
        s = ds[7]
        out = model(s['image'][None], s['map'][None])
    np.testing.assert_allclose(feats['latent_decision'][7], out.latent_decision[0].numpy(),
                               rtol=1e-5, atol=1e-6)
    limited = extract_features(model, ds, batch_size=16, limit=5, threads=1)
    np.testing.assert_array_equal(limited['task'], np.array([0, 9, 19, 29, 39]) % 5)


def test_similarity_table_merges_si_into_st():
    """Orthogonal class features score 4e/(e+3); random ones score near the uniform 1.0."""
    rng = np.random.default_rng(1)
    task_ids = np.repeat(np.arange(5), 20)
    centres = np.eye(4)[[0, 0, 1, 2, 3]]  # SI shares ST's direction: merged, still one class
    h = centres[task_ids] + 0.05 * rng.standard_normal((100, 4))
    res = similarity_table({'latent_decision': h, 'z_p': rng.standard_normal((100, 4))},
                           task_ids, TASKS)
    assert tuple(res['latent_decision'].classes) == ('ST', 'LT', 'RT', 'CA')
    # Orthogonal classes: each row's softmax puts e / (e + 3) on the diagonal.
    assert res['latent_decision'].score == pytest.approx(4 * np.e / (np.e + 3), abs=0.02)
    assert abs(res['z_p'].score - 1.0) < 0.2


@pytest.mark.slow
def test_cli_writes_npz_and_fit_decoder_reads_it(shard_dir, tmp_path, capsys):
    """extract-features -> .npz -> fit-decoder works end to end."""
    torch.manual_seed(0)
    model = build_model(TINY)
    ckpt = tmp_path / 'm.pt'
    save_checkpoint(make_checkpoint(model=model, model_cfg=TINY), ckpt)
    npz = tmp_path / 'f.npz'
    assert cli.main(['extract-features', str(ckpt), '--data', str(shard_dir), '--out',
                     str(npz), '--threads', '1']) == 0
    assert 'similarity score of latent_decision' in capsys.readouterr().out
    data = np.load(npz)
    assert list(data['task_names']) == list(TASKS) and data['latent_decision'].shape[0] == 40
    assert cli.main(['fit-decoder', '--features', str(npz), '--checkpoint', str(ckpt),
                     '--out', str(tmp_path / 'd.json'), '--folds', '2']) == 0
    assert cli.main(['extract-features', str(tmp_path / 'missing.pt'), '--data',
                     str(shard_dir), '--out', str(npz)]) == 2

"""Checkpoints: round trip, atomic save, and one clear CheckpointError per bad file."""
import collections
import hashlib
import pickle

import pytest
import torch

from monet_ros.hashing import file_sha256
from monet_ros.model.checkpoint import (CHECKPOINT_VERSION, CheckpointError, load_checkpoint,
                                        load_model, make_checkpoint, save_checkpoint,
                                        strip_training_state)
from monet_ros.model.config import ModelConfig
from monet_ros.model.network import build_model
from monet_ros.training.export_onnx import example_inputs

TINY = ModelConfig(image_size=64, cnn_channels=8, planning_token_dim=8, attn_dim=8,
                   control_pre_hidden=(32, 32))


def _saved(tmp_path, **kw):
    torch.manual_seed(0)
    model = build_model(TINY)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    ckpt = make_checkpoint(model=model, model_cfg=TINY, train_cfg={'seed': 3},
                           optimizer=optimizer, step=7, metrics={'val_l1': 0.25}, **kw)
    return model, save_checkpoint(ckpt, tmp_path / 'model.pt')


def _one_line_error(match, *args, **kw):
    with pytest.raises(CheckpointError, match=match) as info:
        load_checkpoint(*args, **kw)
    assert '\n' not in str(info.value)
    return str(info.value)


@pytest.mark.slow
def test_round_trip_rebuilds_the_same_model(tmp_path):
    """load_model rebuilds the network from model_cfg; outputs and weights are identical."""
    model, path = _saved(tmp_path)
    loaded, ckpt = load_model(path, expected_sha256=file_sha256(path))
    assert loaded.cfg == TINY and not loaded.training
    assert ckpt['version'] == CHECKPOINT_VERSION and ckpt['step'] == 7
    assert ckpt['metrics'] == {'val_l1': 0.25} and ckpt['train_cfg'] == {'seed': 3}
    assert set(ckpt['versions']) == {'monet_ros', 'torch', 'python'}
    assert ckpt['optimizer']['param_groups'][0]['lr'] == 1e-3
    for name, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[name]), name
    model.eval()
    image, topology_map = example_inputs(TINY, batch=2)
    with torch.no_grad():
        assert torch.equal(model(image, topology_map).action,
                           loaded(image, topology_map).action)
    assert [p.name for p in tmp_path.iterdir()] == ['model.pt']  # no temp file left


def test_stripped_checkpoint_keeps_the_weights_and_drops_the_training_state(tmp_path):
    """strip_training_state: optimizer, scheduler and RNG gone; the same network loads."""
    model, path = _saved(tmp_path)
    ckpt = strip_training_state(load_checkpoint(path))
    assert ckpt['optimizer'] is None and ckpt['scheduler'] is None and ckpt['rng'] is None
    loaded, again = load_model(save_checkpoint(ckpt, tmp_path / 'shipped.pt'))
    assert again['step'] == 7 and again['optimizer'] is None
    for name, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[name]), name


def test_sha256_helper_and_mismatch(tmp_path):
    """Known answer for file_sha256; a wrong expected digest is refused with both digests."""
    known = tmp_path / 'abc.txt'
    known.write_bytes(b'abc')
    assert file_sha256(known) == (
        'ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad')
    _, path = _saved(tmp_path)
    wrong = hashlib.sha256(b'other').hexdigest()
    text = _one_line_error('does not match the expected', path, expected_sha256=wrong)
    assert str(path) in text and file_sha256(path) in text and wrong in text
    assert load_checkpoint(path, expected_sha256=file_sha256(path).upper())['step'] == 7


def test_missing_file(tmp_path):
    """A missing file (or a directory) names the path."""
    text = _one_line_error('checkpoint file not found', tmp_path / 'nope.pt')
    assert str(tmp_path / 'nope.pt') in text
    _one_line_error('checkpoint file not found', tmp_path)


def test_files_that_are_not_checkpoints(tmp_path):
    """Random bytes, a bare tensor, and a pickle that would run code are all refused."""
    junk = tmp_path / 'junk.pt'
    junk.write_bytes(b'\x00not a checkpoint at all' * 10)
    _one_line_error(r'junk.pt: not a monet_ros checkpoint', junk)
    bare = tmp_path / 'bare.pt'
    torch.save(torch.zeros(3), bare)
    _one_line_error(r'bare.pt: not a monet_ros checkpoint \(no version key\)', bare)
    # A pickle whose loading would call a function: weights_only refuses the global.
    evil = tmp_path / 'evil.pt'
    torch.save({'version': 1, 'x': collections.OrderedDict, 'call': pickle.loads}, evil)
    text = _one_line_error('evil.pt: not a monet_ros checkpoint', evil)
    assert 'Unsupported global' in text


def test_unknown_version_and_missing_keys(tmp_path):
    """A future version and a dict lacking required keys each get their own message."""
    future = tmp_path / 'future.pt'
    torch.save({'version': CHECKPOINT_VERSION + 1, 'model': {}}, future)
    _one_line_error(f'version {CHECKPOINT_VERSION + 1} is not supported', future)
    partial = tmp_path / 'partial.pt'
    torch.save({'version': CHECKPOINT_VERSION, 'model': {}}, partial)
    _one_line_error(r"lacks \['model_cfg', 'step'\]", partial)


def test_model_cfg_and_weights_must_fit(tmp_path):
    """A model_cfg with an unknown field, or weights of another shape, fail at load_model."""
    model = build_model(TINY)
    ckpt = make_checkpoint(model=model, model_cfg={**TINY.__dict__, 'depth': 3})
    path = save_checkpoint(ckpt, tmp_path / 'cfg.pt')
    with pytest.raises(CheckpointError, match=r"cfg.pt: model_cfg does not fit.*'depth'"):
        load_model(path)
    other = ModelConfig(**{**TINY.__dict__, 'latent_dim': 4})
    path = save_checkpoint(make_checkpoint(model=model, model_cfg=other), tmp_path / 'w.pt')
    with pytest.raises(CheckpointError, match='w.pt: weights do not fit the stored model_cfg'):
        load_model(path)


def test_failed_save_keeps_the_previous_file(tmp_path):
    """A save that fails midway leaves the old checkpoint intact and no temp file."""
    _, path = _saved(tmp_path)
    digest = file_sha256(path)
    with pytest.raises(Exception):
        save_checkpoint({'version': 1, 'bad': lambda: None}, path)  # lambdas do not pickle
    assert file_sha256(path) == digest
    assert [p.name for p in tmp_path.iterdir()] == ['model.pt']

"""ONNX export: ONNX Runtime matches torch (max abs diff < 1e-4) at several batch sizes."""
import json

import numpy as np
import onnx
import onnxruntime
import pytest
import torch

from monet_ros import cli
from monet_ros.hashing import file_sha256
from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.network import build_model
from monet_ros.training.export_onnx import (compare_with_torch, example_inputs, export_onnx,
                                            ExportWrapper)

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

TINY = dict(image_size=64, cnn_channels=8, planning_token_dim=8, attn_dim=8,
            control_pre_hidden=(32, 32))


@pytest.mark.parametrize('variant, second, norm', [('monet', 'latent_decision', 'token'),
                                                   ('vitnet', 'z_c', 'token'),
                                                   ('monet_iden', 'latent_decision', 'token'),
                                                   ('monet', 'latent_decision', 'matrix')])
def test_onnx_matches_torch(tmp_path, variant, second, norm):
    """Outputs are named for the variant, the batch is dynamic, values match torch."""
    torch.manual_seed(0)
    cfg = ModelConfig(variant=variant, planning_norm=norm, **TINY)
    model = build_model(cfg)
    path = tmp_path / 'model.onnx'
    names = export_onnx(model, path)
    assert names == ('action', second, 'attention')
    session = onnxruntime.InferenceSession(str(path), providers=['CPUExecutionProvider'])
    assert [i.name for i in session.get_inputs()] == ['image', 'topology_map']
    assert [o.name for o in session.get_outputs()] == list(names)
    for batch in (1, 5):  # the export used batch 2
        image, topology_map = example_inputs(cfg, batch=batch, seed=batch)
        got = session.run(None, {'image': image.numpy(), 'topology_map': topology_map.numpy()})
        with torch.no_grad():
            expected = ExportWrapper(model)(image, topology_map)
        for name, g, e in zip(names, got, expected):
            assert g.shape == tuple(e.shape), name
            assert np.max(np.abs(g - e.numpy())) < 1e-4, name
    assert got[0].shape == (5, 2) and got[2].shape == (5, cfg.num_tokens, cfg.num_tokens)
    diffs = compare_with_torch(model, path)
    assert set(diffs) == set(names) and max(diffs.values()) < 1e-4
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(meta['model_cfg'])['variant'] == variant
    assert meta['output_names'] == ','.join(names)


def test_cli_export(tmp_path, capsys):
    """`monet-ros export-onnx CKPT --out FILE` writes a checked file tagged with the ckpt hash."""
    cfg = ModelConfig(**TINY)
    ckpt = save_checkpoint(make_checkpoint(model=build_model(cfg), model_cfg=cfg, step=5),
                           tmp_path / 'run.pt')
    out = tmp_path / 'exported' / 'monet.onnx'
    assert cli.main(['export-onnx', str(ckpt), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'parity vs torch' in text and str(out) in text
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta['checkpoint_sha256'] == file_sha256(ckpt) and meta['checkpoint_step'] == '5'
    assert sorted(p.name for p in out.parent.iterdir()) == ['monet.onnx']  # no temp file
    # Default output name, and the refusals: wrong hash, missing file.
    assert cli.main(['export-onnx', str(ckpt), '--no-check']) == 0
    assert (tmp_path / 'run.onnx').is_file()
    assert cli.main(['export-onnx', str(ckpt), '--sha256', '0' * 64]) == 2
    assert 'does not match the expected' in capsys.readouterr().err
    assert cli.main(['export-onnx', str(tmp_path / 'none.pt')]) == 2
    assert 'none.pt: checkpoint file not found' in capsys.readouterr().err

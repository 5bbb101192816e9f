"""Static int8 quantisation: exact graph rewrite, int8 files the runtime loads, clear refusals."""
import json

import numpy as np
import onnx
import onnxruntime
import pytest
import torch

from monet_ros import cli
from monet_ros.model.checkpoint import file_sha256, make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.inference import Policy
from monet_ros.model.network import build_model
from monet_ros.model.quantize import (calibration_feed, check_feeds, compare_policies,
                                      quantize_onnx, QuantizeError, space_to_depth_convs)
from monet_ros.sensors.preprocess import to_uint8
from monet_ros.training.cli_export import calibration_sets, shard_feeds
from monet_ros.training.data import SyntheticDataset
from monet_ros.training.export_onnx import export_onnx
from monet_ros.training.shards import ShardWriter

# Small widths at the paper's 224 input, so the first convolutions are the real 7x7 stride-2 ones
# on 1 (image) and 3 (map) channels.
TINY = dict(cnn_channels=8, planning_token_dim=8, attn_dim=8, control_pre_hidden=(32, 32))
# Steering/throttle, normalised units. The tiny random-weight MoNet quantised on 12 frames stays
# within 1e-4 of fp32; the shipped model calibrated on 256 frames within 0.005 (see the bench).
ACTION_TOLERANCE = 0.01


def write_shards(path, n_train=12, n_val=4, image_size=224):
    """Synthetic road images and route maps as a shard directory (build-dataset's format)."""
    with ShardWriter(path, image_size=image_size) as w:
        for split, n, seed in (('train', n_train, 0), ('val', n_val, 1)):
            data = SyntheticDataset(n, seed=seed, image_size=image_size)
            samples = [data.raw(i) for i in range(n)]
            images = np.stack([to_uint8(s[0][0]) for s in samples])
            maps = np.stack([np.round(s[1].transpose(1, 2, 0) * 255).astype(np.uint8)
                             for s in samples])
            w.append_batch(split, images=images, maps=maps,
                           actions=np.stack([s[2] for s in samples]), stamps=np.arange(n))
    return path


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    """A tiny MoNet checkpoint, its fp32 export and a small data set."""
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY)
    model = build_model(cfg).eval()
    root = tmp_path_factory.mktemp('quantize')
    ckpt = save_checkpoint(make_checkpoint(model=model, model_cfg=cfg, step=3), root / 'm.pt')
    onnx_path = root / 'm.onnx'
    export_onnx(model, onnx_path, metadata={'checkpoint_sha256': file_sha256(ckpt)})
    return {'ckpt': ckpt, 'onnx': onnx_path, 'data': write_shards(root / 'ds'), 'root': root}


def _run(model, feed):
    session = onnxruntime.InferenceSession(model.SerializeToString(),
                                           providers=['CPUExecutionProvider'])
    return session.run(None, feed)


@pytest.mark.slow
def test_space_to_depth_rewrite_is_exact(files):
    """Pad + SpaceToDepth + a 4x4 conv computes the 7x7 stride-2 conv, on both trunks."""
    model = onnx.load(str(files['onnx']))
    rng = np.random.default_rng(0)
    feed = {'image': rng.uniform(-1, 1, (2, 1, 224, 224)).astype(np.float32),
            'topology_map': rng.uniform(0, 1, (2, 3, 64, 64)).astype(np.float32)}
    before = _run(model, feed)
    rewritten = space_to_depth_convs(model)
    assert sorted(rewritten) == ['/model/perception/image_cnn/image_cnn.0/Conv',
                                 '/model/perception/map_cnn/map_cnn.0/Conv']
    ops = [n.op_type for n in model.graph.node]
    assert ops.count('SpaceToDepth') == 2 and ops.count('Conv') == 6
    for a, b in zip(before, _run(model, feed)):
        np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.slow
def test_int8_file_loads_through_policy_and_tracks_fp32(files):
    """The int8 file keeps the export's metadata, loads as onnx and stays close to fp32."""
    fp32 = Policy.load(files['onnx'], num_threads=1)
    feeds, source, evals, _ = calibration_sets(files['data'], fp32.model_cfg, frames=12,
                                               eval_frames=4)
    assert len(feeds) == 12 and len(evals) == 4 and 'train split, 12 of 12' in source
    out = files['root'] / 'm.int8.onnx'
    record = quantize_onnx(files['onnx'], out, feeds, source=source)
    int8 = Policy.load(out, num_threads=1)
    assert int8.backend == 'onnx' and int8.model_cfg == fp32.model_cfg
    assert int8.checkpoint_sha256 == fp32.checkpoint_sha256 == file_sha256(files['ckpt'])
    assert int8.quantization == record and fp32.quantization is None
    assert record['activation_type'] == 'uint8' and record['calibration_frames'] == 12
    assert record['source_sha256'] == file_sha256(files['onnx'])
    assert len(record['space_to_depth']) == 2
    graph = onnx.load(str(out))
    ops = {n.op_type for n in graph.graph.node}
    assert {'QuantizeLinear', 'DequantizeLinear', 'SpaceToDepth'} <= ops
    meta = {p.key: p.value for p in graph.metadata_props}
    assert meta['output_names'] == 'action,latent_decision,attention'
    assert {o.domain for o in graph.opset_import} <= {'', 'ai.onnx'}  # standard ops only
    errors = compare_policies(fp32, int8, evals)
    assert errors['frames'] == 4
    for name in ('steering', 'throttle'):
        assert errors[name]['max_abs'] < ACTION_TOLERANCE, errors
    frame = np.random.default_rng(3).integers(0, 256, (480, 640), dtype=np.uint8)
    tmap = np.zeros((64, 64, 3), np.uint8)
    np.testing.assert_allclose(int8(frame, tmap).action, fp32(frame, tmap).action,
                               atol=ACTION_TOLERANCE)


@pytest.mark.slow
def test_tensorrt_target_is_symmetric_int8_without_rewrites(files):
    """The TensorRT file has int8 activations with zero point 0 and the original convs."""
    fp32 = Policy.load(files['onnx'], num_threads=1)
    feeds = shard_feeds(files['data'], 'train', 8)
    out = files['root'] / 'm.trt_int8.onnx'
    record = quantize_onnx(files['onnx'], out, feeds, target='tensorrt')
    assert record['activation_type'] == 'int8' and record['symmetric_activations']
    assert record['space_to_depth'] == []
    graph = onnx.load(str(out))
    assert 'SpaceToDepth' not in {n.op_type for n in graph.graph.node}
    inits = {i.name: onnx.numpy_helper.to_array(i) for i in graph.graph.initializer}
    zero_points = [inits[n.input[2]] for n in graph.graph.node
                   if n.op_type == 'QuantizeLinear' and len(n.input) > 2]
    assert zero_points and all(z.dtype == np.int8 and not z.any() for z in zero_points)
    int8 = Policy.load(out, num_threads=1)
    errors = compare_policies(fp32, int8, shard_feeds(files['data'], 'val', 4))
    assert errors['steering']['max_abs'] < ACTION_TOLERANCE, errors


@pytest.mark.slow
def test_cli_exports_then_quantises_and_reports_the_error(files, tmp_path, capsys):
    """export-onnx CKPT --int8: the fp32 file, the int8 file, the error per output printed."""
    out = tmp_path / 'x.onnx'
    assert cli.main(['export-onnx', str(files['ckpt']), '--out', str(out), '--int8',
                     '--calibration', str(files['data']), '--calibration-frames', '6',
                     '--eval-frames', '3']) == 0
    text = capsys.readouterr().out
    assert 'action error int8 vs fp32 on 3 frames' in text
    assert 'steering' in text and 'throttle' in text and 'val split, 3 frames' in text
    int8 = Policy.load(tmp_path / 'x.int8.onnx')
    assert int8.quantization['action_error_vs_fp32']['frames'] == 3
    assert not list(tmp_path.glob('.*'))  # no partial file left behind
    # The safety gate: an int8 model further from fp32 than allowed is not written.
    assert cli.main(['export-onnx', str(out), '--int8', '--calibration', str(files['data']),
                     '--calibration-frames', '4', '--eval-frames', '2', '--int8-out',
                     str(tmp_path / 'strict.onnx'), '--max-action-error', '0']) == 1
    assert 'not writing' in capsys.readouterr().err
    assert not (tmp_path / 'strict.onnx').exists() and not list(tmp_path.glob('.*'))


def test_bad_calibration_input_is_one_clear_line(files, tmp_path, capsys):
    """Wrong size, empty, NaN, out-of-range frames and bad sources: one line naming why."""
    cfg = ModelConfig(**TINY)
    good = calibration_feed(np.zeros((224, 224), np.float32), np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(QuantizeError, match='no calibration frames'):
        check_feeds([], cfg)
    with pytest.raises(QuantizeError, match='NaN'):
        check_feeds([dict(good, image=np.full_like(good['image'], np.nan))], cfg)
    with pytest.raises(QuantizeError, match='outside'):
        check_feeds([dict(good, topology_map=good['topology_map'] + 2.0)], cfg)
    with pytest.raises(QuantizeError, match='float32'):
        check_feeds([dict(good, image=good['image'].astype(np.float64))], cfg)
    small = write_shards(tmp_path / 'small', n_train=3, n_val=1, image_size=64)
    with pytest.raises(QuantizeError, match=r'another image size'):
        quantize_onnx(files['onnx'], tmp_path / 'q.onnx', shard_feeds(small, 'train', 3))
    assert not (tmp_path / 'q.onnx').exists()
    cases = [
        (['--calibration', str(small)], 'another image size'),
        (['--calibration', str(tmp_path / 'absent')], 'not a directory'),
        ([], 'needs --calibration'),
        (['--calibration', str(files['data']), '--calibration-frames', '0'], '>= 1'),
    ]
    for extra, expect in cases:
        assert cli.main(['export-onnx', str(files['onnx']), '--int8', *extra,
                         '--int8-out', str(tmp_path / 'bad.onnx')]) == 2
        err = capsys.readouterr().err.strip()
        assert expect in err and '\n' not in err, err
    assert not (tmp_path / 'bad.onnx').exists()
    int8 = files['root'] / 'm.int8.onnx'
    if int8.exists():  # from the test above; an int8 file is never quantised again
        with pytest.raises(QuantizeError, match='already an int8 file'):
            quantize_onnx(int8, tmp_path / 'twice.onnx', [good])
    meta = {p.key: p.value for p in onnx.load(str(files['onnx'])).metadata_props}
    assert 'quantization' not in meta and json.loads(meta['model_cfg'])['cnn_channels'] == 8

"""ROS-free inference core: Policy on checkpoints and ONNX exports, and stamp matching of maps."""
import numpy as np
import pytest
import torch

from monet_ros.interpret.saliency import saliency_maps
from monet_ros.model.config import ModelConfig
from monet_ros.model.inference import MapBuffer, Policy, PolicyError
from monet_ros.model.network import build_model
from monet_ros.sensors.preprocess import preprocess_image
from monet_ros.hashing import file_sha256
from monet_ros.training.checkpoint import make_checkpoint, save_checkpoint
from monet_ros.training.export_onnx import export_onnx

# Small widths at the paper's 224 input, so preprocessing and the 6x6 token grid are the real ones.
TINY = dict(cnn_channels=8, planning_token_dim=8, attn_dim=8, control_pre_hidden=(32, 32))


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    """A tiny MoNet saved as a checkpoint and exported to ONNX, plus the model itself."""
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY)
    model = build_model(cfg).eval()
    root = tmp_path_factory.mktemp('policy')
    ckpt = save_checkpoint(make_checkpoint(model=model, model_cfg=cfg, step=3), root / 'm.pt')
    onnx_path = root / 'm.onnx'
    export_onnx(model, onnx_path, metadata={'checkpoint_sha256': file_sha256(ckpt)})
    return model, ckpt, onnx_path


def _inputs(seed=0):
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 256, (480, 640), dtype=np.uint8),
            rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))


def test_policy_equals_the_network_on_preprocessed_inputs(files):
    """Policy = preprocess_image + to_model_input + forward, with numpy outputs of one frame."""
    model, ckpt, _ = files
    policy = Policy.load(ckpt)
    frame, topology_map = _inputs()
    out = policy(frame, topology_map)
    image = torch.from_numpy(preprocess_image(frame))[None, None]  # (224, 224) -> (1, 1, 224, 224)
    tmap = torch.from_numpy(topology_map).permute(2, 0, 1)[None].float() / 255.0
    with torch.no_grad():
        expected = model(image, tmap)
    assert out.action.shape == (2,) and out.action.dtype == np.float32
    np.testing.assert_allclose(out.action, expected.action[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(out.latent_decision, expected.latent_decision[0].numpy(),
                               atol=1e-6)
    assert out.attention.shape == (36, 36)
    np.testing.assert_allclose(out.attention.sum(axis=1), 1.0, atol=1e-5)
    assert (out.steering, out.throttle) == (float(out.action[0]), float(out.action[1]))
    sal = policy.saliency_mono8(out.attention)
    assert sal.shape == (224, 224) and sal.dtype == np.uint8 and sal.max() == 255
    np.testing.assert_allclose(policy.saliency(out.attention), saliency_maps(out.attention))
    assert policy.backend == 'torch' and policy.sha256 == file_sha256(ckpt)
    assert policy.checkpoint_sha256 == policy.sha256


def test_onnx_policy_matches_checkpoint(files):
    """The ONNX export gives the same outputs (1e-4) and carries its checkpoint's hash."""
    _, ckpt, onnx_path = files
    pt, ox = Policy.load(ckpt), Policy.load(onnx_path, num_threads=1)
    assert ox.backend == 'onnx' and ox.checkpoint_sha256 == file_sha256(ckpt)
    for seed in range(3):
        a, b = pt(*_inputs(seed)), ox(*_inputs(seed))
        np.testing.assert_allclose(a.action, b.action, atol=1e-4)
        np.testing.assert_allclose(a.latent_decision, b.latent_decision, atol=1e-4)
        np.testing.assert_allclose(a.attention, b.attention, atol=1e-4)


def test_vitnet_has_no_latent_decision(tmp_path):
    """ViTNet's ONNX second output is z_c, which the Policy does not pass off as h_d."""
    cfg = ModelConfig(variant='vitnet', **TINY)
    model = build_model(cfg)
    export_onnx(model, tmp_path / 'v.onnx')
    save_checkpoint(make_checkpoint(model=model, model_cfg=cfg), tmp_path / 'v.pt')
    for name in ('v.onnx', 'v.pt'):
        out = Policy.load(tmp_path / name)(*_inputs())
        assert out.latent_decision is None and out.action.shape == (2,)


def test_bad_inputs_raise_value_errors(files):
    """A frame or map of the wrong size or type is a ValueError naming the problem."""
    policy = Policy.load(files[1])
    frame, topology_map = _inputs()
    with pytest.raises(ValueError, match='480x640'):
        policy(frame[:240], topology_map)
    with pytest.raises(ValueError, match='uint8'):
        policy(frame.astype(np.float32), topology_map)
    with pytest.raises(ValueError, match=r'\(64, 64, 3\)'):
        policy(frame, topology_map[:32])


def test_load_failures_name_the_file(files, tmp_path):
    """Missing, foreign, tampered (SHA) and mislabelled files: one PolicyError naming the file."""
    _, ckpt, onnx_path = files
    cases = {tmp_path / 'absent.pt': 'not found'}
    junk = tmp_path / 'junk.pt'
    junk.write_bytes(b'not a checkpoint at all')
    cases[junk] = 'not a monet_ros checkpoint'
    bad_onnx = tmp_path / 'junk.onnx'
    bad_onnx.write_bytes(b'\x00\x01garbage')
    cases[bad_onnx] = 'not a loadable ONNX model'
    for path, expect in cases.items():
        with pytest.raises(PolicyError, match=expect) as info:
            Policy.load(path)
        assert str(path) in str(info.value) and '\n' not in str(info.value)
    for path in (ckpt, onnx_path):
        with pytest.raises(PolicyError, match='does not match') as info:
            Policy.load(path, expected_sha256='ab' * 32)
        assert str(path) in str(info.value)
        assert Policy.load(path, expected_sha256=file_sha256(path).upper()).sha256 == \
            file_sha256(path)
    with pytest.raises(PolicyError, match='backend'):
        Policy.load(ckpt, backend='tensorrt')


def test_map_buffer_nearest_within_tolerance():
    """The nearest stamp wins (ties to the newer), beyond the tolerance there is no match."""
    buf = MapBuffer(capacity=3)
    assert buf.nearest(0, 10**9) is None
    for stamp in (100, 200, 300):
        buf.add(stamp, f'map{stamp}')
    assert buf.nearest(240, 100) == (200, 'map200')
    assert buf.nearest(260, 100) == (300, 'map300')
    assert buf.nearest(250, 100) == (300, 'map300')  # a tie goes to the newer map
    assert buf.nearest(50, 49) is None and buf.nearest(50, 50) == (100, 'map100')
    assert buf.nearest(10**6, 100) is None
    buf.add(150, 'late')  # arrives late, sorted in; the capacity then drops the oldest stamp
    assert len(buf) == 3 and buf.nearest(100, 60) == (150, 'late')
    buf.add(300, 'again')  # the same stamp replaces
    assert len(buf) == 3 and buf.nearest(300, 0) == (300, 'again')
    with pytest.raises(ValueError):
        MapBuffer(capacity=0)

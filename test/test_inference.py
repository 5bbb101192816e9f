"""ROS-free inference core: Policy on checkpoints, ONNX exports and engines; map stamp matching."""
import ast
import pathlib
import shutil
import sys
import types

import numpy as np
import pytest
import torch

from monet_ros.hashing import file_sha256
from monet_ros.interpret.saliency import saliency_maps, saliency_mono8, to_mono8
from monet_ros.model import inference
from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
from monet_ros.model.config import ModelConfig
from monet_ros.model.inference import MapBuffer, Policy, PolicyError, TENSORRT_MISSING
from monet_ros.model.network import build_model
from monet_ros.sensors.preprocess import preprocess_image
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


@pytest.mark.slow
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
    sal = saliency_mono8(out.attention, policy.image_size)
    assert sal.shape == (224, 224) and sal.dtype == np.uint8 and sal.max() == 255
    np.testing.assert_array_equal(sal, to_mono8(saliency_maps(out.attention, size=224)))
    assert policy.backend == 'torch' and policy.sha256 == file_sha256(ckpt)
    assert policy.checkpoint_sha256 == policy.sha256


@pytest.mark.slow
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


def test_io_binding_gives_the_plain_run_s_outputs_and_keeps_earlier_ones(files):
    """Bound, preallocated buffers: the same outputs as session.run, returned as copies.

    A later frame never changes what an earlier call returned; another input shape (batch 2)
    gets buffers of its own.
    """
    _, _, onnx_path = files
    plain = Policy.load(onnx_path, num_threads=1)
    bound = Policy.load(onnx_path, num_threads=1, io_binding=True)
    first = bound(*_inputs(0))
    kept = first.action.copy(), first.latent_decision.copy(), first.attention.copy()
    for seed in range(3):
        a, b = plain(*_inputs(seed)), bound(*_inputs(seed))
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.latent_decision, b.latent_decision)
        np.testing.assert_array_equal(a.attention, b.attention)
    np.testing.assert_array_equal(first.action, kept[0])
    np.testing.assert_array_equal(first.latent_decision, kept[1])
    np.testing.assert_array_equal(first.attention, kept[2])
    images, maps = zip(*(plain.prepare(*_inputs(seed)) for seed in (4, 5)))
    batch = np.concatenate(images), np.concatenate(maps)   # 2 x (1, C, H, W) -> (2, C, H, W)
    for x, y in zip(plain._runner(*batch), bound._runner(*batch)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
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
        Policy.load(ckpt, backend='tflite')
    for path in (ckpt, onnx_path):
        with pytest.raises(PolicyError, match='loads a serialized TensorRT engine'):
            Policy.load(path, backend='tensorrt')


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


def test_tensorrt_backend_refuses_cleanly_without_tensorrt(files, tmp_path, monkeypatch):
    """Without the tensorrt package an engine is one PolicyError line naming file and package."""
    monkeypatch.setitem(sys.modules, 'tensorrt', None)  # import tensorrt -> ImportError
    engine = tmp_path / 'm.engine'
    engine.write_bytes(b'not built here')
    for path, backend in ((engine, 'auto'), (engine, 'tensorrt'), (tmp_path / 'm.plan', 'auto'),
                          (tmp_path / 'absent.engine', 'tensorrt')):
        with pytest.raises(PolicyError) as info:
            Policy.load(path, backend=backend)
        text = str(info.value)
        assert text == f'{path}: {TENSORRT_MISSING}' and '\n' not in text
    assert 'tensorrt' in TENSORRT_MISSING and 'not installed here' in TENSORRT_MISSING


def test_inference_module_never_imports_tensorrt_at_import_time():
    """The tensorrt package is imported inside the loader only, never at module level."""
    tree = ast.parse(pathlib.Path(inference.__file__).read_text())
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    names = [a.name for n in top for a in n.names] + [n.module for n in top
                                                      if isinstance(n, ast.ImportFrom)]
    assert not any(name and name.split('.')[0] == 'tensorrt' for name in names)


# ----- a stand-in TensorRT, so the runner's buffer handling runs here -------------------------
class _FakeCuda:
    """Host bytearrays in place of device memory, with the _CudaRuntime interface."""

    def __init__(self):
        self.memory, self.next = {}, 1

    def malloc(self, nbytes):
        self.next += 1
        self.memory[self.next] = bytearray(nbytes)
        return self.next

    def free(self, ptr):
        del self.memory[ptr]

    def stream(self):
        return 7

    def synchronize(self, stream):
        assert stream == 7

    def to_device(self, ptr, array):
        self.memory[ptr][:array.nbytes] = array.tobytes()

    def to_host(self, array, ptr):
        array[...] = np.frombuffer(bytes(self.memory[ptr][:array.nbytes]),
                                   array.dtype).reshape(array.shape)


def _fake_tensorrt(onnx_path, cuda_box):
    """A module with the TensorRT 8.5+ names the runner uses, executing the ONNX file in ORT."""
    import onnxruntime
    session = onnxruntime.InferenceSession(str(onnx_path), providers=['CPUExecutionProvider'])
    inputs = [i.name for i in session.get_inputs()]
    outputs = [o.name for o in session.get_outputs()]

    class Context:
        def __init__(self):
            self.shapes, self.addresses = {}, {}

        def set_input_shape(self, name, shape):
            self.shapes[name] = tuple(shape)
            return True

        def _run(self):
            cuda = cuda_box[0]
            feed = {}
            for name in inputs:
                n = int(np.prod(self.shapes[name])) * 4
                feed[name] = np.frombuffer(bytes(cuda.memory[self.addresses[name]][:n]),
                                           np.float32).reshape(self.shapes[name])
            return dict(zip(outputs, session.run(None, feed)))

        def get_tensor_shape(self, name):
            zeros = {k: np.zeros(v, np.float32) for k, v in self.shapes.items()}
            return session.run([name], zeros)[0].shape

        def set_tensor_address(self, name, ptr):
            self.addresses[name] = ptr

        def execute_async_v3(self, stream):
            for name, value in self._run().items():
                cuda_box[0].to_device(self.addresses[name], np.ascontiguousarray(value))
            return True

    class Engine:
        num_io_tensors = len(inputs) + len(outputs)

        def get_tensor_name(self, i):
            return (inputs + outputs)[i]

        def get_tensor_mode(self, name):
            return trt.TensorIOMode.INPUT if name in inputs else trt.TensorIOMode.OUTPUT

        def get_tensor_dtype(self, name):
            return 'float32'

        def create_execution_context(self):
            return Context()

    class Runtime:
        def __init__(self, logger):
            self.logger = logger

        def deserialize_cuda_engine(self, data):
            return Engine() if data == b'fake engine' else None

    trt = types.ModuleType('tensorrt')
    trt.Logger = type('Logger', (), {'WARNING': 2, '__init__': lambda self, level: None})
    trt.Runtime = Runtime
    trt.TensorIOMode = types.SimpleNamespace(INPUT='input', OUTPUT='output')
    trt.nptype = np.dtype
    return trt


def test_tensorrt_runner_matches_onnx_with_a_stand_in_engine(files, tmp_path, monkeypatch):
    """With a stand-in tensorrt module the engine path gives the ONNX outputs and metadata."""
    _, ckpt, onnx_path = files
    engine = tmp_path / 'm.engine'
    engine.write_bytes(b'fake engine')
    cuda_box = []

    def fake_cuda():
        cuda_box.append(_FakeCuda())
        return cuda_box[0]

    monkeypatch.setitem(sys.modules, 'tensorrt', _fake_tensorrt(onnx_path, cuda_box))
    monkeypatch.setattr(inference, '_CudaRuntime', fake_cuda)
    with pytest.raises(PolicyError, match='needs the ONNX file it was built from beside it'):
        Policy.load(engine)
    shutil.copy(onnx_path, tmp_path / 'm.onnx')
    policy = Policy.load(engine)
    reference = Policy.load(onnx_path)
    assert policy.backend == 'tensorrt' and policy.checkpoint_sha256 == file_sha256(ckpt)
    assert policy.sha256 == file_sha256(engine)
    for seed in range(2):
        a, b = reference(*_inputs(seed)), policy(*_inputs(seed))
        np.testing.assert_allclose(a.action, b.action, atol=1e-6)
        np.testing.assert_allclose(a.latent_decision, b.latent_decision, atol=1e-6)
        np.testing.assert_allclose(a.attention, b.attention, atol=1e-6)
    engine.write_bytes(b'corrupt')
    with pytest.raises(PolicyError, match='cannot deserialize'):
        Policy.load(engine)

"""Onboard inference without ROS: a trained policy (checkpoint, ONNX file or engine) on one frame.

``Policy`` turns a raw 640x480 mono8 frame and a 64x64 rgb8 topology map into the action,
the latent decision and the perception attention; ``MapBuffer`` pairs a frame with the map
nearest to it in stamp. The monet node is thin glue over these two.

Runtimes: torch (a .pt checkpoint), ONNX Runtime on the CPU (an .onnx export, fp32 or the int8
file of ``model.quantize``) and TensorRT (a serialized .engine/.plan built on the Jetson from
an .onnx export that sits beside it; docker/jetson/README.md says how). The tensorrt package
is imported only when that backend is asked for, so it is never a dependency here.
"""
import bisect
import ctypes
import ctypes.util
from dataclasses import dataclass
import importlib
import json
import pathlib
import threading
from typing import Optional

import numpy as np

from monet_ros import configio
from monet_ros.hashing import file_sha256
from monet_ros.model.config import ModelConfig
from monet_ros.navigation.topology_map import to_model_input
from monet_ros.sensors.preprocess import preprocess_image, PreprocessConfig

BACKENDS = ('auto', 'torch', 'onnx', 'tensorrt')
# Suffixes of a serialized TensorRT engine (trtexec --saveEngine writes either).
ENGINE_SUFFIXES = ('.engine', '.plan')
# The graph's inputs, in order: image (B, 1, S, S) in [-1, 1], topology_map (B, 3, M, M) in [0, 1].
INPUT_NAMES = ('image', 'topology_map')
TENSORRT_MISSING = ('backend tensorrt needs the tensorrt Python package (JetPack); '
                    'not installed here')


def output_names(model_cfg):
    """Return the graph's output names for a model config (z_c in place of h_d for vitnet)."""
    second = 'latent_decision' if model_cfg.has_planning else 'z_c'
    return ('action', second, 'attention')


class PolicyError(RuntimeError):
    """A model file that cannot be used: missing, unreadable, foreign, or of another hash."""


@dataclass(frozen=True)
class PolicyOutput:
    """One forward pass on one frame (N_d = latent width, T = perception tokens).

    ``action`` (2,) float32 = [steering, throttle] (tanh output, so in [-1, 1] unless the
    network produced NaN); ``latent_decision`` (N_d,) float32, None for vitnet (no planning);
    ``attention`` (T, T) float32, rows are queries.
    """

    action: np.ndarray
    latent_decision: Optional[np.ndarray]
    attention: np.ndarray

    @property
    def steering(self):
        """Normalised steering, + = left (REP-103)."""
        return float(self.action[0])

    @property
    def throttle(self):
        """Normalised throttle, + = forward."""
        return float(self.action[1])


class _TorchRunner:
    """A MoNet rebuilt from a checkpoint, run under ``torch.inference_mode``."""

    def __init__(self, model):
        self.model = model

    def __call__(self, image, topology_map):
        import torch
        with torch.inference_mode():
            out = self.model(torch.from_numpy(image), torch.from_numpy(topology_map))
        latent = out.latent_decision if self.model.cfg.has_planning else None
        return (out.action.numpy(), None if latent is None else latent.numpy(),
                out.attention.numpy())


class _OnnxRunner:
    """An ONNX Runtime session over a file written by ``training.export_onnx``.

    With ``io_binding`` the inputs and outputs live in buffers allocated once (per input
    shape) and bound to the session (``run_with_iobinding``), instead of a feed dict and fresh
    output arrays per call; the outputs are returned as copies, so a later call never changes
    what an earlier one returned. One runner serves one thread at a time.
    """

    def __init__(self, session, has_planning, *, io_binding=False):
        self.session = session
        self.has_planning = has_planning
        self.io_binding = bool(io_binding)
        self._bound = None   # (input shapes, input buffers, output buffers, binding)

    def __call__(self, image, topology_map):
        if self.io_binding:
            action, second, attention = self._run_bound(image, topology_map)
        else:
            action, second, attention = self.session.run(
                None, {'image': image, 'topology_map': topology_map})
        # vitnet's second output is z_c, which is not a latent decision.
        return action, second if self.has_planning else None, attention

    def _run_bound(self, image, topology_map):
        import onnxruntime
        shapes = (image.shape, topology_map.shape)
        if self._bound is None or self._bound[0] != shapes:
            # The output shapes come from one plain run on these input shapes.
            outputs = self.session.run(None, {'image': image, 'topology_map': topology_map})
            inputs = [np.empty(a.shape, np.float32) for a in (image, topology_map)]
            results = [np.empty(o.shape, np.float32) for o in outputs]
            binding = self.session.io_binding()
            for name, buffer in zip(INPUT_NAMES, inputs):
                binding.bind_ortvalue_input(name, onnxruntime.OrtValue.ortvalue_from_numpy(buffer))
            for node, buffer in zip(self.session.get_outputs(), results):
                binding.bind_ortvalue_output(node.name,
                                             onnxruntime.OrtValue.ortvalue_from_numpy(buffer))
            self._bound = (shapes, inputs, results, binding)
        _, inputs, results, binding = self._bound
        np.copyto(inputs[0], image)
        np.copyto(inputs[1], topology_map)
        self.session.run_with_iobinding(binding)
        return [r.copy() for r in results]


def _resolve_backend(path, backend):
    if backend not in BACKENDS:
        raise PolicyError(f'{path}: backend must be one of {BACKENDS}, got {backend!r}')
    suffix = path.suffix.lower()
    if backend == 'auto':
        if suffix == '.onnx':
            return 'onnx'
        return 'tensorrt' if suffix in ENGINE_SUFFIXES else 'torch'
    if (backend == 'tensorrt') != (suffix in ENGINE_SUFFIXES):
        want = ('a serialized TensorRT engine (.engine or .plan)' if backend == 'tensorrt'
                else 'a .pt checkpoint or an .onnx export')
        kind = f'a {suffix} file' if suffix else 'a file without a suffix'
        raise PolicyError(f'{path}: backend {backend} loads {want}, not {kind}')
    return backend


def _import_tensorrt(path):
    """Return the tensorrt module, or raise PolicyError in one line when it is not installed."""
    try:
        return importlib.import_module('tensorrt')
    except ImportError:
        raise PolicyError(f'{path}: {TENSORRT_MISSING}') from None


def _load_torch(path, expected_sha256, num_threads):
    import torch

    from monet_ros.model.checkpoint import CheckpointError, load_model
    if num_threads > 0:
        torch.set_num_threads(num_threads)
    try:
        model, _ = load_model(path, expected_sha256)
    except CheckpointError as exc:
        raise PolicyError(str(exc)) from None
    return _TorchRunner(model), model.cfg


def _model_cfg_from_metadata(path, meta):
    """Return the ModelConfig recorded in an export's metadata (PolicyError names the file)."""
    if 'model_cfg' not in meta:
        raise PolicyError(f'{path}: not a monet_ros ONNX export (no model_cfg metadata)')
    try:
        return configio.from_dict(ModelConfig, json.loads(meta['model_cfg']))
    except (ValueError, TypeError) as exc:
        raise PolicyError(f'{path}: model_cfg metadata does not fit ModelConfig ({exc})') from None


def _quantization_from_metadata(meta):
    """Return the ``quantization`` record of an int8 export (a dict), or None for fp32."""
    try:
        record = json.loads(meta['quantization']) if 'quantization' in meta else None
    except ValueError:
        return {'unreadable': meta['quantization'][:200]}
    return record if isinstance(record, dict) else None


def _load_onnx(path, num_threads, io_binding=False):
    import onnxruntime
    options = onnxruntime.SessionOptions()
    if num_threads > 0:
        options.intra_op_num_threads = num_threads
        options.inter_op_num_threads = 1
    try:
        session = onnxruntime.InferenceSession(str(path), sess_options=options,
                                               providers=['CPUExecutionProvider'])
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise PolicyError(f'{path}: not a loadable ONNX model ({first})') from None
    meta = session.get_modelmeta().custom_metadata_map
    cfg = _model_cfg_from_metadata(path, meta)
    inputs = tuple(i.name for i in session.get_inputs())
    outputs = tuple(o.name for o in session.get_outputs())
    if inputs != INPUT_NAMES or outputs != output_names(cfg):
        raise PolicyError(f'{path}: graph inputs {inputs} / outputs {outputs} are not those of '
                          f'export_onnx {INPUT_NAMES} / {output_names(cfg)}')
    return (_OnnxRunner(session, cfg.has_planning, io_binding=io_binding), cfg,
            meta.get('checkpoint_sha256'), _quantization_from_metadata(meta))


# ----- TensorRT (Jetson) ------------------------------------------------------------------------
class _CudaRuntime:
    """The few CUDA runtime calls the TensorRT runner needs, through ctypes on libcudart.

    No pycuda or cuda-python: JetPack's libcudart.so is enough. Every failed call raises
    RuntimeError with CUDA's own error string.
    """

    HOST_TO_DEVICE = 1
    DEVICE_TO_HOST = 2

    def __init__(self):
        names = ['libcudart.so', ctypes.util.find_library('cudart'), 'libcudart.so.12',
                 'libcudart.so.11.0']
        self.lib = None
        for name in filter(None, names):
            try:
                self.lib = ctypes.CDLL(name)
                break
            except OSError:
                continue
        if self.lib is None:
            raise RuntimeError('the CUDA runtime (libcudart.so) is not loadable')
        lib, vp, size = self.lib, ctypes.c_void_p, ctypes.c_size_t
        lib.cudaGetErrorString.restype = ctypes.c_char_p
        lib.cudaGetErrorString.argtypes = [ctypes.c_int]
        lib.cudaMalloc.argtypes = [ctypes.POINTER(vp), size]
        lib.cudaFree.argtypes = [vp]
        lib.cudaMemcpy.argtypes = [vp, vp, size, ctypes.c_int]
        lib.cudaStreamCreate.argtypes = [ctypes.POINTER(vp)]
        lib.cudaStreamSynchronize.argtypes = [vp]
        for fn in (lib.cudaMalloc, lib.cudaFree, lib.cudaMemcpy, lib.cudaStreamCreate,
                   lib.cudaStreamSynchronize):
            fn.restype = ctypes.c_int

    def _check(self, status, what):
        if status != 0:
            text = self.lib.cudaGetErrorString(status)
            raise RuntimeError(f'CUDA {what} failed: {text.decode() if text else status}')

    def malloc(self, nbytes):
        """Allocate ``nbytes`` of device memory; return the pointer as an int."""
        ptr = ctypes.c_void_p()
        self._check(self.lib.cudaMalloc(ctypes.byref(ptr), max(int(nbytes), 1)), 'cudaMalloc')
        return int(ptr.value)

    def free(self, ptr):
        """Release device memory from :meth:`malloc`."""
        self._check(self.lib.cudaFree(ctypes.c_void_p(ptr)), 'cudaFree')

    def stream(self):
        """Create a CUDA stream; return its handle as an int."""
        handle = ctypes.c_void_p()
        self._check(self.lib.cudaStreamCreate(ctypes.byref(handle)), 'cudaStreamCreate')
        return int(handle.value or 0)

    def synchronize(self, stream):
        """Wait for all work queued on ``stream``."""
        self._check(self.lib.cudaStreamSynchronize(ctypes.c_void_p(stream)),
                    'cudaStreamSynchronize')

    def to_device(self, ptr, array):
        """Copy a contiguous host array to device memory at ``ptr``."""
        self._check(self.lib.cudaMemcpy(ctypes.c_void_p(ptr), ctypes.c_void_p(array.ctypes.data),
                                        array.nbytes, self.HOST_TO_DEVICE), 'cudaMemcpy to device')

    def to_host(self, array, ptr):
        """Copy device memory at ``ptr`` into a contiguous host array."""
        self._check(self.lib.cudaMemcpy(ctypes.c_void_p(array.ctypes.data), ctypes.c_void_p(ptr),
                                        array.nbytes, self.DEVICE_TO_HOST), 'cudaMemcpy to host')


class _TensorRTRunner:
    """A deserialized TensorRT engine run through the name-based I/O API (TensorRT 8.5 and 10).

    Device buffers are allocated once per tensor and grown when a larger batch arrives; outputs
    are copied back as float32. One runner serves one thread at a time (the monet node's worker).
    """

    def __init__(self, trt, engine, cuda, names, has_planning):
        self.trt = trt
        self.engine = engine
        self.context = engine.create_execution_context()
        if self.context is None:
            raise RuntimeError('TensorRT could not create an execution context')
        self.cuda = cuda
        self.stream = cuda.stream()
        self.output_names = names
        self.has_planning = has_planning
        self._buffers = {}  # name -> (device pointer, bytes)
        self._lock = threading.Lock()

    def _device(self, name, nbytes):
        ptr, size = self._buffers.get(name, (None, 0))
        if ptr is None or size < nbytes:
            if ptr is not None:
                self.cuda.free(ptr)
            ptr, size = self.cuda.malloc(nbytes), nbytes
            self._buffers[name] = (ptr, size)
        return ptr

    def __call__(self, image, topology_map):
        with self._lock:
            for name, array in zip(INPUT_NAMES, (image, topology_map)):
                want = np.dtype(self.trt.nptype(self.engine.get_tensor_dtype(name)))
                array = np.ascontiguousarray(array, dtype=want)
                if not self.context.set_input_shape(name, tuple(array.shape)):
                    raise RuntimeError(f'the engine does not take {name} of shape {array.shape} '
                                       f'(rebuild it with trtexec --shapes for this size)')
                ptr = self._device(name, array.nbytes)
                self.cuda.to_device(ptr, array)
                self.context.set_tensor_address(name, ptr)
            results = []
            for name in self.output_names:
                shape = tuple(self.context.get_tensor_shape(name))
                dtype = np.dtype(self.trt.nptype(self.engine.get_tensor_dtype(name)))
                host = np.empty(shape, dtype=dtype)
                self.context.set_tensor_address(name, self._device(name, host.nbytes))
                results.append(host)
            if not self.context.execute_async_v3(self.stream):
                raise RuntimeError('TensorRT execute_async_v3 failed')
            self.cuda.synchronize(self.stream)
            for name, host in zip(self.output_names, results):
                self.cuda.to_host(host, self._buffers[name][0])
        action, second, attention = (r.astype(np.float32, copy=False) for r in results)
        return action, second if self.has_planning else None, attention


def _onnx_metadata(path):
    """Return {key: value} of an ONNX file's metadata_props and its graph I/O names."""
    try:
        import onnx
        model = onnx.load(str(path), load_external_data=False)
    except ImportError:
        raise PolicyError(f'{path}: reading its metadata needs the onnx Python package') from None
    except Exception as exc:  # onnx raises DecodeError and friends
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise PolicyError(f'{path}: not a loadable ONNX model ({first})') from None
    meta = {p.key: p.value for p in model.metadata_props}
    inputs = tuple(i.name for i in model.graph.input)
    outputs = tuple(o.name for o in model.graph.output)
    return meta, inputs, outputs


def _load_tensorrt(path, trt, cuda_factory=None):
    """Deserialize ``path``; its model config and checkpoint hash come from the .onnx beside it."""
    source = path.with_suffix('.onnx')
    if not source.is_file():
        raise PolicyError(f'{path}: the engine needs the ONNX file it was built from beside it '
                          f'({source.name}, for its model_cfg and checkpoint SHA-256)')
    meta, inputs, outputs = _onnx_metadata(source)
    cfg = _model_cfg_from_metadata(source, meta)
    names = output_names(cfg)
    if inputs != INPUT_NAMES or outputs != names:
        raise PolicyError(f'{source}: graph inputs {inputs} / outputs {outputs} are not those of '
                          f'export_onnx {INPUT_NAMES} / {names}')
    logger = trt.Logger(trt.Logger.WARNING)
    try:
        runtime = trt.Runtime(logger)
        engine = runtime.deserialize_cuda_engine(path.read_bytes())
    except Exception as exc:  # TensorRT raises plain RuntimeError/TypeError
        engine, detail = None, (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
    else:
        detail = 'built by another TensorRT version or for another GPU?'
    if engine is None:
        raise PolicyError(f'{path}: TensorRT cannot deserialize this engine ({detail})')
    tensors = {engine.get_tensor_name(i) for i in range(engine.num_io_tensors)}
    if tensors != set(INPUT_NAMES) | set(names):
        raise PolicyError(f'{path}: engine tensors {sorted(tensors)} are not those of '
                          f'{source.name} {INPUT_NAMES} / {names}')
    for name in INPUT_NAMES:
        if engine.get_tensor_mode(name) != trt.TensorIOMode.INPUT:
            raise PolicyError(f'{path}: engine tensor {name} is not an input')
    try:
        cuda = (cuda_factory or _CudaRuntime)()
        runner = _TensorRTRunner(trt, engine, cuda, names, cfg.has_planning)
    except RuntimeError as exc:
        raise PolicyError(f'{path}: {exc}') from None
    return runner, cfg, meta.get('checkpoint_sha256'), _quantization_from_metadata(meta)


class Policy:
    """A trained network ready to drive: preprocessing, forward pass, saliency.

    Build it with :meth:`load`. ``sha256`` is the loaded file's hash; ``checkpoint_sha256`` the
    hash of the checkpoint it came from (the file itself for .pt, the export's record for
    .onnx and for an engine's .onnx, None if the export has none): the decoder is bound to that
    one. ``quantization`` is the int8 file's record (``model.quantize``), None for fp32.
    ``choice`` is the record of ``model.backend_choice`` when backend 'auto' chose this file
    from a folder, else None.
    """

    def __init__(self, *, runner, model_cfg, path, backend, sha256, checkpoint_sha256=None,
                 quantization=None, choice=None):
        self._runner = runner
        self.quantization = quantization
        self.choice = choice
        self.model_cfg = model_cfg
        self.path = pathlib.Path(path)
        self.backend = backend
        self.sha256 = sha256
        self.checkpoint_sha256 = checkpoint_sha256
        # The crop is fixed; the resize target is whatever the network was trained at.
        self.preprocess_cfg = PreprocessConfig(output_size=model_cfg.image_size)

    @classmethod
    def load(cls, path, *, expected_sha256=None, backend='auto', num_threads=0,
             io_binding=False):
        """Load a .pt checkpoint, an .onnx export or a TensorRT engine; PolicyError names the file.

        ``expected_sha256`` (hex) refuses a file of any other hash. ``backend`` 'auto' picks by
        suffix (.onnx: onnx, .engine/.plan: tensorrt, else torch). ``num_threads`` > 0 sets the
        CPU threads (0 leaves the library's default; TensorRT runs on the GPU and ignores it).
        ``io_binding`` runs ONNX Runtime on preallocated, bound input and output buffers (the
        other backends ignore it; TensorRT keeps its device buffers anyway).

        ``path`` may be a folder of exports of one model. With ``expected_sha256`` the file of
        that hash is loaded; with an explicit backend its one file (torch: the .pt, onnx: the
        fp32 .onnx, tensorrt: the engine); with 'auto' the export ``model.backend_choice``
        measures fastest here, its record in ``choice``.
        """
        path = pathlib.Path(path)
        if path.is_dir():
            return cls._load_folder(path, expected_sha256=expected_sha256, backend=backend,
                                    num_threads=num_threads, io_binding=io_binding)
        backend = _resolve_backend(path, backend)
        trt = _import_tensorrt(path) if backend == 'tensorrt' else None
        if not path.is_file():
            raise PolicyError(f'{path}: model file not found')
        try:
            sha = file_sha256(path)
        except OSError as exc:
            raise PolicyError(f'{path}: model file unreadable ({exc.strerror or exc})') from None
        if expected_sha256 and sha != str(expected_sha256).strip().lower():
            raise PolicyError(f'{path}: SHA-256 {sha} does not match the expected '
                              f'{expected_sha256}; refusing to load it')
        if backend == 'torch':
            # The hash was checked above; load_model checks it again on the bytes it reads.
            runner, cfg = _load_torch(path, expected_sha256 or None, num_threads)
            source_sha, quantization = sha, None
        elif backend == 'onnx':
            runner, cfg, source_sha, quantization = _load_onnx(path, num_threads, io_binding)
        else:
            runner, cfg, source_sha, quantization = _load_tensorrt(path, trt)
        return cls(runner=runner, model_cfg=cfg, path=path, backend=backend, sha256=sha,
                   checkpoint_sha256=source_sha, quantization=quantization)

    @classmethod
    def _load_folder(cls, folder, *, expected_sha256, backend, num_threads, io_binding):
        from monet_ros.model import backend_choice
        if backend not in BACKENDS:
            raise PolicyError(f'{folder}: backend must be one of {BACKENDS}, got {backend!r}')
        options = {'num_threads': num_threads, 'io_binding': io_binding}
        if expected_sha256:
            path = backend_choice.file_with_sha256(folder, expected_sha256)
            return cls.load(path, expected_sha256=expected_sha256, backend=backend, **options)
        if backend != 'auto':
            path = backend_choice.file_for_backend(folder, backend)
            return cls.load(path, backend=backend, **options)
        record = backend_choice.choose(folder, **options)
        policy = cls.load(folder / record['chosen'], backend=record['backend'], **options)
        policy.choice = record
        return policy

    @property
    def image_size(self):
        """Side of the network's square input image (224 at the paper size)."""
        return self.model_cfg.image_size

    @property
    def map_size(self):
        """Side of the topology map the network reads (64)."""
        return self.model_cfg.map_size

    @property
    def raw_size(self):
        """(height, width) of the raw camera frame the preprocessing crops (480, 640)."""
        return self.preprocess_cfg.raw_height, self.preprocess_cfg.raw_width

    def prepare(self, frame, topology_map):
        """Raw frame (480, 640) uint8 + map (M, M, 3) uint8 -> the network's batch-1 inputs.

        Returns image (1, 1, S, S) float32 in [-1, 1] and topology_map (1, 3, M, M) float32 in
        [0, 1]; ValueError names what does not fit.
        """
        image = preprocess_image(frame, self.preprocess_cfg)
        m = np.asarray(topology_map)
        side = self.map_size
        if m.shape != (side, side, 3):
            raise ValueError(f'topology map must be ({side}, {side}, 3), got {m.shape}')
        # (S, S) -> (1, 1, S, S); (M, M, 3) -> (3, M, M) -> (1, 3, M, M)
        return image[None, None], to_model_input(m)[None]

    def run_prepared(self, image, topology_map):
        """Run the network on prepared batch-1 inputs; return a PolicyOutput."""
        action, latent, attention = self._runner(np.ascontiguousarray(image, np.float32),
                                                 np.ascontiguousarray(topology_map, np.float32))
        return PolicyOutput(
            action=np.asarray(action, np.float32)[0],
            latent_decision=None if latent is None else np.asarray(latent, np.float32)[0],
            attention=np.asarray(attention, np.float32)[0])

    def __call__(self, frame, topology_map):
        """Preprocess and run on one raw frame and one topology map; return a PolicyOutput."""
        return self.run_prepared(*self.prepare(frame, topology_map))


class MapBuffer:
    """The last few topology maps by stamp; finds the one nearest to a camera frame's stamp.

    Thread-safe: maps arrive in one thread, frames are matched in another. Stamps are int
    nanoseconds. Capacity counts maps, the oldest stamp goes first when it is exceeded.
    """

    def __init__(self, *, capacity=10):
        if int(capacity) < 1:
            raise ValueError(f'map buffer capacity must be >= 1, got {capacity}')
        self.capacity = int(capacity)
        self._stamps = []
        self._maps = []
        self._lock = threading.Lock()

    def __len__(self):
        with self._lock:
            return len(self._stamps)

    def add(self, stamp_ns, topology_map):
        """Keep ``topology_map`` under ``stamp_ns`` (a map with the same stamp is replaced)."""
        stamp_ns = int(stamp_ns)
        with self._lock:
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                self._maps[i] = topology_map
            else:
                self._stamps.insert(i, stamp_ns)
                self._maps.insert(i, topology_map)
            while len(self._stamps) > self.capacity:
                del self._stamps[0], self._maps[0]

    def clear(self):
        """Forget every map (the clock jumped back: their stamps belong to another timeline).

        Returns how many there were.
        """
        with self._lock:
            n = len(self._stamps)
            self._stamps.clear()
            self._maps.clear()
        return n

    def nearest(self, stamp_ns, tolerance_ns):
        """Return ``(map_stamp_ns, map)`` nearest to ``stamp_ns`` within the tolerance, or None.

        On a tie the newer map wins.
        """
        stamp_ns = int(stamp_ns)
        with self._lock:
            if not self._stamps:
                return None
            i = bisect.bisect_left(self._stamps, stamp_ns)
            best = None
            for j in (i, i - 1):  # the neighbours on either side; i first so ties go newer
                if 0 <= j < len(self._stamps):
                    gap = abs(self._stamps[j] - stamp_ns)
                    if best is None or gap < best[0]:
                        best = (gap, j)
            gap, j = best
            if gap > tolerance_ns:
                return None
            return self._stamps[j], self._maps[j]

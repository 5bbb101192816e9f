"""Onboard inference without ROS: a trained policy (checkpoint or ONNX file) run on one frame.

``Policy`` turns a raw 640x480 mono8 frame and a 64x64 rgb8 topology map into the action,
the latent decision and the perception attention; ``MapBuffer`` pairs a frame with the map
nearest to it in stamp. The monet node is thin glue over these two.
"""
import bisect
import json
import pathlib
import threading
from dataclasses import dataclass
from typing import Optional

import numpy as np

from monet_ros import configio
from monet_ros.hashing import file_sha256
from monet_ros.interpret.saliency import saliency_maps, to_mono8
from monet_ros.model.config import ModelConfig
from monet_ros.navigation.topology_map import to_model_input
from monet_ros.sensors.preprocess import PreprocessConfig, preprocess_image

BACKENDS = ('auto', 'torch', 'onnx')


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
    """An ONNX Runtime session over a file written by ``training.export_onnx``."""

    def __init__(self, session, has_planning):
        self.session = session
        self.has_planning = has_planning

    def __call__(self, image, topology_map):
        action, second, attention = self.session.run(
            None, {'image': image, 'topology_map': topology_map})
        # vitnet's second output is z_c, which is not a latent decision.
        return action, second if self.has_planning else None, attention


def _resolve_backend(path, backend):
    if backend not in BACKENDS:
        raise PolicyError(f'{path}: backend must be one of {BACKENDS}, got {backend!r}')
    if backend == 'auto':
        return 'onnx' if path.suffix.lower() == '.onnx' else 'torch'
    return backend


def _load_torch(path, expected_sha256, num_threads):
    import torch
    from monet_ros.training.checkpoint import CheckpointError, load_model
    if num_threads > 0:
        torch.set_num_threads(num_threads)
    try:
        model, _ = load_model(path, expected_sha256)
    except CheckpointError as exc:
        raise PolicyError(str(exc)) from None
    return _TorchRunner(model), model.cfg


def _load_onnx(path, num_threads):
    import onnxruntime
    from monet_ros.training.export_onnx import INPUT_NAMES, output_names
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
    if 'model_cfg' not in meta:
        raise PolicyError(f'{path}: not a monet_ros ONNX export (no model_cfg metadata)')
    try:
        cfg = configio.from_dict(ModelConfig, json.loads(meta['model_cfg']))
    except (ValueError, TypeError) as exc:
        raise PolicyError(f'{path}: model_cfg metadata does not fit ModelConfig ({exc})') from None
    inputs = tuple(i.name for i in session.get_inputs())
    outputs = tuple(o.name for o in session.get_outputs())
    if inputs != INPUT_NAMES or outputs != output_names(cfg):
        raise PolicyError(f'{path}: graph inputs {inputs} / outputs {outputs} are not those of '
                          f'export_onnx {INPUT_NAMES} / {output_names(cfg)}')
    return _OnnxRunner(session, cfg.has_planning), cfg, meta.get('checkpoint_sha256')


class Policy:
    """A trained network ready to drive: preprocessing, forward pass, saliency.

    Build it with :meth:`load`. ``sha256`` is the loaded file's hash; ``checkpoint_sha256`` the
    hash of the checkpoint it came from (the file itself for .pt, the export's record for
    .onnx, None if the export has none): the decoder is bound to that one.
    """

    def __init__(self, *, runner, model_cfg, path, backend, sha256, checkpoint_sha256=None):
        self._runner = runner
        self.model_cfg = model_cfg
        self.path = pathlib.Path(path)
        self.backend = backend
        self.sha256 = sha256
        self.checkpoint_sha256 = checkpoint_sha256
        # The crop is fixed; the resize target is whatever the network was trained at.
        self.preprocess_cfg = PreprocessConfig(output_size=model_cfg.image_size)

    @classmethod
    def load(cls, path, *, expected_sha256=None, backend='auto', num_threads=0):
        """Load a .pt checkpoint (weights only) or an .onnx export; PolicyError names the file.

        ``expected_sha256`` (hex) refuses a file of any other hash. ``backend`` 'auto' picks by
        suffix. ``num_threads`` > 0 sets the CPU threads (0 leaves the library's default).
        """
        path = pathlib.Path(path)
        backend = _resolve_backend(path, backend)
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
            source_sha = sha
        else:
            runner, cfg, source_sha = _load_onnx(path, num_threads)
        return cls(runner=runner, model_cfg=cfg, path=path, backend=backend, sha256=sha,
                   checkpoint_sha256=source_sha)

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

    def saliency(self, attention):
        """Saliency map (Eq. 9) at the input size, (S, S) float32 in [0, 1] (min-max scaled)."""
        return saliency_maps(attention, size=self.image_size)

    def saliency_mono8(self, attention):
        """Return the saliency map as (S, S) uint8, ready for a mono8 image."""
        return to_mono8(self.saliency(attention))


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

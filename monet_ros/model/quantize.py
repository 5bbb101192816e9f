"""Static int8 quantisation of an ONNX export, calibrated on dataset frames (ONNX Runtime tools).

``quantize_onnx(src, dst, feeds)`` writes an int8 copy of an export of ``training.export_onnx``
that ``inference.Policy.load`` runs like the fp32 file: same inputs, outputs and metadata
(``model_cfg``, ``checkpoint_sha256``, output names), plus a ``quantization`` record (JSON) of
how it was made. ``feeds`` are the network's batch inputs, preprocessed exactly as the runtime
does (``calibration_feed``); the command line (``monet-ros export-onnx --int8``) reads them from
dataset shards or renders them in the simulator.

Two targets:

- ``cpu`` (ONNX Runtime on x86 with VNNI/AMX): QDQ, uint8 activations, int8 per-channel weights,
  only the two CNN trunks quantised (Conv, Relu, MaxPool). Measured on the shipped model this
  was the fastest mix: quantising the transformers and MLPs too (QLinearMatMul, QLinearAdd,
  QLinearSoftmax on 36x65 and 129x65 tokens) cost more in quantise/dequantise than it saved,
  and QOperator was no faster than QDQ. The 7x7 stride-2 first convolutions on 1 (image) and
  3 (map) channels are rewritten as Pad + SpaceToDepth + a 4x4 stride-1 convolution on 4 and 12
  channels first (exactly the same function): ONNX Runtime's int8 convolution on a 1-channel
  input was twice as slow as fp32 (its im2col copies 1-byte rows), on 4 channels it is not.
- ``tensorrt`` (the Jetson): QDQ with signed int8 symmetric activations and weights, as
  TensorRT's explicit quantisation requires; no graph rewrite. ``trtexec --int8`` builds an
  engine from it with these scales (docker/jetson/README.md).

Where the cpu int8 time goes (shipped model, ONNX Runtime 1.32 profile, 1 thread): the image
trunk's first convolution about 28 % (12544 output pixels of 64 channels from 64 multiply-adds
each: im2col and requantisation bound, no faster than fp32), its second about 20 % (3x3, 64 to
64 channels at 55x55, about 490 GOP/s on the AVX-512 VNNI convolution kernel, while the same
library's AMX int8 GEMM reaches about 1500 GOP/s), the other convolutions and pools about 15 %,
and the fp32 transformers, MLPs and glue about a third. Closer to the floor would take an AMX int8
convolution (oneDNN, which the onnxruntime wheel does not include) and a first layer fused
with its ReLU and max-pool. Expressing the first convolution as im2col + MatMul to reach the
AMX GEMM was tried and was slower (QLinearMatMul on 12544x64x64, plus the concatenation).
"""
import json
import os
import pathlib
import tempfile

import numpy as np

from monet_ros import configio
from monet_ros.hashing import file_sha256
from monet_ros.model.config import ModelConfig
from monet_ros.model.inference import INPUT_NAMES, output_names

TARGETS = ('cpu', 'tensorrt')
METHODS = ('minmax', 'percentile', 'entropy')
# Ops given quantised inputs/outputs: the CNN trunks (see the module docstring for why).
QUANTISED_OPS = ('Conv', 'Relu', 'MaxPool')
# A stride-2 convolution on at most this many input channels is rewritten as SpaceToDepth.
SPACE_TO_DEPTH_MAX_CHANNELS = 4
# Frames per calibration batch (the graph's batch axis is dynamic).
CALIBRATION_BATCH = 8
# Largest steering or throttle difference from fp32 an int8 file may show on any evaluation
# frame (export-onnx --max-action-error; the backend choice keeps an export to it too).
MAX_ACTION_ERROR = 0.1
# Slack on the input ranges: preprocessed images are in [-1, 1], maps in [0, 1].
_RANGE_SLACK = 1e-3


class QuantizeError(ValueError):
    """A source file, calibration set or setting that cannot give a usable int8 model."""


def _target_settings(target):
    from onnxruntime.quantization import QuantFormat, QuantType
    if target == 'cpu':
        return {'quant_format': QuantFormat.QDQ, 'activation_type': QuantType.QUInt8,
                'weight_type': QuantType.QInt8, 'symmetric_activations': False,
                'space_to_depth': True}
    if target == 'tensorrt':
        return {'quant_format': QuantFormat.QDQ, 'activation_type': QuantType.QInt8,
                'weight_type': QuantType.QInt8, 'symmetric_activations': True,
                'space_to_depth': False}
    raise QuantizeError(f'target must be one of {TARGETS}, got {target!r}')


def _calibration_method(method):
    from onnxruntime.quantization import CalibrationMethod
    methods = {'minmax': CalibrationMethod.MinMax, 'percentile': CalibrationMethod.Percentile,
               'entropy': CalibrationMethod.Entropy}
    if method not in methods:
        raise QuantizeError(f'calibration method must be one of {METHODS}, got {method!r}')
    return methods[method]


# ----- calibration frames ----------------------------------------------------------------------
def calibration_feed(image, topology_map):
    """Return one frame as the graph's inputs: image (1, 1, S, S) and map (1, 3, M, M), float32.

    ``image`` is a preprocessed image, (S, S) float in [-1, 1] (``preprocess_image`` output) or
    (S, S) uint8 as dataset shards store it (``to_uint8`` of that); ``topology_map`` is
    (3, M, M) float in [0, 1] or (M, M, 3) uint8 as published.
    """
    image = np.asarray(image)
    if image.dtype == np.uint8:
        image = image.astype(np.float32) * np.float32(2.0 / 255.0) - np.float32(1.0)
    m = np.asarray(topology_map)
    if m.dtype == np.uint8:
        if m.ndim != 3 or m.shape[-1] != 3:
            raise QuantizeError(f'a uint8 topology map must be (M, M, 3), got {m.shape}')
        m = np.moveaxis(m, -1, 0).astype(np.float32) / np.float32(255.0)
    return {'image': np.ascontiguousarray(image, dtype=np.float32).reshape(1, 1, *image.shape),
            'topology_map': np.ascontiguousarray(m, dtype=np.float32)[None]}


def check_feeds(feeds, model_cfg, *, what='calibration'):
    """Check frames against the model's inputs; return them as a list, or raise QuantizeError."""
    feeds = list(feeds)
    if not feeds:
        raise QuantizeError(f'no {what} frames (an empty data set or split?)')
    side, mside = model_cfg.image_size, model_cfg.map_size
    shapes = {'image': (model_cfg.image_channels, side, side),
              'topology_map': (model_cfg.map_channels, mside, mside)}
    ranges = {'image': (-1.0, 1.0), 'topology_map': (0.0, 1.0)}
    for k, feed in enumerate(feeds):
        if not isinstance(feed, dict) or set(feed) != set(INPUT_NAMES):
            raise QuantizeError(f'{what} frame {k}: expected a dict with keys {INPUT_NAMES}')
        batch = None
        for name in INPUT_NAMES:
            a = feed[name]
            if not isinstance(a, np.ndarray) or a.dtype != np.float32:
                raise QuantizeError(f'{what} frame {k}: {name} must be a float32 array, got '
                                    f'{getattr(a, "dtype", type(a).__name__)}')
            if a.ndim != 4 or a.shape[1:] != shapes[name]:
                raise QuantizeError(f'{what} frame {k}: {name} is {a.shape}, the model takes '
                                    f'(B, {", ".join(map(str, shapes[name]))}) (frames of '
                                    f'another image size?)')
            if batch is not None and a.shape[0] != batch:
                raise QuantizeError(f'{what} frame {k}: image and topology_map batch sizes '
                                    f'differ')
            batch = a.shape[0]
            if not np.all(np.isfinite(a)):
                raise QuantizeError(f'{what} frame {k}: {name} holds NaN or inf')
            lo, hi = ranges[name]
            if a.min() < lo - _RANGE_SLACK or a.max() > hi + _RANGE_SLACK:
                raise QuantizeError(f'{what} frame {k}: {name} spans [{a.min():.3g}, '
                                    f'{a.max():.3g}], outside [{lo:g}, {hi:g}] (not '
                                    f'preprocessed as the runtime does?)')
    return feeds


def batched(feeds, size=CALIBRATION_BATCH):
    """Concatenate single frames into batches of at most ``size`` frames."""
    out = []
    for start in range(0, len(feeds), size):
        group = feeds[start:start + size]
        out.append({name: np.concatenate([f[name] for f in group]) for name in INPUT_NAMES})
    return out


def _reader(feeds):
    from onnxruntime.quantization import CalibrationDataReader

    class _Frames(CalibrationDataReader):
        def __init__(self):
            self._it = iter(batched(feeds))

        def get_next(self):
            return next(self._it, None)

    return _Frames()


# ----- graph rewrite ---------------------------------------------------------------------------
def _attribute(node, name, default):
    from onnx import helper
    for a in node.attribute:
        if a.name == name:
            return helper.get_attribute_value(a)
    return default


def _known_shape(model, name):
    for vi in (*model.graph.input, *model.graph.value_info):
        if vi.name == name:
            dims = vi.type.tensor_type.shape.dim
            return [d.dim_value if d.HasField('dim_value') else None for d in dims]
    return None


def space_to_depth_convs(model, max_channels=SPACE_TO_DEPTH_MAX_CHANNELS):
    """Rewrite stride-2 convolutions on few channels as Pad + SpaceToDepth + stride-1 Conv.

    ``y = conv(x, w, stride 2, kernel k)`` equals ``conv(s2d(pad(x)), w', stride 1, kernel
    ceil(k / 2))`` where s2d folds each 2x2 pixel block into 4 channels (DCR order) and ``w'``
    holds ``w`` zero-padded to an even kernel, regrouped the same way. Applies to a Conv whose
    weight is a float32 initializer, group 1, dilation 1, explicit pads and a known input height
    and width. Changes ``model`` in place; returns the names of the rewritten nodes.
    """
    from onnx import helper, numpy_helper, shape_inference
    inferred = shape_inference.infer_shapes(model)
    inits = {i.name: i for i in model.graph.initializer}
    nodes, rewritten = [], []
    for node in model.graph.node:
        w = inits.get(node.input[1]) if node.op_type == 'Conv' and len(node.input) > 1 else None
        shape = _known_shape(inferred, node.input[0]) if w is not None else None
        weight = numpy_helper.to_array(w) if w is not None else None
        usable = (weight is not None and weight.dtype == np.float32 and weight.ndim == 4
                  and shape is not None and len(shape) == 4 and None not in shape[2:]
                  and list(_attribute(node, 'strides', [1, 1])) == [2, 2]
                  and _attribute(node, 'group', 1) == 1
                  and list(_attribute(node, 'dilations', [1, 1])) == [1, 1]
                  and _attribute(node, 'auto_pad', b'NOTSET') in (b'NOTSET', 'NOTSET')
                  and weight.shape[1] <= max_channels and min(weight.shape[2:]) >= 3)
        if not usable:
            nodes.append(node)
            continue
        out_ch, in_ch, kh, kw = weight.shape
        h, w_in = shape[2], shape[3]
        top, left, bottom, right = _attribute(node, 'pads', [0, 0, 0, 0])
        half_h, half_w = (kh + 1) // 2, (kw + 1) // 2
        out_h, out_w = (h + top + bottom - kh) // 2 + 1, (w_in + left + right - kw) // 2 + 1
        # Pad the far sides so the padded input is exactly 2 (out + half - 1) per axis.
        end_h, end_w = 2 * (out_h + half_h - 1) - h - top, 2 * (out_w + half_w - 1) - w_in - left
        if end_h < 0 or end_w < 0:
            nodes.append(node)
            continue
        even = np.zeros((out_ch, in_ch, 2 * half_h, 2 * half_w), np.float32)
        even[:, :, :kh, :kw] = weight
        # w'[o, (p * 2 + q) * C + c, a, b] = w[o, c, 2a + p, 2b + q] (SpaceToDepth's DCR order)
        folded = even.reshape(out_ch, in_ch, half_h, 2, half_w, 2).transpose(0, 3, 5, 1, 2, 4)
        folded = folded.reshape(out_ch, 4 * in_ch, half_h, half_w)
        base = node.name or node.output[0]
        wname, pname = f'{node.input[1]}_space_to_depth', f'{base}_space_to_depth_pads'
        model.graph.initializer.append(numpy_helper.from_array(folded, wname))
        model.graph.initializer.append(numpy_helper.from_array(
            np.array([0, 0, top, left, 0, 0, end_h, end_w], np.int64), pname))
        padded, folded_x = f'{base}_space_to_depth_padded', f'{base}_space_to_depth_input'
        nodes += [
            helper.make_node('Pad', [node.input[0], pname], [padded], name=f'{base}_pad'),
            helper.make_node('SpaceToDepth', [padded], [folded_x], name=f'{base}_space_to_depth',
                             blocksize=2),
            helper.make_node('Conv', [folded_x, wname, *node.input[2:]], list(node.output),
                             name=node.name, kernel_shape=[half_h, half_w], strides=[1, 1],
                             pads=[0, 0, 0, 0], group=1, dilations=[1, 1]),
        ]
        rewritten.append(base)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    used = {i for n in model.graph.node for i in n.input}
    unused = [i for i in model.graph.initializer if i.name not in used]
    for init in unused:
        model.graph.initializer.remove(init)
    return rewritten


# ----- quantisation ----------------------------------------------------------------------------
def read_export(path):
    """Return (onnx ModelProto, metadata dict, ModelConfig) of an fp32 export, or raise."""
    import onnx
    path = pathlib.Path(path)
    if not path.is_file():
        raise QuantizeError(f'{path}: ONNX file not found')
    try:
        model = onnx.load(str(path))
    except Exception as exc:  # onnx raises DecodeError and friends
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise QuantizeError(f'{path}: not a loadable ONNX model ({first})') from None
    meta = {p.key: p.value for p in model.metadata_props}
    if 'model_cfg' not in meta:
        raise QuantizeError(f'{path}: not a monet_ros ONNX export (no model_cfg metadata)')
    if 'quantization' in meta:
        raise QuantizeError(f'{path}: already an int8 file (it has quantization metadata); '
                            f'quantise the fp32 export instead')
    try:
        cfg = configio.from_dict(ModelConfig, json.loads(meta['model_cfg']))
    except (ValueError, TypeError) as exc:
        raise QuantizeError(f'{path}: model_cfg metadata does not fit ModelConfig '
                            f'({exc})') from None
    inputs = tuple(i.name for i in model.graph.input)
    outputs = tuple(o.name for o in model.graph.output)
    if inputs != INPUT_NAMES or outputs != output_names(cfg):
        raise QuantizeError(f'{path}: graph inputs {inputs} / outputs {outputs} are not those '
                            f'of export_onnx {INPUT_NAMES} / {output_names(cfg)}')
    return model, meta, cfg


def quantize_onnx(src, dst, feeds, *, target='cpu', method='minmax', source=''):
    """Write the int8 model of the fp32 export ``src`` to ``dst``; return its quantization record.

    ``feeds`` are calibration frames (``calibration_feed`` dicts, checked against the model);
    ``source`` says where they came from (recorded in the metadata). ``dst`` appears only when
    complete (written beside it, then renamed).
    """
    import onnx
    import onnxruntime
    from onnxruntime.quantization import quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process
    settings = _target_settings(target)
    calibrate_method = _calibration_method(method)
    model, meta, cfg = read_export(src)
    feeds = check_feeds(feeds, cfg)
    dst = pathlib.Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix='monet_quantize_') as tmp:
        tmp = pathlib.Path(tmp)
        rewritten = space_to_depth_convs(model) if settings['space_to_depth'] else []
        onnx.save(model, str(tmp / 'fp32.onnx'))
        try:
            # Shape inference and ONNX Runtime's basic graph optimisations, as its docs advise.
            quant_pre_process(str(tmp / 'fp32.onnx'), str(tmp / 'pre.onnx'))
            quantize_static(
                str(tmp / 'pre.onnx'), str(tmp / 'int8.onnx'), _reader(feeds),
                quant_format=settings['quant_format'], op_types_to_quantize=list(QUANTISED_OPS),
                per_channel=True, reduce_range=False,
                activation_type=settings['activation_type'],
                weight_type=settings['weight_type'], calibrate_method=calibrate_method,
                extra_options={'ActivationSymmetric': settings['symmetric_activations'],
                               'WeightSymmetric': True})
        except (RuntimeError, ValueError, KeyError) as exc:  # onnxruntime's own failures
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
            raise QuantizeError(f'{src}: ONNX Runtime could not quantise it ({first})') from None
        quantised = onnx.load(str(tmp / 'int8.onnx'))
    _drop_unused_opsets(quantised)
    record = {
        'target': target, 'format': 'QDQ',
        'activation_type': 'int8' if settings['symmetric_activations'] else 'uint8',
        'weight_type': 'int8', 'per_channel': True,
        'symmetric_activations': settings['symmetric_activations'],
        'calibration_method': method, 'calibration_frames': int(sum(
            f['image'].shape[0] for f in feeds)),
        'calibration_source': str(source), 'quantised_ops': list(QUANTISED_OPS),
        'space_to_depth': rewritten, 'source_sha256': file_sha256(src),
        'onnxruntime_version': onnxruntime.__version__,
    }
    write_with_metadata(quantised, dst, {**meta, 'quantization': json.dumps(record)})
    return record


def _drop_unused_opsets(model):
    """Keep only the operator sets the nodes use (the pre-processing lists ORT's own domains)."""
    used = {n.domain or '' for n in model.graph.node} | {''}
    keep = [o for o in model.opset_import if (o.domain or '') in used or o.domain == 'ai.onnx']
    del model.opset_import[:]
    model.opset_import.extend(keep)


def write_with_metadata(model, path, metadata):
    """Replace ``model``'s metadata_props with ``metadata``, check it, save it atomically."""
    import onnx
    del model.metadata_props[:]
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = str(key), str(value)
    onnx.checker.check_model(model)
    path = pathlib.Path(path)
    tmp = path.with_name(f'.{path.name}.tmp')
    try:
        onnx.save(model, str(tmp))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def set_metadata(path, **entries):
    """Add or replace metadata entries of the ONNX file ``path`` (JSON unless a string)."""
    import onnx
    model = onnx.load(str(path))
    meta = {p.key: p.value for p in model.metadata_props}
    meta.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in entries.items()})
    write_with_metadata(model, path, meta)


# ----- int8 against fp32 -----------------------------------------------------------------------
def _error_stats(diff):
    return {'mean_abs': float(np.mean(np.abs(diff))), 'max_abs': float(np.max(np.abs(diff)))}


def compare_policies(reference, candidate, feeds):
    """Run two loaded Policies on the same frames; return the error of ``candidate`` per output.

    ``{'frames', 'steering', 'throttle', 'latent_decision', 'attention'}``, each output with
    ``mean_abs`` and ``max_abs`` over frames (and elements); the latent decision is left out
    for a model without one.
    """
    diffs = {'steering': [], 'throttle': [], 'latent_decision': [], 'attention': []}
    frames = 0
    for feed in feeds:
        for i in range(feed['image'].shape[0]):
            image, tmap = feed['image'][i:i + 1], feed['topology_map'][i:i + 1]
            a, b = reference.run_prepared(image, tmap), candidate.run_prepared(image, tmap)
            diffs['steering'].append(b.action[0] - a.action[0])
            diffs['throttle'].append(b.action[1] - a.action[1])
            if a.latent_decision is not None:
                diffs['latent_decision'].append(b.latent_decision - a.latent_decision)
            diffs['attention'].append(b.attention - a.attention)
            frames += 1
    out = {'frames': frames}
    for name, values in diffs.items():
        if values:
            out[name] = _error_stats(np.stack(values))
    return out


def format_errors(errors):
    """Return the ``compare_policies`` result as one line per output."""
    lines = [f'action error int8 vs fp32 on {errors["frames"]} frames (abs, mean / max):']
    for name in ('steering', 'throttle', 'latent_decision', 'attention'):
        if name in errors:
            e = errors[name]
            lines.append(f'  {name:<16} {e["mean_abs"]:.5f} / {e["max_abs"]:.5f}')
    return '\n'.join(lines)

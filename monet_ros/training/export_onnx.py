"""ONNX export of a trained network for the onboard runtime (legacy tracing exporter).

The graph takes ``image`` (B, 1, S, S) and ``topology_map`` (B, 3, 64, 64), batch dynamic, and
returns ``action`` (B, 2), ``latent_decision`` (B, N_d) and ``attention`` (B, T, T). ViTNet
has no latent decision: its second output is ``z_c`` (B, N_d), named so.
"""
import json
import warnings

import numpy as np
import torch
from torch import nn

import monet_ros
# The graph's I/O contract lives with the runtime that checks it (the car needs no torch).
from monet_ros.model.inference import INPUT_NAMES, output_names

DEFAULT_OPSET = 17
__all__ = ['DEFAULT_OPSET', 'INPUT_NAMES', 'ExportWrapper', 'compare_with_torch', 'example_inputs',
           'export_onnx', 'output_names']


class ExportWrapper(nn.Module):
    """Return the tuple (action, latent_decision or z_c, attention) of a MoNet forward."""

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.has_planning = model.cfg.has_planning

    def forward(self, image, topology_map):
        """Run the wrapped model; a tuple, since the exporter wants flat outputs."""
        out = self.model(image, topology_map)
        second = out.latent_decision if self.has_planning else out.z_c
        return out.action, second, out.attention


def example_inputs(model_cfg, batch=2, seed=0):
    """Return random (image, topology_map) tensors in the model's input ranges."""
    gen = torch.Generator().manual_seed(seed)
    size, msize = model_cfg.image_size, model_cfg.map_size
    image = torch.rand(batch, model_cfg.image_channels, size, size, generator=gen) * 2 - 1
    topology_map = torch.rand(batch, model_cfg.map_channels, msize, msize, generator=gen)
    return image, topology_map


def export_onnx(model, path, *, opset=DEFAULT_OPSET, metadata=None):
    """Export ``model`` (a MoNet, put in eval mode) to ``path``; returns the output names.

    ``metadata`` (str -> str) joins the graph's metadata_props, beside model_cfg (JSON), the
    output names and the monet_ros version, so the runtime can check what it loaded.
    """
    import onnx

    from monet_ros import configio
    model.eval()
    names = output_names(model.cfg)
    wrapper = ExportWrapper(model).eval()
    dynamic = {name: {0: 'batch'} for name in (*INPUT_NAMES, *names)}
    with torch.no_grad(), warnings.catch_warnings():
        # The legacy exporter is deliberate: the dynamo one needs onnxscript (not installed).
        warnings.filterwarnings('ignore', message='You are using the legacy TorchScript',
                                category=DeprecationWarning)
        torch.onnx.export(wrapper, example_inputs(model.cfg), str(path), dynamo=False,
                          input_names=list(INPUT_NAMES), output_names=list(names),
                          dynamic_axes=dynamic, opset_version=opset)
    graph = onnx.load(str(path))
    props = {'model_cfg': json.dumps(configio.to_dict(model.cfg)),
             'output_names': ','.join(names), 'monet_ros_version': monet_ros.__version__}
    props.update(metadata or {})
    for key, value in props.items():
        entry = graph.metadata_props.add()
        entry.key, entry.value = str(key), str(value)
    onnx.checker.check_model(graph)
    onnx.save(graph, str(path))
    return names


def compare_with_torch(model, path, *, batch=3, seed=1):
    """Run the ONNX file and the torch model on the same random inputs.

    Returns {output name: max abs difference}.
    """
    import onnxruntime
    model.eval()
    image, topology_map = example_inputs(model.cfg, batch=batch, seed=seed)
    with torch.no_grad():
        expected = ExportWrapper(model)(image, topology_map)
    session = onnxruntime.InferenceSession(str(path), providers=['CPUExecutionProvider'])
    got = session.run(None, {'image': image.numpy(), 'topology_map': topology_map.numpy()})
    names = [o.name for o in session.get_outputs()]
    return {name: float(np.max(np.abs(g - e.numpy()))) for name, g, e in zip(names, got, expected)}

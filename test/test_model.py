"""MoNet network family: shapes, invariants, variant semantics, ONNX export and the benchmark."""
import json
import pathlib

import pytest
import torch

from monet_ros import configio
from monet_ros.cli import main as cli_main
from monet_ros.model.config import cnn_output_side, ModelConfig, VARIANTS
from monet_ros.model.network import build_model, MoNetOutput, move_latent_mean
from monet_ros.model.profile import benchmark, flops_per_frame, format_table

# Tiny but complete: 96 -> 2x2 tokens, narrow layers; every test not about the paper size uses it.
TINY = dict(image_size=96, cnn_channels=8, map_feature_dim=8, planning_token_dim=8,
            attn_dim=8, latent_dim=4, control_pre_hidden=(16,))


def tiny_cfg(**overrides):
    return ModelConfig(**{**TINY, **overrides})


def inputs(cfg, batch, seed=0):
    gen = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 1, cfg.image_size, cfg.image_size, generator=gen) * 2 - 1
    topology_map = torch.rand(batch, 3, cfg.map_size, cfg.map_size, generator=gen)
    return image, topology_map


def check_output(out, cfg, batch):
    assert isinstance(out, MoNetOutput)
    t = cfg.num_tokens
    assert out.action.shape == (batch, 2)
    assert bool((out.action.abs() < 1).all())
    assert out.z_p.shape == (batch, cfg.fusion_dim)
    assert out.z_c.shape == (batch, cfg.decision_dim)
    assert out.attention.shape == (batch, t, t)
    assert bool((out.attention >= 0).all())
    torch.testing.assert_close(out.attention.sum(dim=-1), torch.ones(batch, t))
    if cfg.variant == 'vitnet':
        assert out.latent_decision is None
    else:
        assert out.latent_decision.shape == (batch, cfg.decision_dim)
    for tensor in out:
        assert tensor is None or bool(torch.isfinite(tensor).all())


def test_cnn_arithmetic_known_answers():
    """The pinned paddings give 224 -> 6x6 and 64 -> 1x1; the tiny size gives 2x2."""
    assert cnn_output_side(224) == 6
    assert cnn_output_side(64) == 1
    assert cnn_output_side(96) == 2
    assert cnn_output_side(128) == 3
    cfg = ModelConfig()
    assert (cfg.num_tokens, cfg.token_dim, cfg.fusion_dim, cfg.decision_dim) == (36, 65, 129, 16)
    assert ModelConfig(variant='monet_iden').decision_dim == 129
    with pytest.raises(ValueError, match='image_size'):
        ModelConfig(image_size=8)


@pytest.mark.slow
@pytest.mark.parametrize('variant', VARIANTS)
def test_paper_size_forward(variant):
    """One batch-2 forward per variant at the paper's size: 36 tokens, 129-d z_p, 16-d h_d."""
    torch.manual_seed(0)
    cfg = ModelConfig(variant=variant)
    model = build_model(cfg).eval()
    with torch.no_grad():
        out = model(*inputs(cfg, 2))
    check_output(out, cfg, 2)
    assert out.attention.shape == (2, 36, 36)
    assert out.z_p.shape == (2, 129)


@pytest.mark.slow
@pytest.mark.parametrize('variant', VARIANTS)
@pytest.mark.parametrize('image_size', [96, 128])
def test_tiny_forward_train_mode(variant, image_size):
    """Token count follows image_size; shapes and attention rows hold in train mode too."""
    cfg = tiny_cfg(variant=variant, image_size=image_size)
    model = build_model(cfg).train()
    out = model(*inputs(cfg, 3))
    check_output(out, cfg, 3)
    assert out.attention.shape[1] == cnn_output_side(image_size) ** 2


def test_eval_is_deterministic_and_train_uses_dropout():
    """Eval forwards repeat bit for bit; train-mode forwards differ (dropout 0.3 is active)."""
    torch.manual_seed(0)
    cfg = tiny_cfg()
    model = build_model(cfg)
    image, topology_map = inputs(cfg, 4)
    model.eval()
    with torch.no_grad():
        first, second = model(image, topology_map), model(image, topology_map)
    for a, b in zip(first, second):
        assert torch.equal(a, b)
    model.train()
    with torch.no_grad():
        assert not torch.equal(model(image, topology_map).z_p, model(image, topology_map).z_p)


@pytest.mark.parametrize('variant', VARIANTS)
def test_module_parameters_partition(variant):
    """Perception, planning and control together hold every parameter exactly once."""
    model = build_model(tiny_cfg(variant=variant))
    groups = model.module_parameters()
    assert set(groups) == {'perception', 'planning', 'control'}
    listed = [id(p) for group in groups.values() for _, p in group]
    assert len(listed) == len(set(listed))
    assert set(listed) == {id(p) for p in model.parameters()}
    names = {key: {n for n, _ in group} for key, group in groups.items()}
    assert any(n.startswith('perception.image_cnn') for n in names['perception'])
    assert any(n.startswith('perception.map_fc') for n in names['perception'])
    assert 'control.fc.weight' in names['control']
    assert bool(names['planning']) == (variant in ('monet', 'monet_mul', 'monet_nolgc'))


@pytest.mark.slow
@pytest.mark.parametrize('variant', VARIANTS)
def test_top_down_modulation_per_variant(variant):
    """a = tanh(MLP_post(x_mod)) with x_mod = z_c + h, z_c * h, z_c (vitnet); Iden: h = z_p."""
    torch.manual_seed(1)
    cfg = tiny_cfg(variant=variant)
    model = build_model(cfg).eval()
    with torch.no_grad():
        out = model(*inputs(cfg, 3))
        z_c, h = out.z_c, out.latent_decision
        if variant == 'monet_mul':
            x_mod = z_c * h
        elif variant == 'vitnet':
            x_mod = z_c
        else:
            x_mod = z_c + h
        torch.testing.assert_close(out.action, torch.tanh(model.control.mlp_post(x_mod)))
        # z_c is FC(MLP_pre(z_p)), whatever the variant.
        torch.testing.assert_close(z_c, model.control.fc(model.control.mlp_pre(out.z_p)))
    if variant == 'monet_iden':
        assert torch.equal(h, out.z_p)


@pytest.mark.slow
def test_moving_the_latent_mean_keeps_every_action_and_centres_h_d():
    """h_d - m and FC bias + m: the same actions, h_d shifted by m; refused where it is not."""
    torch.manual_seed(3)
    cfg = tiny_cfg()
    model = build_model(cfg).eval()
    x = inputs(cfg, 6)
    with torch.no_grad():
        before = model(*x)
        mean = before.latent_decision.mean(dim=0)
        move_latent_mean(model, mean)
        after = model(*x)
    torch.testing.assert_close(after.action, before.action, rtol=0, atol=1e-6)
    torch.testing.assert_close(after.latent_decision, before.latent_decision - mean)
    torch.testing.assert_close(after.latent_decision.mean(dim=0), torch.zeros(cfg.latent_dim),
                               rtol=0, atol=1e-6)
    for bad in (dict(variant='monet_mul'), dict(variant='vitnet'), dict(variant='monet_iden'),
                dict(latent_softmax=True)):
        with pytest.raises(ValueError, match='additive|softmax'):
            move_latent_mean(build_model(tiny_cfg(**bad)), mean)
    with pytest.raises(ValueError, match='values'):
        move_latent_mean(model, torch.zeros(cfg.latent_dim + 1))


def test_latent_softmax_and_flatten_readout():
    """Softmax-with-temperature h_d lies on the simplex; 'flatten' read-out sees all tokens."""
    cfg = tiny_cfg(latent_softmax=True, latent_temperature=0.5)
    model = build_model(cfg).eval()
    with torch.no_grad():
        h = model(*inputs(cfg, 3)).latent_decision
    assert bool((h > 0).all())
    torch.testing.assert_close(h.sum(dim=1), torch.ones(3))
    flat = build_model(tiny_cfg(planning_readout='flatten'))
    assert flat.planning.readout.in_features == (8 + 1) * flat.cfg.fusion_dim
    with torch.no_grad():
        check_output(flat.eval()(*inputs(flat.cfg, 2)), flat.cfg, 2)


def test_matrix_planning_norm_normalises_the_whole_token_matrix():
    """'matrix' (authors' release): one LayerNorm over all 129 x 65 values, one after MSA."""
    cfg = tiny_cfg(planning_norm='matrix')
    model = build_model(cfg).eval()
    block = model.planning.encoder
    width = cfg.planning_token_dim + cfg.pos_channels
    assert tuple(block.norm_in.normalized_shape) == (cfg.fusion_dim, width)
    assert tuple(block.norm_post.normalized_shape) == (cfg.fusion_dim, width)
    # Hand check: with unit affine weights, LN over the matrix leaves each sample's whole
    # token matrix with mean 0 and variance 1, while single tokens keep their own offsets.
    tokens = torch.randn(3, cfg.fusion_dim, width) * 4.0 + torch.arange(cfg.fusion_dim)[:, None]
    with torch.no_grad():
        normed = block.norm_in(tokens)
    torch.testing.assert_close(normed.mean(dim=(1, 2)), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(normed.var(dim=(1, 2), unbiased=False), torch.ones(3),
                               atol=1e-4, rtol=0)
    assert float(normed.mean(dim=2).std()) > 0.5
    with torch.no_grad():
        check_output(model(*inputs(cfg, 2)), cfg, 2)
    token = build_model(tiny_cfg())
    assert tuple(token.planning.encoder.norm_attn.normalized_shape) == (width,)
    with pytest.raises(ValueError, match='planning_norm'):
        tiny_cfg(planning_norm='batch')


def test_config_rejects_bad_values():
    """Unknown variant or read-out, and impossible sizes, are refused with the field's name."""
    with pytest.raises(ValueError, match='variant'):
        ModelConfig(variant='monet_xl')
    with pytest.raises(ValueError, match='planning_readout'):
        ModelConfig(planning_readout='max')
    with pytest.raises(ValueError, match='latent_dim'):
        ModelConfig(latent_dim=0)
    with pytest.raises(configio.ConfigError, match='unknown key'):
        configio.from_dict(ModelConfig, {'n_heads': 2})


def test_model_yaml_equals_dataclass_defaults():
    """config/model.yaml holds exactly the dataclass defaults."""
    assert configio.load_yaml('config/model.yaml') == configio.to_dict(ModelConfig())


def test_bad_inputs_raise_clear_errors():
    """Wrong shapes, channel counts or batch mismatches name the offending input."""
    cfg = tiny_cfg()
    model = build_model(cfg).eval()
    image, topology_map = inputs(cfg, 2)
    with pytest.raises(ValueError, match='image: expected shape'):
        model(image[:, :, :64, :64], topology_map)
    with pytest.raises(ValueError, match='topology_map: expected shape'):
        model(image, topology_map[:, :1])
    with pytest.raises(ValueError, match='batch sizes differ'):
        model(image, topology_map[:1])
    with pytest.raises(ValueError, match='floating-point'):
        model(image.to(torch.uint8), topology_map)


class _ExportWrapper(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, image, topology_map):
        out = self.model(image, topology_map)
        return out.action, out.latent_decision, out.z_p, out.z_c, out.attention


@pytest.mark.slow
def test_onnx_export_matches_torch(tmp_path):
    """The legacy (tracing) exporter writes the model; onnxruntime agrees at another batch size."""
    import onnxruntime
    torch.manual_seed(0)
    cfg = tiny_cfg()
    wrapper = _ExportWrapper(build_model(cfg)).eval()
    names = ['action', 'latent_decision', 'z_p', 'z_c', 'attention']
    path = tmp_path / 'monet.onnx'
    with _no_tracer_warnings():
        torch.onnx.export(wrapper, inputs(cfg, 2), str(path), dynamo=False,
                          input_names=['image', 'topology_map'], output_names=names,
                          dynamic_axes={k: {0: 'batch'}
                                        for k in ['image', 'topology_map', *names]})
    session = onnxruntime.InferenceSession(str(path), providers=['CPUExecutionProvider'])
    image, topology_map = inputs(cfg, 3, seed=5)
    got = session.run(None, {'image': image.numpy(), 'topology_map': topology_map.numpy()})
    with torch.no_grad():
        want = wrapper(image, topology_map)
    for name, g, w in zip(names, got, want):
        torch.testing.assert_close(torch.from_numpy(g), w, atol=1e-5, rtol=1e-4, msg=name)


class _no_tracer_warnings:
    """Fail if tracing warns that Python control flow depends on tensor data."""

    def __enter__(self):
        import warnings
        self._catch = warnings.catch_warnings(record=True)
        self._records = self._catch.__enter__()
        warnings.simplefilter('always')
        return self

    def __exit__(self, *exc):
        self._catch.__exit__(*exc)
        tracer = [str(r.message) for r in self._records
                  if issubclass(r.category, torch.jit.TracerWarning)]
        assert not tracer, tracer
        return False


def expected_flops(cfg):
    """Count 2 * multiply-adds of every conv, linear and attention matmul, by hand."""
    def trunk(in_channels, side):
        c, total = cfg.cnn_channels, 0
        for conv_index, (kernel, stride, padding) in enumerate(
                [(7, 2, 3), (3, 2, 0), (3, 1, 1), (3, 2, 0), (3, 2, 1), (3, 2, 0)]):
            side = (side + 2 * padding - kernel) // stride + 1
            if conv_index % 2 == 0:
                total += 2 * c * (in_channels if conv_index == 0 else c) * kernel ** 2 * side ** 2
        return total

    def block(tokens, width):
        d, hidden = cfg.attn_dim, int(round(width * cfg.mlp_ratio))
        linear = 3 * width * d + d * width + 2 * width * hidden
        return 2 * tokens * linear + 2 * 2 * tokens * tokens * d

    def chain(sizes):
        return sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:]))

    total = trunk(cfg.image_channels, cfg.image_size) + trunk(cfg.map_channels, cfg.map_size)
    total += block(cfg.num_tokens, cfg.token_dim)
    total += 2 * cfg.cnn_channels * cfg.map_grid ** 2 * cfg.map_feature_dim
    if cfg.variant in ('monet', 'monet_mul', 'monet_nolgc'):
        width = cfg.planning_token_dim + cfg.pos_channels
        total += 2 * cfg.fusion_dim * cfg.planning_token_dim + block(cfg.fusion_dim, width)
        total += 2 * width * cfg.latent_dim
    n = cfg.decision_dim
    total += chain((cfg.fusion_dim, *cfg.control_pre_hidden, n)) + 2 * n * n
    total += chain((n, *cfg.control_post_hidden, cfg.action_dim))
    return total


@pytest.mark.slow
@pytest.mark.parametrize('variant', ['monet', 'vitnet', 'monet_iden'])
def test_flop_count_known_answer(variant):
    """FlopCounterMode's total equals a hand count of the layers (tiny and paper size)."""
    for cfg in (tiny_cfg(variant=variant), ModelConfig(variant=variant)):
        assert flops_per_frame(build_model(cfg), cfg) == expected_flops(cfg)


@pytest.mark.slow
def test_bench_cli_writes_json(tmp_path, capsys):
    """`monet-ros bench-model` prints one row per variant and writes the same as JSON."""
    cfg_path = tmp_path / 'tiny.yaml'
    configio.save_yaml(tiny_cfg(), cfg_path)
    out_path = tmp_path / 'bench.json'
    rc = cli_main(['bench-model', '--config', str(cfg_path), '--batch', '2', '--steps', '1',
                   '--variants', 'monet', 'vitnet', '--out', str(out_path)])
    assert rc == 0
    result = json.loads(out_path.read_text())
    assert [r['variant'] for r in result['rows']] == ['monet', 'vitnet']
    assert result['torch_version'] == torch.__version__ and result['threads'] >= 1
    for row in result['rows']:
        cfg = tiny_cfg(variant=row['variant'])
        assert row['parameters'] == sum(p.numel() for p in build_model(cfg).parameters())
        assert row['flops_per_frame'] == expected_flops(cfg)
        assert row['infer_ms_per_frame'] > 0 and row['train_step_ms'] > 0
        # The training step in both layouts, timed alternately; the ratio of the two.
        assert row['train_step_ms_channels_last'] > 0
        assert row['channels_last_speedup'] == pytest.approx(
            row['train_step_ms'] / row['train_step_ms_channels_last'])
    printed = capsys.readouterr().out
    assert format_table(result).splitlines()[0] in printed
    assert rc == 0 and 'vitnet' in printed
    with pytest.raises(ValueError, match='batch'):
        benchmark(base_cfg=tiny_cfg(), batch=1)


# Paper-size parameter counts, by hand (conv trunks have no bias, each conv is followed by a
# BatchNorm with 2 x 64 parameters; tokens are 65 wide, attention 64, MLP hidden 130):
#   image trunk 1*64*49 + 2*(64*64*9) + 3*128 = 77,248; map trunk 3*64*49 + 2*36,864 + 384
#   = 83,520; image positions 36; map FC 64*64 + 64 = 4,160; an encoder block: 2 LayerNorms
#   (260) + Q, K, V 3*(65*64 + 64) + proj 64*65 + 65 + MLP (65*130 + 130) + (130*65 + 65)
#   = 34,252. Perception 199,216.
#   Planning: embed 1*64 + 64, positions 129, block 34,252, read-out 65*16 + 16: 35,565.
#   Control: 129*256 + 256, 256*256 + 256, 256*16 + 16, FC 16*16 + 16, post 16*2 + 2: 103,490.
#   MoNet-Iden's control works at 129 wide: 33,280 + 65,792 + 33,153 + 16,770 + 260 = 149,255.
PUBLISHED_PARAMETERS = {'monet': 338_271, 'vitnet': 302_706, 'monet_mul': 338_271,
                        'monet_iden': 348_471, 'monet_nolgc': 338_271}
# FLOPs per frame at 224x224, batch 1 (2 x multiply-adds), from the hand count above in
# expected_flops, written out so a change to either side shows.
PUBLISHED_FLOPS = {'monet': 369_082_632, 'vitnet': 356_150_624, 'monet_mul': 369_082_632,
                   'monet_iden': 356_241_702, 'monet_nolgc': 369_082_632}


@pytest.mark.parametrize('variant', VARIANTS)
def test_published_parameter_and_flop_counts(variant):
    """The counts the README publishes equal the built network's and the hand counts."""
    import re

    from monet_ros.model.profile import count_parameters
    cfg = ModelConfig(variant=variant)
    model = build_model(cfg)
    assert count_parameters(model) == PUBLISHED_PARAMETERS[variant]
    assert flops_per_frame(model, cfg) == PUBLISHED_FLOPS[variant]
    readme = (pathlib.Path(__file__).resolve().parents[1] / 'README.md').read_text()
    row = re.search(rf'^\| {variant} \| ([\d,]+) \| ([\d.]+) \|', readme, re.M)
    assert row, f'README has no bench-model row for {variant}'
    assert int(row.group(1).replace(',', '')) == PUBLISHED_PARAMETERS[variant]
    assert float(row.group(2)) == round(PUBLISHED_FLOPS[variant] / 1e9, 3)

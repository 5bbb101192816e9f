"""Benchmark of the MoNet variants: parameters, FLOPs per frame, inference and training-step time.

Backs ``monet-ros bench-model``; torch is imported inside the functions so the CLI stays light.
"""
import datetime
import json
import os
import platform

from monet_ros import configio, machine
from monet_ros.model.config import ModelConfig, VARIANTS

TABLE_COLUMNS = (
    ('variant', 'variant', '{}'),
    ('parameters', 'params', '{:,}'),
    ('flops_per_frame', 'GFLOP/frame', '{:.3f}'),
    ('infer_ms_per_frame', 'infer ms/frame (B=1)', '{:.2f}'),
    ('train_step_ms', 'train ms/step', '{:.1f}'),
    ('train_step_ms_channels_last', 'channels_last', '{:.1f}'),
    ('channels_last_speedup', 'x', '{:.2f}'),
)


# The ISA flags that decide these figures (AVX2 / AVX-512 GEMMs, native bf16), as recorded.
ISA_FLAGS = ('avx2', 'fma', 'avx512f', 'avx512_vnni', 'avx512_bf16', 'amx_tile', 'amx_bf16')


def random_batch(cfg, batch, *, seed=0):
    """Return (image, topology_map, target_action) random tensors shaped for ``cfg``."""
    import torch
    gen = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, cfg.image_channels, cfg.image_size, cfg.image_size,
                       generator=gen) * 2 - 1
    topology_map = torch.rand(batch, cfg.map_channels, cfg.map_size, cfg.map_size, generator=gen)
    target = torch.rand(batch, cfg.action_dim, generator=gen) * 2 - 1
    return image, topology_map, target


def count_parameters(model):
    """Return the number of trainable scalars in ``model``."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def flops_per_frame(model, cfg):
    """Return the FLOPs of one eval-mode forward at batch 1, as torch.utils.flop_counter counts.

    FlopCounterMode counts matmul-like ops (conv, linear, bmm) at 2 FLOPs per multiply-add;
    normalisation, pooling, softmax and activations are not counted.
    """
    import torch
    from torch.utils.flop_counter import FlopCounterMode
    image, topology_map, _ = random_batch(cfg, 1)
    model.eval()
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(image, topology_map)
    return int(counter.get_total_flops())


def _median(values):
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def inference_ms(model, cfg, *, steps=5, warmup=2):
    """Median wall time in ms of an eval-mode forward at batch 1 (no autograd)."""
    import time

    import torch
    image, topology_map, _ = random_batch(cfg, 1)
    model.eval()
    times = []
    with torch.no_grad():
        for i in range(warmup + steps):
            start = time.perf_counter()
            model(image, topology_map)
            if i >= warmup:
                times.append((time.perf_counter() - start) * 1e3)
    return _median(times)


def train_step_ms(model, cfg, loss_cfg, *, batch=64, steps=5, warmup=1):
    """Median wall time in ms of forward + compute_losses + backward + Adam step at ``batch``.

    Timed in both activation layouts (TrainConfig.memory_format), each on its own copy of
    ``model`` (the same weights), the copies' steps alternating so a noisy machine slows them
    alike; returns {'contiguous': ms, 'channels_last': ms}.
    """
    import copy
    import time

    import torch

    from monet_ros.model.losses import compute_losses
    image, topology_map, target = random_batch(cfg, batch)
    runs = {}
    for name, fmt in (('contiguous', torch.contiguous_format),
                      ('channels_last', torch.channels_last)):
        net = copy.deepcopy(model).to(memory_format=fmt).train()
        inputs = (image.contiguous(memory_format=fmt), topology_map.contiguous(memory_format=fmt))
        runs[name] = (net, inputs, torch.optim.Adam(net.parameters(), lr=3e-4), [])
    for i in range(warmup + steps):
        for net, inputs, optimizer, times in runs.values():
            start = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            losses = compute_losses(net(*inputs), target, loss_cfg, cfg.variant)
            losses['total'].backward()
            optimizer.step()
            if i >= warmup:
                times.append((time.perf_counter() - start) * 1e3)
    return {name: _median(run[3]) for name, run in runs.items()}


def benchmark(*, base_cfg=None, variants=VARIANTS, batch=64, steps=5, threads=None, seed=0):
    """Measure every variant of ``base_cfg`` (paper defaults if None); return a JSON-safe dict."""
    import torch

    from monet_ros.model.losses import LossConfig
    from monet_ros.model.network import build_model
    if batch < 2:
        # BatchNorm on the map's 1x1 feature needs more than one value per channel in training.
        raise ValueError(f'--batch must be >= 2 for the training step, got {batch}')
    if steps < 1:
        raise ValueError(f'--steps must be >= 1, got {steps}')
    if threads is not None:
        torch.set_num_threads(int(threads))
    base_cfg = base_cfg or ModelConfig()
    loss_cfg = LossConfig()
    rows = []
    for variant in variants:
        cfg = configio.merge(ModelConfig, base_cfg, {'variant': variant})
        torch.manual_seed(seed)
        model = build_model(cfg)
        rows.append({
            'variant': variant,
            'parameters': count_parameters(model),
            'flops_per_frame': flops_per_frame(model, cfg),
            'infer_ms_per_frame': inference_ms(model, cfg, steps=steps),
        })
        step = train_step_ms(model, cfg, loss_cfg, batch=batch, steps=steps)
        rows[-1].update({'train_step_ms': step['contiguous'],
                         'train_step_ms_channels_last': step['channels_last'],
                         'channels_last_speedup': step['contiguous'] / step['channels_last']})
    return {
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'torch_version': torch.__version__,
        'threads': torch.get_num_threads(),
        'cpu_count': os.cpu_count(),
        'machine': platform.machine(),
        'processor': platform.processor(),
        'cpu': machine.cpu_model(),
        'cpu_flags': sorted(machine.cpu_flags() & set(ISA_FLAGS)),
        'python': platform.python_version(),
        'device': 'cpu',
        'batch': batch,
        'steps': steps,
        'model_cfg': configio.to_dict(base_cfg),
        'loss_cfg': configio.to_dict(loss_cfg),
        'rows': rows,
    }


def format_table(result):
    """Return the benchmark ``result`` as a fixed-width text table, one row per variant."""
    rows = []
    for row in result['rows']:
        values = dict(row, flops_per_frame=row['flops_per_frame'] / 1e9)
        rows.append([fmt.format(values[key]) for key, _, fmt in TABLE_COLUMNS])
    headers = [title for _, title, _ in TABLE_COLUMNS]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    lines = ['  '.join(h.rjust(w) for h, w in zip(headers, widths)),
             '  '.join('-' * w for w in widths)]
    lines += ['  '.join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
    lines.append(f'torch {result["torch_version"]}, {result["threads"]} thread(s), '
                 f'train batch {result["batch"]}, median of {result["steps"]} step(s), '
                 f'{result["date"]}; train ms/step in the contiguous (NCHW) layout, beside '
                 "channels_last (NHWC, the trainer's default) and its speed-up")
    return '\n'.join(lines)


def add_arguments(parser):
    """Register the ``bench-model`` options."""
    parser.add_argument('--batch', type=int, default=64, help='training-step batch size')
    parser.add_argument('--steps', type=int, default=5, help='timed repetitions (median)')
    parser.add_argument('--out', metavar='FILE.json', help='also write the results as JSON')
    parser.add_argument('--config', metavar='MODEL.yaml',
                        help='ModelConfig YAML (default: paper defaults)')
    parser.add_argument('--variants', nargs='+', choices=VARIANTS, default=list(VARIANTS),
                        help='variants to measure (default: all)')
    parser.add_argument('--threads', type=int, help='torch intra-op threads (default: torch)')


def run(args):
    """Run the benchmark, print the table and write the JSON file if asked; return 0."""
    try:
        base_cfg = configio.load(ModelConfig, args.config)
        result = benchmark(base_cfg=base_cfg, variants=args.variants, batch=args.batch,
                           steps=args.steps, threads=args.threads)
    except (configio.ConfigError, ValueError) as exc:
        print(f'bench-model: {exc}')
        return 2
    print(format_table(result))
    if args.out:
        with open(args.out, 'w', encoding='utf-8') as f:
            json.dump(result, f, indent=2)
            f.write('\n')
        print(f'wrote {args.out}')
    return 0

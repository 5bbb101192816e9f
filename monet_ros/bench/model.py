"""The model section: the network per frame beside its baseline and the compute floor.

Eager torch (baseline), ONNX Runtime fp32, fp32 with I/O binding, int8, and the
preprocessing; FLOPs per frame over the GEMM rates measured here; and what backend ``auto``
picks (``model.backend_choice``) with each candidate's figures.
"""
import pathlib
import tempfile
import time


from monet_ros.bench.harness import (gemm_rates, INT8_TARGET_SPEEDUP, interleaved, paced, ratio,
                                     row)


def model_flops(model, cfg):
    """Return (all FLOPs, convolution FLOPs) of one batch-1 forward (torch's flop counter)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from monet_ros.model.profile import random_batch
    image, topology_map, _ = random_batch(cfg, 1)
    model.eval()
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(image, topology_map)
    counts = counter.get_flop_counts().get('Global', {})
    conv = sum(v for op, v in counts.items() if 'convolution' in str(op))
    return int(counter.get_total_flops()), int(conv)


def _model_files(settings, tmp):
    """Return (checkpoint, fp32 ONNX export, how the export was found) for the settings."""
    from monet_ros import reference
    from monet_ros.hashing import file_sha256
    from monet_ros.model.inference import Policy
    if settings.model == 'reference':
        files = reference.verify(['monet_ref.pt', 'monet_ref.onnx'])
        return files['monet_ref.pt'], files['monet_ref.onnx'], 'shipped reference export'
    ckpt = pathlib.Path(settings.model)
    if ckpt.suffix.lower() == '.onnx':
        raise ValueError(f'--model takes a .pt checkpoint (the torch baseline needs it), got '
                         f'{ckpt}')
    beside = ckpt.with_suffix('.onnx')
    if beside.is_file():
        recorded = Policy.load(beside, backend='onnx').checkpoint_sha256
        if recorded == file_sha256(ckpt):
            return ckpt, beside, f'{beside} (records this checkpoint)'
    from monet_ros.model.checkpoint import load_model
    from monet_ros.training.export_onnx import export_onnx
    model, _ = load_model(ckpt)
    out = pathlib.Path(tmp) / 'model.onnx'
    export_onnx(model, out, metadata={'checkpoint_sha256': file_sha256(ckpt)})
    return ckpt, out, 'exported here from the checkpoint'


def _auto_choice(settings, fp32_path, int8_path, threads):
    """Return backend auto's choice record, measured now.

    For the shipped model: its folder, as the monet node sees it, and the machine's cache is
    updated. For another checkpoint: this run's fp32 and int8 files, not cached.
    """
    from monet_ros import reference
    from monet_ros.model import backend_choice
    if settings.model == 'reference':
        reference.verify()
        return backend_choice.choose(reference.HERE, num_threads=threads, refresh=True)
    return backend_choice.choose([fp32_path, int8_path], num_threads=threads, use_cache=False)


def model_section(settings):
    """Time the network per frame on each backend, beside eager torch and the compute floor."""
    from monet_ros.model.inference import Policy
    from monet_ros.model.quantize import compare_policies, quantize_onnx
    from monet_ros.training.cli_export import calibration_sets, sim_frames
    threads = settings.threads
    with tempfile.TemporaryDirectory(prefix='monet_bench_') as tmp:
        ckpt, fp32_path, found = _model_files(settings, tmp)
        torch_policy = Policy.load(ckpt, backend='torch', num_threads=threads)
        fp32 = Policy.load(fp32_path, backend='onnx', num_threads=threads)
        bound = Policy.load(fp32_path, backend='onnx', num_threads=threads, io_binding=True)
        cfg = fp32.model_cfg
        t0 = time.perf_counter()
        feeds, source, evals, eval_source = calibration_sets(
            settings.calibration, cfg, frames=settings.calibration_frames,
            eval_frames=settings.eval_frames, seed=settings.seed)
        int8_path = pathlib.Path(tmp) / 'model.int8.onnx'
        record = quantize_onnx(fp32_path, int8_path, feeds, source=source)
        quantise_s = time.perf_counter() - t0
        int8 = Policy.load(int8_path, backend='onnx', num_threads=threads)
        errors = compare_policies(fp32, int8, evals)
        # Raw frames for the timing: a few distinct simulator frames, cycled.
        raw = sim_frames(8, worlds=('heldout',), seed=settings.seed + 1)
        prepared = [fp32.prepare(frame, tmap) for frame, tmap in raw]

        def network(policy):
            return lambda i: policy.run_prepared(*prepared[i % len(prepared)])

        runs = interleaved({
            'torch_eager': network(torch_policy), 'onnx_fp32': network(fp32),
            'onnx_fp32_io_binding': network(bound), 'onnx_int8': network(int8),
            'preprocess': lambda i: fp32.prepare(*raw[i % len(raw)]),
        }, settings)
        # As the node runs it: one call a camera period, idle between (stack_rate_hz).
        paced_runs = paced({'onnx_fp32': network(fp32), 'onnx_int8': network(int8)}, settings,
                           1.0 / settings.stack_rate_hz, calls=min(settings.frames, 60))
        auto = _auto_choice(settings, fp32_path, int8_path, threads)
    from monet_ros.model.checkpoint import load_model
    flops, conv_flops = model_flops(load_model(ckpt)[0], cfg)
    rates = gemm_rates(threads)
    fp32_rate = max(rates['torch_fp32_gflops'], rates['onnxruntime_fp32_gflops'])
    floor_fp32 = flops / fp32_rate / 1e6
    floor_int8 = (conv_flops / rates['onnxruntime_int8_gops']
                  + (flops - conv_flops) / fp32_rate) / 1e6
    base = runs['torch_eager']
    rows = [
        row('torch_eager', 'torch eager fp32 (baseline)', base, floor_ms=floor_fp32),
        row('onnx_fp32', 'ONNX Runtime fp32', runs['onnx_fp32'], floor_ms=floor_fp32,
            ratios={'torch_eager': ratio(base, runs['onnx_fp32'])}),
        row('onnx_int8', 'ONNX Runtime int8 (QDQ, CNN trunks)', runs['onnx_int8'],
            floor_ms=floor_int8,
            ratios={'torch_eager': ratio(base, runs['onnx_int8']),
                    'onnx_fp32': ratio(runs['onnx_fp32'], runs['onnx_int8'])}),
        row('onnx_fp32_io_binding', 'ONNX Runtime fp32, I/O binding (preallocated buffers)',
            runs['onnx_fp32_io_binding'], floor_ms=floor_fp32,
            ratios={'onnx_fp32': ratio(runs['onnx_fp32'], runs['onnx_fp32_io_binding'])}),
        row('preprocess', 'preprocessing (crop, resize, scale; map to float)',
            runs['preprocess']),
        row('onnx_fp32_paced', f'ONNX Runtime fp32, one call every '
            f'{1e3 / settings.stack_rate_hz:.0f} ms (as the node runs it)',
            paced_runs['onnx_fp32'],
            ratios={'onnx_fp32': ratio(runs['onnx_fp32'], paced_runs['onnx_fp32'])}),
        row('onnx_int8_paced', f'ONNX Runtime int8, one call every '
            f'{1e3 / settings.stack_rate_hz:.0f} ms (as the node runs it)',
            paced_runs['onnx_int8'],
            ratios={'onnx_int8': ratio(runs['onnx_int8'], paced_runs['onnx_int8'])}),
    ]
    for r in rows:
        if 'floor_ms' in r:
            r['x_floor'] = r['p50_ms'] / r['floor_ms']
    speedup = rows[2]['ratios']['onnx_fp32']['median']
    return {
        'title': f'model per frame, batch 1, {threads} thread(s) ({cfg.variant}, '
                 f'{cfg.image_size}x{cfg.image_size} image + {cfg.map_size}x{cfg.map_size} map)',
        'rows': rows,
        'model': {'checkpoint': str(ckpt), 'onnx': str(fp32_path), 'onnx_found': found},
        'flops_per_frame': flops, 'conv_flops_per_frame': conv_flops,
        'gemm_rates': rates,
        'floor': {'fp32': 'FLOPs / best fp32 GEMM rate (torch.mm, ORT MatMul)',
                  'int8': 'conv FLOPs / ORT MatMulInteger u8xs8 rate + other FLOPs / fp32 rate',
                  'counts': 'convolutions and matmuls only (torch flop counter); pooling, '
                            'norms, softmax and memory traffic are not in the floor'},
        'int8': {'quantization': record, 'quantise_s': quantise_s,
                 'action_error_vs_fp32': errors, 'evaluation_source': eval_source,
                 'speedup_vs_onnx_fp32': speedup, 'target_speedup': INT8_TARGET_SPEEDUP,
                 'target_met': bool(speedup >= INT8_TARGET_SPEEDUP)},
        'auto': auto,
    }

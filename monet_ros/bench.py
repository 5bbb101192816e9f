"""``monet-ros bench``: how fast the onboard pieces run on this machine, each beside a baseline.

Every figure is a per-call wall time in ms: its p50 and p99 within each repeat, the median of
those over ``--repeats``, and their spread (min, max) over repeats. Figures that are compared
run interleaved in one process, in blocks of ``--block`` consecutive calls whose order rotates,
so a noisy machine (other jobs on the cores) slows them alike and their ratio holds, while each
call finds its own weights in cache as consecutive frames do; each ratio is the median of the
per-repeat ratios of p50s, with its spread.

Sections (``SECTIONS``, each a function of the settings returning a dict with ``rows``):

- model: the network per frame at batch 1 on prepared inputs (``Policy.run_prepared``): eager
  torch (baseline), ONNX Runtime fp32, the same with I/O binding (preallocated buffers), ONNX
  Runtime int8 (quantised here from the fp32 export with ``model.quantize``), plus the
  preprocessing. Beside them the compute floor: FLOPs per
  frame (torch's flop counter: convolutions and matmuls) over the GEMM throughput measured on
  the same threads; for int8 the convolutions over the int8 GEMM rate (ONNX Runtime
  MatMulInteger, u8 x s8) and the rest over the fp32 one.
- camera: the camera rule (sensors/camera_input.py) per frame, message fields to model input,
  for the D435i's streams (mono8 848x480, rgb8 1280x720, jpeg) beside the training camera's
  own mono8 640x480, which it passes through.
- localisation: ``ScanLocaliser.update`` per 1081-beam scan, default beam subsampling and all
  beams, against the 25 ms scan period (40 Hz).
- topology_map: ``render_topology_map`` per pose along held-out routes, against 25 ms.
- interpreter: the decoder's ``predict_proba`` + entropy per latent decision, against the
  camera period (1/15 s).
- replay: reading + decoding a recorded MCAP bag (camera frames and scans), per message and as
  a multiple of real time.
- stack: the real nodes over DDS on loopback (the sim's camera at ``--stack-rate``, 30 Hz, its
  virtual Arduino driven by the serial bridge, as in ``monet-ros up sim``), ``--stack-duration``
  seconds per variant (``STACK_VARIANTS``: the baseline, each lever alone, the shipped
  defaults). The nodes write per-message timestamps (their ``trace_file``, nodes/trace.py);
  from those come the per-hop latencies (camera publish -> monet receive -> command publish ->
  serial write, and end to end), the frames counted at every node, and from /proc the CPU of
  each process. Beside them the frame read of the monet node, copy against zero-copy view.

The JSON keeps the machine, the library versions, the threads and the settings beside the
sections, as a list; another section adds one entry to ``SECTIONS``.
"""
import dataclasses
import datetime
import inspect
import json
import math
import os
import pathlib
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time
import typing

import numpy as np

from monet_ros import bringup

DEFAULT_OUT = 'out/bench/bench.json'
SCHEMA = 'monet_ros.bench/1'
SCAN_PERIOD_MS = 1000.0 / 40.0   # Hokuyo UST-20LX at 40 Hz
CAMERA_PERIOD_MS = 1000.0 / 15.0  # the policy rate (EpisodeConfig.control_hz)
INT8_TARGET_SPEEDUP = 1.5        # issue 11: int8 at least 1.5x faster than fp32 ONNX


@dataclasses.dataclass
class BenchSettings:
    """What to measure and how often."""

    repeats: int = 5
    frames: int = 200        # timed calls per figure per repeat
    block: int = 10          # consecutive calls of one figure before the next one's turn
    warmup: int = 10
    threads: int = 1
    model: str = 'reference'  # a .pt checkpoint; its .onnx export beside it, else exported here
    calibration: str = 'sim'  # a shard directory, or 'sim'
    calibration_frames: int = 64
    eval_frames: int = 32
    seed: int = 0
    sections: tuple = ()      # names to run (empty: all)
    # The stack section: each variant runs the nodes over DDS for stack_duration seconds.
    stack_duration: float = 60.0
    stack_repeats: int = 1            # runs of every variant, in rotating order
    stack_rate_hz: float = 30.0       # the camera's rate (the D435i's 30 Hz)
    stack_variants: tuple = ()        # keys of STACK_VARIANTS (empty: all)
    stack_nodes: str = 'minimal'      # one of STACK_NODE_SETS
    stack_camera: str = 'node'        # one of STACK_CAMERAS
    stack_world: str = 'env1'
    stack_settle_s: float = 3.0       # after the first command reached the port
    stack_grace_s: float = 1.0        # after the window, for its last frames
    stack_start_timeout_s: float = 180.0

    def __post_init__(self):
        for name in ('repeats', 'frames', 'block', 'threads', 'calibration_frames',
                     'eval_frames', 'stack_repeats'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'--{name.replace("_", "-")} must be >= 1, '
                                 f'got {getattr(self, name)}')
        if int(self.warmup) < 0:
            raise ValueError(f'warmup must be >= 0, got {self.warmup}')
        for name in ('stack_duration', 'stack_rate_hz', 'stack_start_timeout_s'):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f'--{name.replace("_", "-")} must be > 0, '
                                 f'got {getattr(self, name)}')
        for name in ('stack_settle_s', 'stack_grace_s'):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        known = [v.key for v in STACK_VARIANTS]
        unknown = sorted(set(self.stack_variants) - set(known))
        if unknown:
            raise ValueError(f'unknown stack variant(s) {unknown}; variants are {known}')
        if self.stack_nodes not in STACK_NODE_SETS:
            raise ValueError(f'--stack-nodes must be one of {STACK_NODE_SETS}, '
                             f'got {self.stack_nodes!r}')
        if self.stack_camera not in STACK_CAMERAS:
            raise ValueError(f'--stack-camera must be one of {STACK_CAMERAS}, '
                             f'got {self.stack_camera!r}')


# ----- timing ----------------------------------------------------------------------------------
def interleaved(fns, settings):
    """Time each ``fn(i)`` of ``fns`` {name: fn} in rotating blocks of ``settings.block`` calls.

    Returns {name: [per-repeat float64 arrays of ms]}: ``settings.repeats`` arrays of
    ``settings.frames`` calls each, after ``settings.warmup`` untimed calls of every function.
    ``i`` counts up across blocks and repeats, the same for every function (a stateful function
    sees one continuous sequence).
    """
    names = list(fns)
    for name in names:
        for i in range(settings.warmup):
            fns[name](i)
    runs = {name: [] for name in names}
    call, turn = settings.warmup, 0
    for _ in range(settings.repeats):
        current = {name: np.empty(settings.frames) for name in names}
        done = 0
        while done < settings.frames:
            size = min(settings.block, settings.frames - done)
            shift = turn % len(names)
            for name in names[shift:] + names[:shift]:
                fn, out = fns[name], current[name]
                for j in range(size):
                    start = time.perf_counter()
                    fn(call + j)
                    out[done + j] = (time.perf_counter() - start) * 1e3
            call, done, turn = call + size, done + size, turn + 1
        for name in names:
            runs[name].append(current[name])
    return runs


def summarise(runs):
    """Return p50/p99 (median over repeats), their spread over repeats and the mean, in ms."""
    p50 = [float(np.percentile(r, 50)) for r in runs]
    p99 = [float(np.percentile(r, 99)) for r in runs]
    return {'p50_ms': float(np.median(p50)), 'p99_ms': float(np.median(p99)),
            'p50_spread_ms': [min(p50), max(p50)], 'p99_spread_ms': [min(p99), max(p99)],
            'mean_ms': float(np.mean(np.concatenate(runs))),
            'samples': int(sum(len(r) for r in runs))}


def ratio(baseline_runs, runs):
    """Return baseline p50 / p50, the median over repeats and its spread (>1: faster)."""
    r = [float(np.percentile(b, 50) / np.percentile(x, 50))
         for b, x in zip(baseline_runs, runs)]
    return {'median': float(np.median(r)), 'spread': [min(r), max(r)]}


def row(key, name, runs, **extra):
    """Return one figure: its key, its label, its timing summary and any extra fields."""
    return {'key': key, 'name': name, **summarise(runs), **extra}


def with_budget(entry, budget_ms):
    """Add a real-time budget and the headroom (budget / p50) to a row."""
    entry['budget_ms'] = budget_ms
    entry['headroom'] = budget_ms / entry['p50_ms']
    return entry


# ----- machine ---------------------------------------------------------------------------------
CPU_FLAGS = ('avx2', 'fma', 'avx512f', 'avx512_vnni', 'avx_vnni', 'avx512_bf16', 'amx_tile',
             'amx_int8', 'amx_bf16', 'asimd', 'asimddp')


def machine_info():
    """Return the CPU model, cores, the relevant ISA flags and the load average."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as f:
            for line in f:
                key, _, value = line.partition(':')
                key = key.strip()
                generic = model in ('', platform.machine(), platform.processor())
                if key in ('model name', 'Model') and generic:
                    model = value.strip()
                elif key in ('flags', 'Features'):
                    flags.update(value.split())
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {'cpu': model, 'arch': platform.machine(), 'cpu_count': os.cpu_count(),
            'usable_cpus': usable, 'isa': sorted(f for f in CPU_FLAGS if f in flags),
            'platform': platform.platform(), 'loadavg_start': load}


def versions():
    """Return the versions of Python and of the libraries the figures depend on."""
    import monet_ros
    out = {'python': platform.python_version(), 'monet_ros': monet_ros.__version__,
           'numpy': np.__version__}
    for module in ('torch', 'onnxruntime', 'onnx', 'cv2', 'scipy'):
        try:
            out[module] = __import__(module).__version__
        except ImportError:
            out[module] = None
    return out


# ----- model -----------------------------------------------------------------------------------
def gemm_rates(threads, *, size=1024, runs=8):
    """Measure GEMM throughput (best of ``runs``) on ``threads`` threads; GFLOP/s or GOP/s.

    fp32: torch.mm and ONNX Runtime MatMul; int8: ONNX Runtime MatMulInteger (uint8 x int8 ->
    int32), the kernel family its int8 convolutions use. One multiply-add counts 2.
    """
    import onnx
    from onnx import helper, TensorProto
    import onnxruntime
    import torch
    torch.set_num_threads(threads)
    ops = 2.0 * size ** 3
    rng = np.random.default_rng(0)
    a32 = rng.standard_normal((size, size), dtype=np.float32)
    b32 = rng.standard_normal((size, size), dtype=np.float32)

    def best(fn):
        fn()
        times = []
        for _ in range(runs):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return ops / min(times) / 1e9

    ta, tb = torch.from_numpy(a32), torch.from_numpy(b32)
    rates = {'torch_fp32_gflops': best(lambda: torch.mm(ta, tb))}
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    graphs = {
        'onnxruntime_fp32_gflops': (helper.make_node('MatMul', ['a', 'b'], ['c']),
                                    TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.FLOAT,
                                    {'a': a32}, b32),
        'onnxruntime_int8_gops': (helper.make_node('MatMulInteger', ['a', 'b'], ['c']),
                                  TensorProto.UINT8, TensorProto.INT8, TensorProto.INT32,
                                  {'a': rng.integers(0, 256, (size, size), dtype=np.uint8)},
                                  rng.integers(-127, 128, (size, size), dtype=np.int8)),
    }
    for key, (node, ta_type, tb_type, tc_type, feed, weight) in graphs.items():
        graph = helper.make_graph(
            [node], key, [helper.make_tensor_value_info('a', ta_type, [size, size])],
            [helper.make_tensor_value_info('c', tc_type, [size, size])],
            initializer=[onnx.numpy_helper.from_array(weight, 'b')])
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid('', 17)])
        session = onnxruntime.InferenceSession(model.SerializeToString(), options,
                                               providers=['CPUExecutionProvider'])
        rates[key] = best(lambda: session.run(None, feed))
    return rates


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
    }


# ----- CPU pieces ------------------------------------------------------------------------------
def localisation_section(settings):
    """Time ScanLocaliser.update per 1081-beam scan along the L corridor, two beam budgets."""
    from monet_ros.navigation.localisation import (between, box_world_grid, box_world_scan,
                                                   l_corridor_path, l_corridor_world,
                                                   LocalisationConfig, OccupancyMap, ScanLocaliser)
    rng = np.random.default_rng(settings.seed)
    boxes, bounds = l_corridor_world()
    grid, origin = box_world_grid(boxes, bounds, 0.05)
    occ = OccupancyMap(grid, origin, 0.05)
    angles = np.deg2rad(-135.0) + np.arange(1081) * np.deg2rad(0.25)
    needed = settings.warmup + settings.repeats * settings.frames + 1
    # The whole path is ~33 m; space the poses so one pass covers every timed scan.
    path = l_corridor_path(min(0.05, 33.0 / needed))
    scans = [box_world_scan(boxes, p, angles, 10.0) + rng.normal(0, 0.01, 1081) for p in path]
    hints = [None] + [between(a, b) for a, b in zip(path[:-1], path[1:])]
    default_beams = LocalisationConfig().max_beams
    localisers = {}
    for key, beams in (('default', default_beams), ('all_beams', 1081)):
        loc = ScanLocaliser(occ, config=LocalisationConfig(max_beams=beams),
                            initial_pose=path[0])
        localisers[key] = loc

    def update(loc):
        def fn(i):
            k = i % len(path)
            loc.update(scans[k], angles[0], angles[1] - angles[0], range_max=10.0,
                       motion=hints[k])
        return fn

    runs = interleaved({key: update(loc) for key, loc in localisers.items()}, settings)
    last = path[settings.warmup + settings.repeats * settings.frames - 1]
    err = [float(np.hypot(*(loc.pose[:2] - last[:2]))) for loc in localisers.values()]
    return {
        'title': 'localisation per 1081-beam scan (L corridor, 10 m range, 1 cm noise)',
        'rows': [
            with_budget(row('default', f'update, max_beams {default_beams} (default)',
                            runs['default']), SCAN_PERIOD_MS),
            with_budget(row('all_beams', 'update, all 1081 beams', runs['all_beams'],
                            ratios={'default': ratio(runs['default'], runs['all_beams'])}),
                        SCAN_PERIOD_MS)],
        'final_position_error_m': dict(zip(localisers, err)),
    }


def topology_map_section(settings):
    """Time render_topology_map per pose along the held-out world's scenario routes."""
    from monet_ros.navigation.topology_map import render_topology_map, TopologyMapConfig
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world
    world = load_world('heldout', settings.seed)
    graph = world.road_graph()
    poses = []
    for sc in load_scenarios('heldout', world, settings.seed):
        for s in np.arange(0.0, sc.route.length, 0.25):
            p, q = sc.route.point_at(s), sc.route.point_at(s + 0.1)
            yaw = math.atan2(q[1] - p[1], q[0] - p[0])
            poses.append((sc.route, np.array([p[0], p[1], yaw])))
    cfg = TopologyMapConfig()

    def render(config):
        def fn(i):
            route, pose = poses[i % len(poses)]
            render_topology_map(pose, graph, route, config)
        return fn

    plain = dataclasses.replace(cfg, antialias=False)
    runs = interleaved({'default': render(cfg), 'no_antialias': render(plain)}, settings)
    return {
        'title': f'topology map render per pose ({cfg.output_size}x{cfg.output_size} rgb8, '
                 f'held-out routes, {len(poses)} poses)',
        'rows': [
            with_budget(row('default', 'render (default: antialiased)', runs['default']),
                        SCAN_PERIOD_MS),
            with_budget(row('no_antialias', 'render, antialias off', runs['no_antialias'],
                            ratios={'default': ratio(runs['default'], runs['no_antialias'])}),
                        SCAN_PERIOD_MS)],
    }


def interpreter_section(settings):
    """Time the shipped decoder on latent decisions of the shipped model."""
    from monet_ros import reference
    from monet_ros.interpret.decoder import load_decoder
    from monet_ros.model.inference import Policy
    from monet_ros.training.cli_export import sim_frames
    files = reference.verify(['decoder.json', 'monet_ref.onnx'])
    decoder = load_decoder(files['decoder.json'])
    policy = Policy.load(files['monet_ref.onnx'], num_threads=settings.threads)
    latents = [policy(frame, tmap).latent_decision
               for frame, tmap in sim_frames(16, worlds=('heldout',), seed=settings.seed)]

    def decode(i):
        p = decoder.predict_proba(latents[i % len(latents)])
        decoder.entropy(p)

    batch = np.stack(latents)
    runs = interleaved({'single': decode,
                        'batch': lambda i: decoder.predict_proba(batch)}, settings)
    return {
        'title': f'interpreter decoder (reference decoder.json, {decoder.num_classes} classes, '
                 f'{decoder.feature_dim}-d latent decision)',
        'rows': [
            with_budget(row('single', 'predict_proba + entropy, one decision', runs['single']),
                        CAMERA_PERIOD_MS),
            row('batch', f'predict_proba, {len(latents)} decisions at once', runs['batch'],
                per_decision_ms=summarise(runs['batch'])['p50_ms'] / len(latents))],
    }


def camera_section(settings):
    """Time the camera rule (sensors/camera_input.py) per frame for the D435i's streams.

    Each row is the frame message's fields -> the training view -> the model input
    (preprocess_image), beside the training camera's own mono8 640x480 (the baseline: the rule
    passes it through), on one sim render per camera, so the pixels are a real scene's.
    """
    import cv2
    from monet_ros.sensors import camera_input as ci
    from monet_ros.sensors.preprocess import preprocess_image
    from monet_ros.sim.camera import Camera, CameraConfig
    from monet_ros.sim.world import load_world
    world = load_world('heldout', settings.seed)
    pose = world.spawn_pose(sorted(world.spawns)[0])

    def render(width, height, hfov):
        cfg = CameraConfig(width=width, height=height, hfov_deg=hfov, horizon_row=height / 2)
        return Camera(world, cfg).render(pose)
    train = Camera(world, CameraConfig()).render(pose)
    infra = render(848, 480, 87.0)
    colour = np.ascontiguousarray(np.repeat(render(1280, 720, 69.0)[:, :, None], 3, axis=2))
    jpeg = cv2.imencode('.jpg', colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    cases = {
        'mono8_640x480': lambda cam: cam.from_image('mono8', 480, 640, 640, train.tobytes()),
        'mono8_848x480': lambda cam: cam.from_image('mono8', 480, 848, 848, infra.tobytes()),
        'rgb8_1280x720': lambda cam: cam.from_image('rgb8', 720, 1280, 3840, colour.tobytes()),
        'jpeg_1280x720': lambda cam: cam.from_compressed('rgb8; jpeg compressed bgr8', jpeg),
    }
    cameras = {'mono8_640x480': ci.CameraInput(),
               'mono8_848x480': ci.CameraInput(),
               'rgb8_1280x720': ci.CameraInput(ci.Intrinsics.from_hfov(1280, 720, 69.0)),
               'jpeg_1280x720': ci.CameraInput(ci.Intrinsics.from_hfov(1280, 720, 69.0))}

    def convert(key):
        return lambda i: preprocess_image(cases[key](cameras[key]))
    runs = interleaved({key: convert(key) for key in cases}, settings)
    base = runs['mono8_640x480']
    labels = {'mono8_640x480': 'mono8 640x480 (the training camera: passed through)',
              'mono8_848x480': 'mono8 848x480 (D435i infra1, 87 deg)',
              'rgb8_1280x720': 'rgb8 1280x720 (D435i colour, 69 deg)',
              'jpeg_1280x720': 'jpeg 1280x720 (colour, image_transport compressed)'}
    rows = []
    for key in cases:
        extra = {} if key == 'mono8_640x480' else {'ratios': {'mono8_640x480': ratio(
            base, runs[key])}}
        rows.append(with_budget(row(key, labels[key] + ' -> model input', runs[key], **extra),
                                1000.0 / 30.0))
    return {'title': 'camera rule per frame: message fields -> training view -> preprocess '
                     '(sensors/camera_input.py), against the 30 Hz frame period',
            'rows': rows}


def replay_section(settings):
    """Write a short MCAP bag of camera frames and scans, then time reading it back."""
    from monet_ros.bags import messages as bagmsg
    from monet_ros.bags.reader import open_bag
    from monet_ros.bags.writer import BagWriter, WriterConfig
    from monet_ros.training.cli_export import sim_frames
    rng = np.random.default_rng(settings.seed)
    frames = sim_frames(8, worlds=('heldout',), seed=settings.seed)
    seconds = 4.0
    with tempfile.TemporaryDirectory(prefix='monet_bench_bag_') as tmp:
        path = pathlib.Path(tmp) / 'bag'
        writer = BagWriter(path, config=WriterConfig(storage='mcap', fsync=False))
        writer.open()
        try:
            writer.add_topic('/camera/image_raw', bagmsg.IMAGE, 'sensor')
            writer.add_topic('/scan', bagmsg.LASER_SCAN, 'sensor')
            events = sorted([(int(k * 1e9 / 15), 'cam', k) for k in range(int(15 * seconds))]
                            + [(int(k * 1e9 / 40), 'scan', k)
                               for k in range(int(40 * seconds))])
            for stamp, kind, k in events:
                if kind == 'cam':
                    writer.write('/camera/image_raw', stamp, bagmsg.numpy_to_image(
                        frames[k % len(frames)][0], stamp_ns=stamp, frame_id='camera'))
                else:
                    writer.write('/scan', stamp, bagmsg.scan_to_msg(
                        rng.uniform(0.5, 10.0, 1081), angle_min=-2.356,
                        angle_increment=math.radians(0.25), range_min=0.02, range_max=20.0,
                        stamp_ns=stamp))
        finally:
            writer.close()
        size = sum(p.stat().st_size for p in path.iterdir() if p.is_file())
        count = len(events)

        def read_all(i):
            with_pixels = 0
            bag = open_bag(path)
            for msg in bag.messages():
                decoded = msg.decode()
                if msg.topic == '/camera/image_raw':
                    with_pixels += bagmsg.image_to_numpy(decoded).size
            return with_pixels

        per_pass = dataclasses.replace(settings, frames=max(1, settings.frames // 20),
                                       warmup=1, block=1)
        runs = interleaved({'pass': read_all}, per_pass)
    summary = summarise(runs['pass'])
    return {
        'title': f'replay: read + decode a {seconds:g} s MCAP bag ({count} messages: camera '
                 f'640x480 mono8 at 15 Hz, 1081-beam scans at 40 Hz, {size / 2**20:.1f} MiB)',
        'rows': [
            row('pass', 'whole bag: open, read, CDR decode, image pixels', runs['pass'],
                realtime_factor=seconds * 1e3 / summary['p50_ms'],
                mib_per_s=size / 2**20 / (summary['p50_ms'] / 1e3)),
            row('message', 'per message (whole-bag times / messages)',
                [r / count for r in runs['pass']])],
    }


# ----- the stack over DDS ----------------------------------------------------------------------
# The hops a camera frame takes, by its stamp: (key, label, (role, event) from, (role, event) to);
# the events are those of monet_ros/nodes/trace.py, the role 'camera' is the node that publishes
# the frames (the camera node, or the sim).
STACK_HOPS = (
    ('render', 'camera: frame due -> publish (sim render)', ('camera', 'due'),
     ('camera', 'publish')),
    ('camera_to_monet', 'camera publish -> monet receive', ('camera', 'publish'),
     ('monet', 'receive')),
    ('monet_to_command', 'monet receive -> command publish', ('monet', 'receive'),
     ('monet', 'command')),
    ('command_to_serial', 'command publish -> serial write', ('monet', 'command'),
     ('serial_bridge', 'write')),
    ('end_to_end', 'camera publish -> serial write', ('camera', 'publish'),
     ('serial_bridge', 'write')),
)
# Where a frame can be lost, in order: (key, what the count is, (role, event) that counts it).
STACK_STAGES = (
    ('due', 'camera frames due', ('camera', 'due')),
    ('published', 'published by the camera', ('camera', 'publish')),
    ('received', 'received by monet', ('monet', 'receive')),
    ('commanded', 'command published by monet', ('monet', 'command')),
    ('bridge_received', 'command received by the bridge', ('serial_bridge', 'receive')),
    ('written', 'written to the serial port', ('serial_bridge', 'write')),
)
# monet's reasons for not commanding a frame it received (monet_ros/nodes/monet.py trace events).
MONET_REFUSALS = ('superseded', 'no_map', 'stale', 'rejected', 'invalid')
# Which frames: 'node' plays frames the sim rendered beforehand through the camera node (the
# car's own node; the sim then renders nothing), 'sim' has the sim render and publish them
# (as `monet-ros up sim`). Either way the sim drives the car from its virtual Arduino.
STACK_CAMERAS = ('node', 'sim')
# 'minimal' has the sim publish the true pose in place of the pose node; 'full' runs what
# `monet-ros up sim` runs (monet_ros/bringup/stack.py MODES), pose and interpreter included.
STACK_NODE_SETS = ('minimal', 'full')
STACK_FRAMES = 30                # distinct frames the camera node plays, in a loop
# monet_ros/nodes/runner.py reads the executor from this variable (EXECUTOR_ENV there).
EXECUTOR_ENV = 'MONET_ROS_EXECUTOR'
DDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
# Fast DDS transports: builtin (UDPv4 + shared memory, Fast DDS's default) or a profile file.
DDS_PROFILES = {'shm': 'fastdds_shm.xml', 'udp': 'fastdds_udp_loopback.xml'}
STACK_TARGET_MARGIN_MS = 5.0     # issue 11: end-to-end p99 <= model p50 + 5 ms
STACK_WINDOW_S = 10.0            # spreads are over windows of this length


def stack_node_names(nodes='minimal', camera='node'):
    """Return the nodes a stack run starts, in start order (sensors first, the bridge last)."""
    names = ['sim'] + (['camera'] if camera == 'node' else [])
    names += (['pose'] if nodes == 'full' else []) + ['topology_map', 'monet']
    return tuple(names + (['interpreter'] if nodes == 'full' else []) + ['serial_bridge'])


@dataclasses.dataclass(frozen=True)
class StackVariant:
    """One configuration of the stack: the four levers, None where the node's default holds."""

    key: str
    label: str
    executor: typing.Optional[str] = 'single'        # 'single' or 'events'
    send_on_command: typing.Optional[bool] = False   # the bridge writes a new command at once
    io_binding: typing.Optional[bool] = False        # ONNX Runtime on bound buffers
    dds: str = 'builtin'                             # 'builtin' or a key of DDS_PROFILES

    def params(self):
        """Return {node: {parameter: value}} this variant sets."""
        out = {}
        if self.send_on_command is not None:
            out['serial_bridge'] = {'send_on_command': self.send_on_command}
        if self.io_binding is not None:
            out['monet'] = {'io_binding': self.io_binding}
        return out

    def env(self, config):
        """Return {variable: value, or None to unset it} this variant sets for every node."""
        profile = str(config / DDS_PROFILES[self.dds]) if self.dds != 'builtin' else None
        return {EXECUTOR_ENV: self.executor, DDS_PROFILE_ENV: profile}


# The baseline is the stack before issue 11's levers; each lever changes one thing; 'shipped'
# runs the nodes' own defaults (the levers adopted).
STACK_VARIANTS = (
    StackVariant('baseline', 'baseline (single-threaded executor, tick-only bridge, feed '
                             'dict, builtin DDS transports)'),
    StackVariant('events_executor', 'rclpy EventsExecutor', executor='events'),
    StackVariant('send_on_command', 'bridge writes a new command at once',
                 send_on_command=True),
    StackVariant('io_binding', 'ONNX Runtime I/O binding', io_binding=True),
    StackVariant('shm', 'Fast DDS shared memory, 4 MiB segments (config/fastdds_shm.xml)',
                 dds='shm'),
    StackVariant('udp', 'Fast DDS UDP on loopback only (config/fastdds_udp_loopback.xml)',
                 dds='udp'),
    StackVariant('shipped', 'as shipped (node defaults)', executor=None, send_on_command=None,
                 io_binding=None),
)


def read_trace(path):
    """Return {event: {stamp_ns: first t_ns}} of a trace file (monet_ros/nodes/trace.py).

    A missing file is empty; a malformed line is a ValueError naming the file and line, except
    a last line without its newline (the node was killed while writing it), which is skipped.
    """
    events = {}
    path = pathlib.Path(path)
    if not path.is_file():
        return events
    with open(path, encoding='ascii') as f:
        for n, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                kind, stamp, t = parts[0], int(parts[1]), int(parts[2])
            except (IndexError, ValueError):
                if not line.endswith('\n'):
                    break
                raise ValueError(f'{path}:{n}: not a trace line: {line.strip()[:80]!r}') from None
            first = events.setdefault(kind, {})
            if stamp not in first or t < first[stamp]:
                first[stamp] = t
    return events


def cpu_seconds(pid):
    """Return the user + system CPU seconds of process ``pid`` (/proc/<pid>/stat), or None."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    # After the command name: state is field 3 of proc(5), utime 14 and stime 15.
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def machine_busy():
    """Return (busy, total) jiffies of all CPUs from /proc/stat, or None."""
    try:
        with open('/proc/stat', encoding='ascii') as f:
            values = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = values[3] + (values[4] if len(values) > 4 else 0)   # idle + iowait
    total = sum(values[:8])                                   # guest time is inside user
    return total - idle, total


def _percentiles(values_ms):
    a = np.asarray(values_ms, dtype=np.float64)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def stack_figures(segments, *, window_s=STACK_WINDOW_S):
    """Per-hop latencies and per-stage frame counts of the frames due in each segment's window.

    ``segments`` is [(traces, t0_ns, t1_ns)], ``traces`` {role: read_trace(...)} with the roles
    of STACK_HOPS. A frame is keyed by its camera stamp and counts in the window its ``due``
    time falls in (its publication where the camera has no ``due``: the camera node). Each hop
    is a row (summarise's keys: p50/p99 over all its frames; spreads over windows of
    ``window_s``; ``segment_p50_ms`` per segment); ``frames`` counts every stage, ``lost`` what
    each stage lost, ``monet_refusals`` why monet commanded no frame it received, ``foreign``
    stamps the camera never made (another stack on this domain id). ``dropped`` counts the
    frames the stack lost (published, never written); ``not_rendered`` those the sim did not
    render in time (due, never published): the stand-in camera's, not the stack's.
    """
    per_hop = {key: [] for key, *_ in STACK_HOPS}   # [(segment, window, ms)]
    frames = dict.fromkeys((key for key, _, _ in STACK_STAGES), 0)
    refusals = dict.fromkeys(MONET_REFUSALS, 0)
    foreign = windows_total = 0
    for k, (traces, t0_ns, t1_ns) in enumerate(segments):
        def times(role, event, traces=traces, counting=True):
            # A camera without 'due' (the camera node) counts a frame from its publication;
            # its render hop has no samples.
            if (counting and role == 'camera' and event == 'due'
                    and 'due' not in traces.get('camera', {})):
                event = 'publish'
            return traces.get(role, {}).get(event, {})

        due = {s: t for s, t in times('camera', 'due').items() if t0_ns <= t < t1_ns}
        windows = max(1, int(round((t1_ns - t0_ns) / 1e9 / window_s)))
        windows_total += windows
        edges = np.linspace(t0_ns, t1_ns, windows + 1)
        slot = {s: min(windows - 1, int(np.searchsorted(edges, t, side='right')) - 1)
                for s, t in due.items()}
        for key, _, (src_role, src_event), (dst_role, dst_event) in STACK_HOPS:
            src = times(src_role, src_event, counting=False)
            dst = times(dst_role, dst_event, counting=False)
            per_hop[key] += [(k, slot[s], (dst[s] - src[s]) / 1e6) for s in due
                             if s in src and s in dst]
        for key, _, (role, event) in STACK_STAGES:
            seen = times(role, event)
            frames[key] += sum(1 for s in due if s in seen)
        for kind in MONET_REFUSALS:
            refusals[kind] += sum(1 for s in due if s in times('monet', kind))
        made = set(times('camera', 'due')) | set(times('camera', 'publish'))
        seen = set(times('monet', 'receive')) | set(times('serial_bridge', 'receive'))
        foreign += len(seen - made)
    rows = []
    for key, label, _, _ in STACK_HOPS:
        values = per_hop[key]
        if not values:
            rows.append({'key': key, 'name': label, 'samples': 0})
            continue
        p50, p99 = _percentiles([v for _, _, v in values])
        groups = {}
        for seg, win, v in values:
            groups.setdefault((seg, win), []).append(v)
        spread = [_percentiles(g) for g in groups.values()]
        by_segment = [[v for seg, _, v in values if seg == k] for k in range(len(segments))]
        rows.append({'key': key, 'name': label, 'p50_ms': p50, 'p99_ms': p99,
                     'p50_spread_ms': [min(s[0] for s in spread), max(s[0] for s in spread)],
                     'p99_spread_ms': [min(s[1] for s in spread), max(s[1] for s in spread)],
                     'mean_ms': float(np.mean([v for _, _, v in values])),
                     'max_ms': float(max(v for _, _, v in values)), 'samples': len(values),
                     'windows': len(spread),
                     'segment_p50_ms': [_percentiles(s)[0] if s else None
                                        for s in by_segment]})
    stages = [key for key, _, _ in STACK_STAGES]
    lost = {b: frames[a] - frames[b] for a, b in zip(stages, stages[1:])}
    return {'rows': rows, 'frames': frames, 'lost': lost, 'monet_refusals': refusals,
            'dropped': frames['published'] - frames['written'],
            'not_rendered': frames['due'] - frames['published'], 'foreign': foreign,
            'window_s': sum((t1 - t0) / 1e9 for _, t0, t1 in segments),
            'windows': windows_total, 'segments': len(segments)}


class _Stack:
    """The stack's node processes: each in its own process group, all stopped on exit."""

    def __init__(self, plans, env, folder):
        self.plans, self.env, self.folder = plans, env, folder
        self.names = tuple(plan.name for plan in plans)
        self.procs = {}
        self._logs = []

    def __enter__(self):
        try:
            for plan in self.plans:
                log = open(self.folder / f'{plan.name}.log', 'w', encoding='utf-8')
                self._logs.append(log)
                self.procs[plan.name] = subprocess.Popen(plan.command(), env=self.env,
                                                         stdout=log, stderr=subprocess.STDOUT,
                                                         start_new_session=True)
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def ended(self):
        """Return (name, exit status) of a node that has ended, or None."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                return name, proc.returncode
        return None

    def tail(self, name, lines=8):
        """Return the last lines a node printed, indented."""
        try:
            text = (self.folder / f'{name}.log').read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join('    ' + line for line in text.splitlines()[-lines:])

    def stop(self, timeout_s=10.0):
        """SIGTERM every node (the bridge first: it disarms), then SIGKILL what is left."""
        for proc in reversed(list(self.procs.values())):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for proc in reversed(list(self.procs.values())):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=5.0)
        for log in self._logs:
            log.close()
        self._logs = []


def stack_environment(variant, config, domain_id=None):
    """Return the nodes' environment: loopback DDS, a domain id of this run, the variant's."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if domain_id is None:
        taken = os.environ.get('ROS_DOMAIN_ID')
        domain_id = random.SystemRandom().choice([d for d in range(10, 100)
                                                  if str(d) != taken])
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    for key, value in variant.env(config).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def _camera_frames(settings, folder):
    """Write STACK_FRAMES sim frames as PNG files for the camera node; return the folder."""
    import cv2

    from monet_ros.sim.realtime import RealtimeCar
    from monet_ros.sim.world import load_world
    world = load_world(settings.stack_world, seed=settings.seed)
    car = RealtimeCar(world, start_pose=world.spawn_pose('start'), seed=settings.seed)
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(STACK_FRAMES):
        for _ in range(4):
            car.step(0.2 * math.sin(k / 5.0), 0.3)
        if not cv2.imwrite(str(folder / f'frame_{k:03d}.png'), car.render(car.pose)):
            raise OSError(f'cannot write {folder / f"frame_{k:03d}.png"}')
    return folder


def run_stack(variant, settings, folder, *, log=None):
    """Run the stack once in ``variant`` for ``settings.stack_duration`` s; return the segment.

    The nodes start with their traces in ``folder``; the window opens ``stack_settle_s`` after
    the first command reached the serial port and lasts the duration; the nodes get
    ``stack_grace_s`` more for the window's last frames, then all are stopped (also on failure).
    Returns {'traces', 't0_ns', 't1_ns', 'cpu_s', 'wall_s', 'busy', 'loadavg', 'domain_id',
    'nodes'}, the input of ``variant_figures``.
    """
    from monet_ros.bringup.specs import node_plans
    log = log or (lambda text: None)
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    config = bringup.config_dir()
    names = stack_node_names(settings.stack_nodes, settings.stack_camera)
    camera = 'camera' if settings.stack_camera == 'node' else 'sim'
    trace = {'camera': folder / f'{camera}.trace', 'monet': folder / 'monet.trace',
             'serial_bridge': folder / 'serial_bridge.trace'}
    # What `up sim` runs (bringup.specs.node_plans: config files, the sim's virtual Arduino on
    # its pty, the sim world as map files, pose at the spawn), with the bench's traces; the
    # camera node, when it plays the frames, is planned as the car runs it (robot mode).
    params = {
        'sim': {'world': settings.stack_world, 'seed': settings.seed,
                'publish_localization': 'pose' not in names},
        'monet': {'trace_file': str(trace['monet'])},
        'serial_bridge': {'trace_file': str(trace['serial_bridge'])},
    }
    if camera == 'camera':
        params['sim']['publish_camera'] = False
        params['camera'] = {'source': str(_camera_frames(settings, folder / 'frames')),
                            'kind': 'folder', 'loop': True,
                            'rate_hz': settings.stack_rate_hz,
                            'trace_file': str(trace['camera'])}
    else:
        params['sim'].update({'camera_rate_hz': settings.stack_rate_hz,
                              'trace_file': str(trace['camera'])})
    for node, values in variant.params().items():
        params[node].update(values)
    sim_params = {node: values for node, values in params.items() if node != 'camera'}
    plans = node_plans('sim', params=sim_params, nodes=names, map_dir=folder / 'maps')
    if camera == 'camera':
        plans[1:1] = node_plans('robot', params={'camera': params['camera']},
                                nodes=('camera',))
    if tuple(plan.name for plan in plans) != names:
        raise RuntimeError(f'bench: the stack description plans {[p.name for p in plans]} '
                           f'for {names}')
    env = stack_environment(variant, config)
    log(f'bench: stack {variant.key}: {", ".join(names)} on ROS_DOMAIN_ID='
        f'{env["ROS_DOMAIN_ID"]}')
    with _Stack(plans, env, folder) as stack:
        def check(when):
            ended = stack.ended()
            if ended is not None:
                raise RuntimeError(f'stack {variant.key}: node {ended[0]} exited with status '
                                   f'{ended[1]} {when}:\n' + stack.tail(ended[0]))

        deadline = time.monotonic() + settings.stack_start_timeout_s
        while not read_trace(trace['serial_bridge']).get('write'):
            check('before the first command was written')
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f'stack {variant.key}: no command reached the serial port within '
                    f'{settings.stack_start_timeout_s:g} s; the nodes said:\n'
                    + '\n'.join(f'  {n}:\n{stack.tail(n, 4)}' for n in names))
            time.sleep(0.2)
        time.sleep(settings.stack_settle_s)
        pids = {name: proc.pid for name, proc in stack.procs.items()}
        cpu0 = {name: cpu_seconds(pid) for name, pid in pids.items()}
        busy0, load0 = machine_busy(), os.getloadavg()
        t0 = time.monotonic_ns()
        end = time.monotonic() + settings.stack_duration
        while time.monotonic() < end:
            check('during the measurement')
            time.sleep(min(0.5, max(0.0, end - time.monotonic())))
        t1 = time.monotonic_ns()
        cpu1 = {name: cpu_seconds(pid) for name, pid in pids.items()}
        busy1, load1 = machine_busy(), os.getloadavg()
        time.sleep(settings.stack_grace_s)
        check('after the measurement')
    cpu = {name: (cpu1[name] - cpu0[name]) if None not in (cpu0[name], cpu1[name]) else None
           for name in names}
    busy = ([busy1[0] - busy0[0], busy1[1] - busy0[1]]
            if busy0 is not None and busy1 is not None else None)
    return {'traces': {role: read_trace(path) for role, path in trace.items()},
            't0_ns': t0, 't1_ns': t1, 'cpu_s': cpu, 'wall_s': (t1 - t0) / 1e9, 'busy': busy,
            'loadavg': [list(load0), list(load1)], 'domain_id': int(env['ROS_DOMAIN_ID']),
            'nodes': list(names)}


def variant_figures(variant, runs, config=None):
    """Return the JSON-safe figures of one variant from its ``run_stack`` results."""
    figures = stack_figures([(r['traces'], r['t0_ns'], r['t1_ns']) for r in runs])
    wall = sum(r['wall_s'] for r in runs)
    names = runs[0]['nodes']
    cpu = {}
    for name in names:
        values = [r['cpu_s'].get(name) for r in runs]
        cpu[name] = None if None in values else sum(values) / wall
    busy = [r['busy'] for r in runs]
    machine = None
    if None not in busy and sum(b[1] for b in busy) > 0:
        machine = sum(b[0] for b in busy) / sum(b[1] for b in busy) * (os.cpu_count() or 1)
    figures.update({
        'key': variant.key, 'label': variant.label, 'nodes': list(names),
        'params': variant.params(), 'env': variant.env(config or bringup.config_dir()),
        'domain_ids': [r['domain_id'] for r in runs],
        'cpu_cores': cpu,      # CPU seconds per second: 1.0 is one core busy all the time
        'machine_busy_cores': machine, 'loadavg': [runs[0]['loadavg'][0],
                                                   runs[-1]['loadavg'][1]],
    })
    return figures


def _image_copy_rows(settings):
    """Time the monet node's frame read (a validated copy) against a view of the same bytes."""
    from monet_ros.bags import messages as bagmsg
    from monet_ros.training.cli_export import sim_frames
    frames = [f for f, _ in sim_frames(4, worlds=('heldout',), seed=settings.seed)]
    msgs = [bagmsg.numpy_to_image(f, stamp_ns=k, frame_id='camera') for k, f in enumerate(frames)]

    def view(i):
        msg = msgs[i % len(msgs)]
        # The zero-copy read: the same bytes as (H, step) rows, no copy.
        return np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, :msg.width]

    runs = interleaved({
        'copy': lambda i: bagmsg.image_to_numpy(msgs[i % len(msgs)], encoding='mono8',
                                                height=480, width=640),
        'view': view}, settings)
    return [row('image_copy', 'frame read: image_to_numpy, validated copy (as now)',
                runs['copy']),
            row('image_view', 'frame read: a view of msg.data (zero-copy)', runs['view'],
                ratios={'image_copy': ratio(runs['copy'], runs['view'])})]


def _model_p50_ms(settings):
    """Return the shipped ONNX fp32 model's p50 per frame here, now (the target's base)."""
    from monet_ros import reference
    from monet_ros.model.inference import Policy
    from monet_ros.training.cli_export import sim_frames
    policy = Policy.load(reference.verify(['monet_ref.onnx'])['monet_ref.onnx'],
                         num_threads=settings.threads)
    prepared = [policy.prepare(f, m) for f, m in sim_frames(4, worlds=('heldout',),
                                                            seed=settings.seed)]
    runs = interleaved({'fp32': lambda i: policy.run_prepared(*prepared[i % len(prepared)])},
                       settings)
    return summarise(runs['fp32'])['p50_ms']


def _end_to_end(figures):
    return next(r for r in figures['rows'] if r['key'] == 'end_to_end')


def _baseline_ratio(base, figures):
    """Baseline end-to-end p50 / this variant's: pooled, and its spread over the repeats.

    Each repeat runs every variant once, back to back, so a repeat's pair shares the load of
    its minutes; with one repeat the spread is that of the window p50s instead.
    """
    b, r = _end_to_end(base), _end_to_end(figures)
    if not (b.get('samples') and r.get('samples')):
        return None
    pairs = [x / y for x, y in zip(b['segment_p50_ms'], r['segment_p50_ms'])
             if x is not None and y]
    if len(pairs) > 1:
        spread = [min(pairs), max(pairs)]
    else:
        spread = [b['p50_spread_ms'][0] / r['p50_spread_ms'][1],
                  b['p50_spread_ms'][1] / r['p50_spread_ms'][0]]
    return {'median': b['p50_ms'] / r['p50_ms'], 'spread': spread}


def stack_section(settings, *, log=None):
    """Run the stack over DDS in each variant: hop latencies, drops, CPU, levers by baseline."""
    known = {v.key: v for v in STACK_VARIANTS}
    variants = [known[k] for k in (list(settings.stack_variants) or list(known))]
    model_p50 = _model_p50_ms(settings)
    target_ms = model_p50 + STACK_TARGET_MARGIN_MS
    runs = {v.key: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix='monet_bench_stack_') as tmp:
        for k in range(settings.stack_repeats):
            # The order rotates per repeat: no variant always runs first, or last.
            shift = k % len(variants)
            for variant in variants[shift:] + variants[:shift]:
                runs[variant.key].append(run_stack(
                    variant, settings, pathlib.Path(tmp) / f'{variant.key}_{k}', log=log))
    results = {v.key: variant_figures(v, runs[v.key]) for v in variants}
    rows = []
    base = results.get('baseline')
    for key, figures in results.items():
        for r in figures['rows']:
            if r['key'] == 'render' and not r.get('samples'):
                continue    # the camera node renders nothing
            entry = dict(r, key=f'{key}.{r["key"]}', name=f'{key}: {r["name"]}')
            if r['key'] == 'end_to_end':
                entry['target_ms'] = target_ms
                if base is not None and key != 'baseline':
                    found = _baseline_ratio(base, figures)
                    if found is not None:
                        entry['ratios'] = {'baseline': found}
            rows.append(entry)
        e2e = _end_to_end(figures)
        figures['target'] = {
            'p99_ms_max': target_ms, 'p99_ms': e2e.get('p99_ms'),
            'latency_met': bool(e2e.get('samples') and e2e['p99_ms'] <= target_ms),
            'no_drop_met': figures['dropped'] == 0 and figures['frames']['published'] > 0}
    rows += _image_copy_rows(settings)
    names = stack_node_names(settings.stack_nodes, settings.stack_camera)
    camera = ('camera node playing sim frames' if settings.stack_camera == 'node'
              else 'sim camera')
    return {
        'title': f'stack over DDS on loopback: {camera} at {settings.stack_rate_hz:g} Hz, '
                 f'{settings.stack_repeats} x {settings.stack_duration:g} s per variant '
                 f'({", ".join(names)})',
        'rows': rows, 'variants': results, 'model_p50_ms': model_p50,
        'target': {'p99_ms_max': target_ms, 'rule': 'end-to-end p99 <= model p50 (ONNX fp32, '
                   f'measured here) + {STACK_TARGET_MARGIN_MS:g} ms, and no published frame '
                   'dropped'},
    }


SECTIONS = (
    ('model', model_section),
    ('camera', camera_section),
    ('localisation', localisation_section),
    ('topology_map', topology_map_section),
    ('interpreter', interpreter_section),
    ('replay', replay_section),
    ('stack', stack_section),
)


def benchmark(settings, *, log=None):
    """Run the chosen sections; return the JSON-safe result (machine, versions, sections)."""
    log = log or (lambda text: None)
    known = [name for name, _ in SECTIONS]
    wanted = list(settings.sections) or known
    unknown = sorted(set(wanted) - set(known))
    if unknown:
        raise ValueError(f'unknown section(s) {unknown}; sections are {known}')
    start = time.perf_counter()
    result = {
        'schema': SCHEMA,
        'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'machine': machine_info(), 'versions': versions(), 'threads': settings.threads,
        'settings': dataclasses.asdict(settings), 'sections': [],
    }
    for name, fn in SECTIONS:
        if name not in wanted:
            continue
        log(f'bench: {name} ...')
        t0 = time.perf_counter()
        takes_log = 'log' in inspect.signature(fn).parameters
        section = {'name': name, **(fn(settings, log=log) if takes_log else fn(settings))}
        section['wall_s'] = time.perf_counter() - t0
        result['sections'].append(section)
    try:
        result['machine']['loadavg_end'] = list(os.getloadavg())
    except OSError:
        result['machine']['loadavg_end'] = None
    result['wall_s'] = time.perf_counter() - start
    return result


def _ratio_text(entry):
    return '; '.join(f'{r["median"]:.2f}x vs {key} [{r["spread"][0]:.2f}-{r["spread"][1]:.2f}]'
                     for key, r in entry.get('ratios', {}).items())


def _reference_text(entry):
    if 'target_ms' in entry:
        met = entry.get('samples') and entry['p99_ms'] <= entry['target_ms']
        return f'target p99 <= {entry["target_ms"]:.2f} ms: {"met" if met else "NOT met"}'
    if 'floor_ms' in entry:
        return f'floor {entry["floor_ms"]:.3f} ms ({entry["x_floor"]:.1f}x floor)'
    if 'budget_ms' in entry:
        return f'budget {entry["budget_ms"]:.1f} ms ({entry["headroom"]:.0f}x headroom)'
    if 'realtime_factor' in entry:
        return f'{entry["realtime_factor"]:.1f}x real time, {entry["mib_per_s"]:.0f} MiB/s'
    if 'per_decision_ms' in entry:
        return f'{entry["per_decision_ms"] * 1e3:.1f} us per decision'
    return ''


def format_table(result):
    """Return the result as text: one block per section, one line per figure."""
    m, v = result['machine'], result['versions']
    lines = [f'{m["cpu"]} ({m["arch"]}, {m["usable_cpus"]} of {m["cpu_count"]} CPUs usable, '
             f'{", ".join(m["isa"]) or "no listed ISA extensions"}); load average '
             f'{_load(m["loadavg_start"])} -> {_load(m.get("loadavg_end"))}',
             f'python {v["python"]}, torch {v["torch"]}, onnxruntime {v["onnxruntime"]}, '
             f'numpy {v["numpy"]}; {result["threads"]} thread(s); '
             f'{result["settings"]["repeats"]} repeats x {result["settings"]["frames"]} calls, '
             f'interleaved in blocks of {result["settings"]["block"]}']
    headers = ('figure', 'p50 ms', 'p99 ms', 'p50 range', 'baseline p50 / p50 [range]',
               'reference')
    for section in result['sections']:
        rows = section['rows']
        table = [[r['name'], f'{r["p50_ms"]:.3f}', f'{r["p99_ms"]:.3f}',
                  f'{r["p50_spread_ms"][0]:.3f}-{r["p50_spread_ms"][1]:.3f}',
                  _ratio_text(r), _reference_text(r)] if r.get('samples') else
                 [r['name'], '-', '-', '-', '', 'no frame made it'] for r in rows]
        widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(headers)]
        lines += ['', section['title'],
                  '  '.join(h.ljust(w) for h, w in zip(headers, widths)).rstrip(),
                  '  '.join('-' * w for w in widths)]
        lines += ['  '.join(c.ljust(w) for c, w in zip(t, widths)).rstrip() for t in table]
        if section['name'] == 'model':
            lines += _model_notes(section)
        if section['name'] == 'stack':
            lines += _stack_notes(section)
    lines.append(f'\n{result["wall_s"]:.0f} s, {result["date"]}')
    return '\n'.join(lines)


def _load(values):
    return '?' if not values else '/'.join(f'{x:.2f}' for x in values)


def _model_notes(section):
    q, rates = section['int8'], section['gemm_rates']
    e = q['action_error_vs_fp32']
    verdict = 'met' if q['target_met'] else 'NOT met'
    return [
        f'FLOPs/frame {section["flops_per_frame"] / 1e9:.3f} G (convolutions '
        f'{section["conv_flops_per_frame"] / 1e9:.3f} G); GEMM rates: torch fp32 '
        f'{rates["torch_fp32_gflops"]:.0f} GFLOP/s, ORT fp32 '
        f'{rates["onnxruntime_fp32_gflops"]:.0f} GFLOP/s, ORT int8 '
        f'{rates["onnxruntime_int8_gops"]:.0f} GOP/s',
        f'int8 vs fp32 ONNX: {q["speedup_vs_onnx_fp32"]:.2f}x (target '
        f'{q["target_speedup"]:g}x: {verdict}); action error on {e["frames"]} frames '
        f'({q["evaluation_source"]}): steering mean {e["steering"]["mean_abs"]:.4f} max '
        f'{e["steering"]["max_abs"]:.4f}, throttle mean {e["throttle"]["mean_abs"]:.4f} max '
        f'{e["throttle"]["max_abs"]:.4f}',
        f'calibration: {q["quantization"]["calibration_source"]}',
    ]


def _stack_notes(section):
    """Frame counts at every node, CPU per process and the verdicts, one block per variant."""
    lines = [f'target: {section["target"]["rule"]}: model p50 {section["model_p50_ms"]:.2f} ms '
             f'-> p99 <= {section["target"]["p99_ms_max"]:.2f} ms']
    for key, v in section['variants'].items():
        f, lost, ref = v['frames'], v['lost'], v['monet_refusals']
        counts = ' -> '.join(f'{k} {f[k]}' + (f' (-{lost[k]})' if lost.get(k) else '')
                             for k, _, _ in STACK_STAGES)
        why = ', '.join(f'{k} {n}' for k, n in ref.items() if n) or 'none'
        cpu = ', '.join(f'{n} {c:.2f}' if c is not None else f'{n} ?'
                        for n, c in v['cpu_cores'].items())
        busy = v['machine_busy_cores']
        t = v['target']
        lines += [
            f'{key}: {v["label"]}',
            f'    frames in {v["window_s"]:.0f} s: {counts}; dropped by the stack '
            f'{v["dropped"]}' + (f' (sim did not render {v["not_rendered"]})'
                                 if v['not_rendered'] else '') + f'; monet refused: {why}'
            + (f'; {v["foreign"]} foreign stamps (another stack on domain ids '
               f'{v["domain_ids"]}?)' if v['foreign'] else ''),
            f'    CPU (cores): {cpu}; machine busy {busy:.2f} of {os.cpu_count()} cores, load '
            f'{_load(v["loadavg"][0])} -> {_load(v["loadavg"][1])}' if busy is not None else
            f'    CPU (cores): {cpu}',
            f'    target: p99 {"met" if t["latency_met"] else "NOT met"}, no drop '
            f'{"met" if t["no_drop_met"] else "NOT met"}']
    return lines


# ----- command line ----------------------------------------------------------------------------
def add_arguments(parser):
    """Register the bench options."""
    parser.add_argument('--repeats', type=int, default=5, help='repeats per figure (default 5)')
    parser.add_argument('--frames', type=int, default=200,
                        help='timed calls per figure per repeat (default 200)')
    parser.add_argument('--block', type=int, default=10,
                        help='consecutive calls of one figure before the next (default 10)')
    parser.add_argument('--threads', type=int, default=1,
                        help='CPU threads of torch and ONNX Runtime (default 1, as the node)')
    parser.add_argument('--model', default='reference', metavar='PATH.pt',
                        help='checkpoint to time; its .onnx export beside it is used when it '
                             'records this checkpoint, else one is exported (default: the '
                             'shipped reference model)')
    parser.add_argument('--calibration', default='sim', metavar='DATA_DIR|sim',
                        help='int8 calibration frames: dataset shards or the simulator '
                             '(default sim)')
    parser.add_argument('--calibration-frames', type=int, default=64, metavar='N',
                        help='int8 calibration frames (default 64)')
    parser.add_argument('--eval-frames', type=int, default=32, metavar='N',
                        help='frames for the int8 action error (default 32)')
    parser.add_argument('--sections', nargs='+', metavar='NAME',
                        help=f'only these sections ({", ".join(n for n, _ in SECTIONS)})')
    parser.add_argument('--seed', type=int, default=0, help='simulator seed (default 0)')
    parser.add_argument('--stack-duration', type=float, default=60.0, metavar='S',
                        help='stack: seconds measured per variant and repeat (default 60)')
    parser.add_argument('--stack-repeats', type=int, default=1, metavar='N',
                        help='stack: runs of every variant, in rotating order (default 1)')
    parser.add_argument('--stack-rate', type=float, default=30.0, metavar='HZ',
                        help='stack: camera rate (default 30; with --stack-camera sim it must '
                             'divide the sim physics rate, 120 Hz)')
    parser.add_argument('--stack-camera', choices=STACK_CAMERAS, default='node',
                        help='stack: node (the camera node plays frames the sim rendered '
                             "beforehand; the car's own camera node, no rendering during the "
                             'run) or sim (the sim renders them, as in up sim); default node')
    parser.add_argument('--stack-variants', nargs='+', metavar='NAME',
                        help='stack: only these variants '
                             f'({", ".join(v.key for v in STACK_VARIANTS)})')
    parser.add_argument('--stack-nodes', choices=STACK_NODE_SETS, default='minimal',
                        help='stack: minimal (sim, topology_map, monet, serial_bridge; the sim '
                             'publishes the true pose) or full (as up sim: pose and '
                             'interpreter too); default minimal')
    parser.add_argument('--out', default=DEFAULT_OUT, metavar='FILE.json',
                        help=f'JSON results (default {DEFAULT_OUT})')


def run(args):
    """Run the benchmark, print the table, write the JSON; 0, or 2 on bad settings."""
    try:
        settings = BenchSettings(repeats=args.repeats, frames=args.frames, block=args.block,
                                 threads=args.threads,
                                 model=args.model, calibration=args.calibration,
                                 calibration_frames=args.calibration_frames,
                                 eval_frames=args.eval_frames, seed=args.seed,
                                 sections=tuple(args.sections or ()),
                                 stack_duration=args.stack_duration,
                                 stack_repeats=args.stack_repeats,
                                 stack_camera=args.stack_camera,
                                 stack_rate_hz=args.stack_rate,
                                 stack_variants=tuple(args.stack_variants or ()),
                                 stack_nodes=args.stack_nodes)
        result = benchmark(settings, log=lambda text: print(text, file=sys.stderr, flush=True))
    except (ValueError, RuntimeError, OSError) as exc:
        # ShardError, QuantizeError, PolicyError, ReferenceError: one line naming the problem.
        print(f'monet-ros bench: {exc}', file=sys.stderr)
        return 2
    print(format_table(result))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n', encoding='utf-8')
    print(f'wrote {out}')
    return 0

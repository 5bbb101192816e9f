"""``monet-ros bench``: how fast the onboard pieces run on this machine, each beside a baseline.

Every figure is a per-call wall time in ms: its p50 and p99 within each repeat, the median of
those over ``--repeats``, and their spread (min, max) over repeats. Figures that are compared
run interleaved in one process, in blocks of ``--block`` consecutive calls whose order rotates,
so a noisy machine (other jobs on the cores) slows them alike and their ratio holds, while each
call finds its own weights in cache as consecutive frames do; each ratio is the median of the
per-repeat ratios of p50s, with its spread.

Sections (``SECTIONS``, each a function of the settings returning a dict with ``rows``):

- model: the network per frame at batch 1 on prepared inputs (``Policy.run_prepared``): eager
  torch (baseline), ONNX Runtime fp32, ONNX Runtime int8 (quantised here from the fp32 export
  with ``model.quantize``), plus the preprocessing. Beside them the compute floor: FLOPs per
  frame (torch's flop counter: convolutions and matmuls) over the GEMM throughput measured on
  the same threads; for int8 the convolutions over the int8 GEMM rate (ONNX Runtime
  MatMulInteger, u8 x s8) and the rest over the fp32 one.
- localisation: ``ScanLocaliser.update`` per 1081-beam scan, default beam subsampling and all
  beams, against the 25 ms scan period (40 Hz).
- topology_map: ``render_topology_map`` per pose along held-out routes, against 25 ms.
- interpreter: the decoder's ``predict_proba`` + entropy per latent decision, against the
  camera period (1/15 s).
- replay: reading + decoding a recorded MCAP bag (camera frames and scans), per message and as
  a multiple of real time.

The JSON keeps the machine, the library versions, the threads and the settings beside the
sections, as a list, so another section (the stack over DDS) adds one entry to ``SECTIONS``.
"""
import dataclasses
import datetime
import json
import math
import os
import pathlib
import platform
import sys
import tempfile
import time

import numpy as np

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

    def __post_init__(self):
        for name in ('repeats', 'frames', 'block', 'threads', 'calibration_frames',
                     'eval_frames'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'--{name.replace("_", "-")} must be >= 1, '
                                 f'got {getattr(self, name)}')
        if int(self.warmup) < 0:
            raise ValueError(f'warmup must be >= 0, got {self.warmup}')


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
            'onnx_int8': network(int8),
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
        row('preprocess', 'preprocessing (crop, resize, scale; map to float)',
            runs['preprocess']),
    ]
    for r in rows[:3]:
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


SECTIONS = (
    ('model', model_section),
    ('localisation', localisation_section),
    ('topology_map', topology_map_section),
    ('interpreter', interpreter_section),
    ('replay', replay_section),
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
        section = {'name': name, **fn(settings)}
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
                  _ratio_text(r), _reference_text(r)] for r in rows]
        widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(headers)]
        lines += ['', section['title'],
                  '  '.join(h.ljust(w) for h, w in zip(headers, widths)).rstrip(),
                  '  '.join('-' * w for w in widths)]
        lines += ['  '.join(c.ljust(w) for c, w in zip(t, widths)).rstrip() for t in table]
        if section['name'] == 'model':
            lines += _model_notes(section)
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
                                 sections=tuple(args.sections or ()))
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

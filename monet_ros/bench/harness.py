"""How the bench times things: interleaved blocks, p50/p99 summaries and ratios, rows.

Also the machine (CPU model and flags, cores, load) and library versions every result
records, and the GEMM throughput that the model section's compute floor is measured against.
"""
import os
import platform
import time

import numpy as np

from monet_ros import machine


DEFAULT_OUT = 'out/bench/bench.json'
SCHEMA = 'monet_ros.bench/1'
SCAN_PERIOD_MS = 1000.0 / 40.0   # Hokuyo UST-20LX at 40 Hz
CAMERA_PERIOD_MS = 1000.0 / 15.0  # the policy rate (EpisodeConfig.control_hz)
INT8_TARGET_SPEEDUP = 1.5        # issue 11: int8 at least 1.5x faster than fp32 ONNX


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


def paced(fns, settings, period_s, calls=60):
    """Time each ``fn(i)`` once every ``period_s`` (sleeping between), the functions alternating.

    The way a node runs the network: one frame per camera period, the CPU idle in between. On
    the 2-core AMD EPYC VM an fp32 call after a 33 ms sleep took 7.47 ms p50 where back-to-back
    calls took 4.94 ms (docs/performance.md, "The model in the stack"). Returns what
    ``interleaved`` returns, ``settings.repeats`` arrays of ``calls`` each.
    """
    names = list(fns)
    runs = {name: [] for name in names}
    for repeat in range(settings.repeats):
        current = {name: np.empty(calls) for name in names}
        for j in range(calls):
            for name in names[repeat % len(names):] + names[:repeat % len(names)]:
                time.sleep(period_s)
                start = time.perf_counter()
                fns[name](j)
                current[name][j] = (time.perf_counter() - start) * 1e3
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
    model, flags = machine.cpu_model(), machine.cpu_flags()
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

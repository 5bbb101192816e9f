"""The backend ``auto`` picks for a folder of exports of one model: measured here, then cached.

``choose(folder)`` finds the exports of one model (fp32 ONNX, int8 ONNX, a TensorRT engine
where the tensorrt package imports; all must record the same checkpoint SHA-256), times each on
the same fixed inputs, keeps those whose steering and throttle stay within
``quantize.MAX_ACTION_ERROR`` of the fp32 export (the bound ``export-onnx --int8`` holds an
int8 file to) and picks the fastest by p50. The record, with every candidate's figures, the CPU,
the library versions and the threads, is cached as JSON once per machine
(``$XDG_CACHE_HOME/monet_ros``, else ``~/.cache/monet_ros``), keyed by all of these and the files'
SHA-256: a new library, CPU, thread count or file is measured again. ``Policy.load`` uses it for
a folder with backend 'auto'; docs/performance.md ("The backend auto picks") has the figures.

The inputs are fixed and deterministic, not rendered by the simulator (which this layer may not
import): three drawn corridor views at the training camera's 640x480 mono8, each with the
topology map ``navigation.topology_map`` renders for a route through a crossing (left, straight,
right). Uniform noise would not do for the agreement check: the int8 file, calibrated on
corridor frames, differs from fp32 by about 0.1 on noise and by 0.013 on these.
"""
from dataclasses import dataclass
import datetime
import hashlib
import importlib
import importlib.metadata
import importlib.util
import json
import logging
import os
import pathlib
import platform
import time

import numpy as np

from monet_ros import cachefile, machine
from monet_ros.hashing import file_sha256
from monet_ros.model.inference import ENGINE_SUFFIXES, Policy, PolicyError
from monet_ros.model.quantize import MAX_ACTION_ERROR
from monet_ros.navigation.road_graph import RoadGraph, Route
from monet_ros.navigation.topology_map import render_topology_map, TopologyMapConfig

# Bump when the record's fields or the measurement change: older cache entries then miss.
CACHE_FORMAT = 1
CACHE_FILE = 'backend_choice.json'
# Entries kept in the cache file (one per folder, thread count and library set measured).
CACHE_ENTRIES = 16
# Untimed calls per candidate, then timed calls in blocks that rotate between the candidates,
# so a machine that gets busier slows them alike. 50 calls of ~5 ms: well under a second each.
WARMUP_CALLS = 5
TIMED_CALLS = 50
BLOCK_CALLS = 10
KIND_FP32 = 'fp32 ONNX'
KIND_INT8 = 'int8 ONNX'
KIND_ENGINE = 'TensorRT engine'
# ISA flags that decide which backend is faster (int8 dot products above all); in the cache key.
CPU_FLAGS = ('avx2', 'avx512f', 'avx512_vnni', 'avx_vnni', 'amx_int8', 'asimd', 'asimddp')
INPUTS = ('three drawn corridor views (640x480 mono8, vanishing point shifted -20, 0, +25 px) '
          'with topology maps of a route turning left, going straight and turning right at a '
          'crossing (navigation.topology_map)')

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Export:
    """One file of the folder the choice may run: its path, kind and backend."""

    path: pathlib.Path
    kind: str
    backend: str


# ----- the inputs ------------------------------------------------------------------------------
def _corridor(shift_px, height=480, width=640):
    """Draw a corridor seen from its centre line: walls, dark ceiling, floor with a seam."""
    import cv2
    sx, sy = width / 640.0, height / 480.0

    def pts(*xy):
        return np.array([[int(x * sx), int(y * sy)] for x, y in xy], np.int32)

    vx, vy = 320 + shift_px, 196
    img = np.full((height, width), 90, np.uint8)                      # floor
    img[:int(vy * sy)] = 115                                          # walls
    cv2.fillPoly(img, [pts((0, 0), (640, 0), (vx + 40, vy - 90), (vx - 40, vy - 90))], 45)
    cv2.fillPoly(img, [pts((vx - 40, vy - 90), (vx + 40, vy - 90), (vx + 12, vy - 6),
                           (vx - 12, vy - 6))], 45)                   # ceiling
    for x in (0, 120, 210, 260):                                      # wall panel seams
        cv2.line(img, (int(x * sx), 0), (int(x * sx), int(vy * sy)), 70, 2)
    cv2.line(img, (int(vx * sx), int(vy * sy)), (int((vx - 30) * sx), height), 60, 8)
    for y in (230, 280, 370):                                         # floor tile seams
        cv2.line(img, (0, int(y * sy)), (width, int(y * sy)), 65, 4)
    for x in (0, 640):                                                # skirting lines
        cv2.line(img, (int(x * sx), int((vy + 30) * sy)), (int(vx * sx), int(vy * sy)), 70, 3)
    return img


def probe_frames(raw_size=(480, 640), map_size=64):
    """Return the fixed inputs: [(mono8 frame (H, W), topology map (M, M, 3) uint8)] x 3."""
    nodes = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [6.0, -4.0], [12.0, 0.0]])
    graph = RoadGraph(nodes, np.array([[0, 1], [1, 2], [1, 3], [1, 4]]))
    cfg = TopologyMapConfig(output_size=int(map_size))
    out = []
    for shift, x, goal in ((-20, 2.0, 2), (0, 3.5, 4), (25, 5.0, 3)):
        route = Route(nodes[[0, 1, goal]])
        out.append((_corridor(shift, *raw_size),
                    render_topology_map((x, 0.0, 0.0), graph, route, cfg)))
    return out


# ----- the machine -----------------------------------------------------------------------------
def cpu_model():
    """Return the CPU's model name (monet_ros/machine.py)."""
    return machine.cpu_model()


def cpu_flags():
    """Return the flags of ``CPU_FLAGS`` this CPU has (x86 ``flags``, Arm ``Features``)."""
    have = machine.cpu_flags()
    return [flag for flag in CPU_FLAGS if flag in have]


def _version(name):
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def library_versions(engines=False):
    """Return the versions of the libraries the figures depend on (None: not installed)."""
    versions = {name: _version(name) for name in ('onnxruntime', 'torch', 'numpy')}
    if engines:
        versions['tensorrt'] = _version('tensorrt') or _tensorrt_module_version()
    return versions


def _tensorrt_module_version():
    try:
        return importlib.import_module('tensorrt').__version__
    except ImportError:
        return None


# ----- the exports -----------------------------------------------------------------------------
def find_exports(source):
    """Return the candidate files of a folder (or a list of files): ONNX, then engines.

    Files are sorted by name; an ONNX file's kind (fp32 or int8) is read when it is loaded.
    Hidden files (a partial write) are skipped. PolicyError when there is no ONNX file.
    """
    if isinstance(source, (str, os.PathLike)):
        folder = pathlib.Path(source)
        if not folder.is_dir():
            raise PolicyError(f'{folder}: not a folder of model exports')
        files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith('.'))
        where = folder
    else:
        files = [pathlib.Path(p) for p in source]
        where = ', '.join(str(p) for p in files)
    exports = [Export(p, '', 'onnx') for p in files if p.suffix.lower() == '.onnx']
    exports += [Export(p, KIND_ENGINE, 'tensorrt') for p in files
                if p.suffix.lower() in ENGINE_SUFFIXES]
    if not any(e.backend == 'onnx' for e in exports):
        raise PolicyError(f'{where}: no .onnx export to choose from (backend auto measures the '
                          f'exports of one model against its fp32 ONNX file)')
    return exports


def file_for_backend(folder, backend):
    """Return the one file of ``folder`` an explicit backend loads, or raise PolicyError.

    torch loads the .pt checkpoint, onnx the fp32 .onnx export, tensorrt the engine.
    """
    folder = pathlib.Path(folder)
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith('.'))
    if backend == 'torch':
        found = [p for p in files if p.suffix.lower() == '.pt']
    elif backend == 'tensorrt':
        found = [p for p in files if p.suffix.lower() in ENGINE_SUFFIXES]
    else:
        found = [p for p in files if p.suffix.lower() == '.onnx'
                 and Policy.load(p, backend='onnx', num_threads=1).quantization is None]
    if len(found) != 1:
        names = ', '.join(p.name for p in found) or 'none'
        raise PolicyError(f'{folder}: backend {backend} needs exactly one file to load in the '
                          f'folder, found {names}; name the file in model_path')
    return found[0]


def file_with_sha256(folder, sha256):
    """Return the model file of ``folder`` whose SHA-256 is ``sha256``; PolicyError if none."""
    folder = pathlib.Path(folder)
    want = str(sha256).strip().lower()
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in ('.pt', '.onnx', *ENGINE_SUFFIXES):
            if file_sha256(p) == want:
                return p
    raise PolicyError(f'{folder}: no model file in the folder has the SHA-256 {want}; '
                      f'refusing to load any')


# ----- timing ----------------------------------------------------------------------------------
def measure(runs, *, warmup=WARMUP_CALLS, calls=TIMED_CALLS, block=BLOCK_CALLS,
            clock=time.perf_counter):
    """Time ``runs`` {name: fn(i)}: ``warmup`` untimed calls each, then ``calls`` timed ones.

    The timed calls go in blocks of ``block``, the order of the candidates rotating block by
    block. Returns {name: float64 array of ms per call}.
    """
    names = list(runs)
    for name in names:
        for i in range(warmup):
            runs[name](i)
    out = {name: np.empty(calls) for name in names}
    done, turn = 0, 0
    while done < calls:
        size = min(block, calls - done)
        shift = turn % len(names)
        for name in names[shift:] + names[:shift]:
            for j in range(done, done + size):
                start = clock()
                runs[name](warmup + j)
                out[name][j] = (clock() - start) * 1e3
        done += size
        turn += 1
    return out


# ----- the choice ------------------------------------------------------------------------------
def default_cache_dir():
    """Return $XDG_CACHE_HOME/monet_ros, else ~/.cache/monet_ros (monet_ros/cachefile.py)."""
    return cachefile.default_cache_dir()


def cache_key(exports, *, num_threads, io_binding, tolerance):
    """Return (digest, the fields it is made of) for a set of exports measured on this machine."""
    fields = {
        'format': CACHE_FORMAT, 'cpu': cpu_model(), 'isa': cpu_flags(),
        'cpu_count': os.cpu_count(), 'machine': platform.machine(),
        'versions': library_versions(any(e.backend == 'tensorrt' for e in exports)),
        'files': {e.path.name: file_sha256(e.path) for e in exports},
        'threads': int(num_threads), 'io_binding': bool(io_binding),
        'tolerance': float(tolerance), 'inputs': INPUTS,
        'calls': [WARMUP_CALLS, TIMED_CALLS, BLOCK_CALLS],
    }
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest(), fields


def _read_cache(path):
    """Return (entries dict, warning or None); a missing file is no warning, a corrupt one is."""
    try:
        data = json.loads(path.read_text(encoding='utf-8'))
    except FileNotFoundError:
        return {}, None
    except (OSError, ValueError) as exc:
        return {}, f'{path}: unreadable cache ({type(exc).__name__}: {exc}); measuring again'
    if (not isinstance(data, dict) or data.get('format') != CACHE_FORMAT
            or not isinstance(data.get('choices'), dict)):
        return {}, f'{path}: not a backend choice cache of format {CACHE_FORMAT}; measuring again'
    return data['choices'], None


def _write_cache(path, entries):
    """Write the newest CACHE_ENTRIES entries atomically; return None or a warning."""
    keep = sorted(entries.items(), key=lambda kv: str(kv[1].get('measured_at', '')))
    data = {'format': CACHE_FORMAT, 'choices': dict(keep[-CACHE_ENTRIES:])}
    return cachefile.write_json(path, data, indent=1, sort_keys=True)


def _complete(record, exports):
    """Return whether a cached record names these files and has every candidate's figures."""
    try:
        names = {e.path.name for e in exports}
        return (record['chosen'] in names and {c['file'] for c in record['candidates']} == names
                and all('p50_ms' in c and 'kept' in c for c in record['candidates']))
    except (KeyError, TypeError):
        return False


def choose(source, *, num_threads=1, io_binding=False, tolerance=MAX_ACTION_ERROR,
           use_cache=True, refresh=False, cache_dir=None, timer=None):
    """Return the choice record for a folder (or a list) of exports of one model.

    ``use_cache`` reads and writes the cache (``cache_dir``, default ``default_cache_dir()``);
    ``refresh`` measures even when the cache has the key, then stores the new record. ``timer``
    (default ``measure``) takes {file name: fn(i)} and returns {file name: ms per call}.
    PolicyError (one line) for exports of different checkpoints, no fp32 export, or an fp32
    export that does not load.
    """
    exports = find_exports(source)
    key, fields = cache_key(exports, num_threads=num_threads, io_binding=io_binding,
                            tolerance=tolerance)
    path = pathlib.Path(cache_dir or default_cache_dir()) / CACHE_FILE
    entries, warning = _read_cache(path) if use_cache else ({}, None)
    if warning:
        _log.warning(warning)
    cached = entries.get(key)
    if use_cache and not refresh and isinstance(cached, dict) and _complete(cached, exports):
        return {**cached, 'cache': {'path': str(path), 'status': 'cached'}}
    record = _measure_choice(exports, num_threads=num_threads, io_binding=io_binding,
                             tolerance=tolerance, timer=timer or measure)
    record.update(key=key, **{k: fields[k] for k in ('cpu', 'isa', 'cpu_count', 'versions',
                                                     'threads', 'io_binding')})
    status = 'measured' if cached is None else 'measured again'
    if warning:
        status = 'measured again: the cache file was corrupt'
    if use_cache:
        entries[key] = record
        written = _write_cache(path, entries)
        if written:
            _log.warning(written)
            status += '; not cached'
    else:
        status = 'measured (cache off)'
    return {**record, 'cache': {'path': str(path), 'status': status}}


def _load_candidates(exports, num_threads, io_binding):
    """Load every export; return [(Export with its kind, Policy or None, refusal or None)]."""
    loaded = []
    for e in exports:
        if e.backend == 'tensorrt' and importlib.util.find_spec('tensorrt') is None:
            loaded.append((e, None, 'the tensorrt package is not installed here'))
            continue
        try:
            policy = Policy.load(e.path, backend=e.backend, num_threads=num_threads,
                                 io_binding=io_binding)
        except PolicyError as exc:
            loaded.append((e, None, f'does not load ({exc})'))
            continue
        kind = e.kind
        if e.backend == 'onnx':
            q = policy.quantization
            kind = KIND_FP32 if q is None else KIND_INT8
            if q is not None and q.get('target') == 'tensorrt':
                loaded.append((Export(e.path, 'int8 ONNX for TensorRT', 'onnx'), None,
                               'quantised for trtexec --int8 (target tensorrt), not for ONNX '
                               'Runtime'))
                continue
        loaded.append((Export(e.path, kind, e.backend), policy, None))
    # fp32 first: the reference for the others, and the one a tie goes to.
    order = {KIND_FP32: 0, KIND_INT8: 1, KIND_ENGINE: 2}
    return sorted(loaded, key=lambda item: order.get(item[0].kind, 3))


def _check_one_model(loaded):
    """Raise PolicyError unless every loaded export records one checkpoint SHA-256."""
    recorded = {e.path.name: p.checkpoint_sha256 for e, p, _ in loaded if p is not None}
    if len(set(recorded.values())) > 1 or None in recorded.values():
        what = ', '.join(f'{name} records {(sha or "none")[:12]}'
                         for name, sha in recorded.items())
        raise PolicyError(f'{loaded[0][0].path.parent}: the exports are not of one checkpoint '
                          f"({what}); keep one model's exports in a folder, or name the file")
    return next(iter(recorded.values()), None)


def _measure_choice(exports, *, num_threads, io_binding, tolerance, timer):
    loaded = _load_candidates(exports, num_threads, io_binding)
    reference = next((p for e, p, _ in loaded if p is not None and e.kind == KIND_FP32), None)
    if reference is None:
        why = '; '.join(f'{e.path.name}: {r}' for e, _, r in loaded if r) or 'every .onnx is int8'
        raise PolicyError(f'{exports[0].path.parent}: no loadable fp32 ONNX export to measure '
                          f'the others against ({why})')
    checkpoint = _check_one_model(loaded)
    probes = [reference.prepare(frame, tmap)
              for frame, tmap in probe_frames(reference.raw_size, reference.map_size)]
    wanted = [r.action for r in (reference.run_prepared(*x) for x in probes)]
    candidates, runs = [], {}
    for e, policy, refusal in loaded:
        entry = {'file': e.path.name, 'kind': e.kind or 'ONNX', 'backend': e.backend,
                 'sha256': file_sha256(e.path), 'p50_ms': None, 'p99_ms': None,
                 'action_error': None, 'kept': False, 'reason': refusal}
        candidates.append(entry)
        if policy is None:
            continue
        error = max(float(np.max(np.abs(policy.run_prepared(*x).action - want)))
                    for x, want in zip(probes, wanted))
        entry['action_error'] = error
        if not error <= tolerance:   # NaN is refused too
            entry['reason'] = (f'steering or throttle differ from fp32 by up to {error:.4f} > '
                               f'{tolerance:g}')
            continue
        entry['kept'] = True

        def run(i, policy=policy):
            return policy.run_prepared(*probes[i % len(probes)])

        runs[e.path.name] = run
    times = timer(runs)
    for entry in candidates:
        if entry['file'] in times:
            ms = np.asarray(times[entry['file']], np.float64)
            entry['p50_ms'] = float(np.percentile(ms, 50))
            entry['p99_ms'] = float(np.percentile(ms, 99))
    kept = [c for c in candidates if c['kept']]
    best = min(kept, key=lambda c: c['p50_ms'])   # the first (fp32) wins a tie
    for c in kept:
        c['reason'] = 'chosen: the fastest p50' if c is best else (
            f'agrees, slower by {c["p50_ms"] - best["p50_ms"]:.2f} ms p50')
    return {
        'format': CACHE_FORMAT, 'folder': str(exports[0].path.parent),
        'chosen': best['file'], 'kind': best['kind'], 'backend': best['backend'],
        'rule': f'the fastest p50 of the exports whose steering and throttle stay within '
                f'{tolerance:g} of fp32 on every input',
        'candidates': candidates, 'checkpoint_sha256': checkpoint, 'inputs': INPUTS,
        'warmup': WARMUP_CALLS, 'calls': TIMED_CALLS, 'tolerance': float(tolerance),
        'measured_at': datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec='seconds'),
        # Not in the key: the figures and even the order can change with the load (the
        # docs/performance.md section says by how much); `monet-ros bench` measures again.
        'loadavg': [round(x, 2) for x in os.getloadavg()],
    }


def describe(record):
    """Return the choice as one line: every candidate's figures and verdict, then the machine."""
    parts = []
    for c in record['candidates']:
        figures = (f'{c["p50_ms"]:.2f} ms p50 / {c["p99_ms"]:.2f} ms p99'
                   if c.get('p50_ms') is not None else 'not timed')
        error = (f', action error {c["action_error"]:.4f}'
                 if c.get('action_error') is not None else '')
        verdict = 'CHOSEN' if c['file'] == record['chosen'] else (
            'kept, slower' if c['kept'] else f'refused: {c["reason"]}')
        parts.append(f'{c["kind"]} {c["file"]} {figures}{error} {verdict}')
    v = record.get('versions', {})
    threads = record.get('threads')
    load = record.get('loadavg') or ['?']
    where = (f'{record.get("cpu", "?")}, {threads} thread{"" if threads == 1 else "s"}, '
             f'onnxruntime {v.get("onnxruntime")}, load {load[0]}')
    cache = record.get('cache', {}).get('status', '')
    when = f'{cache} {record.get("measured_at", "")}'.strip()
    return f'backend auto: {"; ".join(parts)} [{where}; {when}]'

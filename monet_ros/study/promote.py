"""``monet-ros promote CANDIDATE``: the gate a model passes before it reaches the car.

The candidate (a fine-tuned checkpoint, say) and the baseline (by default the shipped model,
checked against monet_ros/reference/SHA256SUMS) drive the same held-out closed-loop scenarios,
with the same seeds, in one run (``sim/evaluate.py``). Per task (ST, SI, LT, RT, CA and all)
the candidate loses when it has fewer successes than the baseline (``compare``, a pure
function); it is promoted only when it loses on none, so a tie passes. Exit 0 promoted, 1
refused (naming the tasks it loses), 2 bad input (one line). ``--install DIR`` copies the
candidate there, only when it is promoted; nothing else is written outside ``--out`` but the
baseline cache (below).

The gate judges on heldout and heldout2 by default: val1 is the world recipes are tuned on
(docs/architecture.md, "A world"), so a win there says less.

The baseline's drives are the same every time the same model meets the same scenarios, so each
(world, seed) of them is kept in a cache ($XDG_CACHE_HOME/monet_ros/promote, ``--baseline-cache``)
under a key of everything its outcome depends on: the baseline's SHA-256, the world, seed,
tasks and limit, the inference threads, this machine's CPU and its flags, the library versions
and a digest of the package's own code and data files. Any change to one of them drives the
baseline again; ``--no-baseline-cache`` always does (docs/model.md).
"""
import hashlib
import json
import os
import pathlib
import sys
import tempfile
import time

REPORT_VERSION = 1
REPORT_FILE = 'promote.json'
DEFAULT_WORLDS = ('heldout', 'heldout2')
SUMS_FILE = 'SHA256SUMS'
CACHE_FORMAT = 1
# The package's files whose bytes the baseline's drives depend on (code, worlds, scenarios).
_CODE_SUFFIXES = ('.py', '.yaml', '.json', '.geojson')


class PromoteError(ValueError):
    """Bad input for the gate (a file that is no model, a world that is no held-out world)."""


def gate_tasks():
    """Return the tasks judged, in order: the simulator's five, then 'all'."""
    from monet_ros.sim.tasks import TASKS
    return (*TASKS, 'all')


def compare(baseline, candidate, tasks=None):
    """Judge per-task results: {task: {'success': k, 'total': n}} of the baseline and candidate.

    Returns {'tasks': {task: {'baseline', 'candidate', 'total', 'verdict'}}, 'losses': [task],
    'promoted': bool}. The verdict is 'worse' with fewer successes than the baseline,
    'better' with more, 'same' on a tie and 'none' for a task without scenarios. Both must
    have run the same scenarios: a task whose totals differ is a ValueError.
    """
    out = {}
    for task in tasks or gate_tasks():
        base, cand = baseline.get(task, {}), candidate.get(task, {})
        total = int(base.get('total', 0))
        if int(cand.get('total', 0)) != total:
            raise ValueError(f'{task}: the baseline ran {total} scenarios, the candidate '
                             f'{int(cand.get("total", 0))}; the gate compares the same ones')
        kb, kc = int(base.get('success', 0)), int(cand.get('success', 0))
        verdict = ('none' if total == 0 else 'worse' if kc < kb else 'better' if kc > kb
                   else 'same')
        out[task] = {'baseline': kb, 'candidate': kc, 'total': total, 'verdict': verdict}
    losses = [task for task, row in out.items() if row['verdict'] == 'worse']
    return {'tasks': out, 'losses': losses, 'promoted': not losses}


def sum_per_task(per_task_rows):
    """Sum several EvaluationResults.per_task() tables into one {task: success, total}."""
    out = {}
    for rows in per_task_rows:
        for task, row in rows.items():
            acc = out.setdefault(task, {'success': 0, 'total': 0})
            acc['success'] += int(row['success'])
            acc['total'] += int(row['total'])
    return out


def table(verdict):
    """Return the per-task rows (baseline, candidate, verdict) and the decision, as text."""
    lines = [f'{"task":<6}{"baseline":>10}{"candidate":>11}  verdict']
    for task, row in verdict['tasks'].items():
        base = f'{row["baseline"]}/{row["total"]}'
        cand = f'{row["candidate"]}/{row["total"]}'
        lines.append(f'{task:<6}{base:>10}{cand:>11}  {row["verdict"]}')
    if verdict['promoted']:
        lines.append('promoted: no task worse than the baseline')
    else:
        lines.append('refused: fewer successes than the baseline on ' + ', '.join(
            f'{t} ({verdict["tasks"][t]["candidate"]} < {verdict["tasks"][t]["baseline"]})'
            for t in verdict['losses']))
    return '\n'.join(lines)


# ---- the run ----------------------------------------------------------------------------------
def _load(path, role, expected_sha256, threads):
    """Return (Policy, sha256) of a model file, its hash checked; PromoteError in one line."""
    from monet_ros.hashing import file_sha256
    from monet_ros.model.inference import Policy
    path = pathlib.Path(path)
    if path.suffix not in ('.pt', '.onnx'):
        raise PromoteError(f'{role} {path}: not a .pt checkpoint or .onnx export file')
    if not path.is_file():
        raise PromoteError(f'{role} {path}: no such file')
    try:
        sha = file_sha256(path)
    except OSError as exc:
        raise PromoteError(f'{role} {path}: unreadable ({exc.strerror or exc})') from None
    if expected_sha256 and sha != expected_sha256.strip().lower():
        raise PromoteError(f'{role} {path}: SHA-256 {sha} does not match the expected '
                           f'{expected_sha256}')
    try:
        # Loaded by the hash just taken: the bytes judged are the bytes hashed.
        return Policy.load(path, expected_sha256=sha, num_threads=threads), sha
    except (RuntimeError, ValueError, OSError) as exc:  # PolicyError, CheckpointError
        text = ' '.join(str(exc).split())
        raise PromoteError(f'{role}: {text}') from None


def _baseline_sha(path):
    """Return the SHA-256 that SHA256SUMS records for the shipped model (None for another)."""
    from monet_ros import reference
    path = pathlib.Path(path)
    if path.resolve() != reference.CHECKPOINT.resolve():
        return None
    try:
        return reference.recorded_sums()[reference.CHECKPOINT.name]
    except (reference.ReferenceError, KeyError) as exc:
        raise PromoteError(f'baseline {path}: no SHA-256 recorded ({exc})') from None


def _scenarios(world_name, seed, tasks, limit):
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world
    world = load_world(world_name, seed)
    scenarios = load_scenarios(world.name, world, seed, tasks=tasks)
    return world, scenarios[:limit] if limit else scenarios


# ---- the baseline's cache ---------------------------------------------------------------------
def default_cache_dir():
    """Return $XDG_CACHE_HOME/monet_ros/promote, else ~/.cache/monet_ros/promote."""
    from monet_ros import cachefile
    return cachefile.default_cache_dir('promote')


def code_digest(root=None):
    """SHA-256 over the names and bytes of the package's code and data files (not the models)."""
    root = pathlib.Path(root or pathlib.Path(__file__).resolve().parents[1])
    digest = hashlib.sha256()
    for path in sorted(root.rglob('*')):
        if (path.suffix in _CODE_SUFFIXES and '__pycache__' not in path.parts
                and path.is_file()):
            digest.update(path.relative_to(root).as_posix().encode() + b'\0')
            digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def baseline_cache_key(baseline_sha256, world, seed, *, tasks, limit, threads, code,
                       sensor=None):
    """Return (digest, fields): what one (world, seed) of the baseline's drives depends on."""
    from monet_ros import machine
    from monet_ros.sim.evaluate import sensor_fields
    fields = {
        'format': CACHE_FORMAT, 'baseline_sha256': baseline_sha256, 'world': world,
        'seed': int(seed), 'tasks': list(tasks) if tasks else None, 'limit': int(limit),
        'sensor': sensor or sensor_fields(None),
        'threads': int(threads), 'cpu_count': os.cpu_count() if not threads else None,
        'cpu': machine.cpu_model(),
        'cpu_flags': hashlib.sha256(' '.join(sorted(machine.cpu_flags())).encode()).hexdigest(),
        'versions': _versions(), 'code': code,
    }
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest(), fields


def _read_cached(cache, key):
    """Return the cached baseline row of ``key``, or None (missing, unreadable, another key)."""
    try:
        data = json.loads((cache / f'baseline-{key}.json').read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get('key') != key or 'row' not in data:
        return None
    return data['row']


def _write_cached(cache, key, fields, row):
    """Store a baseline row atomically; return None or a warning (the gate goes on)."""
    from monet_ros import cachefile
    return cachefile.write_json(cache / f'baseline-{key}.json',
                                {'key': key, 'fields': fields, 'row': row,
                                 'created_unix': time.time()},
                                what='baseline cache', indent=1)


def run_gate(candidate, baseline, *, worlds=DEFAULT_WORLDS, seeds=(0,), tasks=None, limit=0,
             threads=0, candidate_sha256=None, progress=None, cache=None, cfg=None):
    """Evaluate both models on the same scenarios and seeds; return the report dict.

    ``cfg`` is the episodes' EpisodeConfig (``sim.evaluate.episode_config_for``: camera noise,
    so that each seed sees other frames), None for the default noiseless camera.

    ``tasks`` keeps only scenarios of those tasks, ``limit`` the first so many of each world
    (both for quick checks). ``progress(world, seed, role, result)`` follows each scenario.
    ``cache`` (a folder, or None for none) holds the baseline's drives by their key (module
    docstring): a (world, seed) found there is not driven again. Raises PromoteError on bad
    input, before anything is driven.
    """
    from monet_ros.sim.evaluate import evaluate, NetworkDriver, sensor_fields
    from monet_ros.sim.scenarios import ScenarioError
    from monet_ros.sim.world import EVALUATION_WORLDS, WorldError
    bad = [w for w in worlds if w not in EVALUATION_WORLDS]
    if bad or not worlds:
        raise PromoteError(f'worlds {bad or list(worlds)}: the gate judges on the held-out '
                           f'evaluation worlds {", ".join(EVALUATION_WORLDS)}')
    if not seeds or limit < 0:
        raise PromoteError('give at least one seed, and --limit >= 0')
    models = {}
    # The candidate first: a bad file is refused before the baseline is even loaded.
    models['candidate'] = _load(candidate, 'candidate', candidate_sha256, threads)
    models['baseline'] = _load(baseline, 'baseline', _baseline_sha(baseline), threads)
    models = {role: models[role] for role in ('baseline', 'candidate')}
    folder = None if cache is None else str(pathlib.Path(cache).resolve())
    runs, cache_use = [], {'hits': 0, 'misses': 0, 'folder': folder, 'warnings': []}
    code = code_digest() if cache is not None else None
    t0 = time.monotonic()
    for world_name in worlds:
        for seed in seeds:
            row = {'world': world_name, 'seed': int(seed)}
            key = fields = None
            if cache is not None:
                key, fields = baseline_cache_key(models['baseline'][1], world_name, seed,
                                                 tasks=tasks, limit=limit, threads=threads,
                                                 code=code, sensor=sensor_fields(cfg))
                cached = _read_cached(pathlib.Path(cache), key)
                if cached is not None:
                    row['baseline'] = dict(cached, cached=key)
                    cache_use['hits'] += 1
                else:
                    cache_use['misses'] += 1
            for role, (policy, _) in models.items():
                if role in row:
                    continue
                try:
                    # Built afresh per model from (world, seed): the same scenarios, untouched.
                    world, scenarios = _scenarios(world_name, seed, tasks, limit)
                except (ScenarioError, WorldError, ValueError) as exc:
                    raise PromoteError(f'{world_name}: {exc}') from None
                driver = NetworkDriver(policy)
                report = None if progress is None else (
                    lambda r, role=role: progress(world_name, seed, role, r))
                results = evaluate(lambda car, s, d=driver: d, world, scenarios, seed,
                                   cfg=cfg, policy_name=str(policy.path), progress=report)
                row[role] = {'per_task': results.per_task(),
                             'outcomes': results.outcome_counts(),
                             'scenarios': [{'name': r.name, 'task': r.task,
                                            'outcome': r.outcome} for r in results.scenarios]}
                if role == 'baseline' and key is not None:
                    warning = _write_cached(pathlib.Path(cache), key, fields, row[role])
                    if warning:
                        cache_use['warnings'].append(warning)
            runs.append(row)
    verdict = compare(sum_per_task(r['baseline']['per_task'] for r in runs),
                      sum_per_task(r['candidate']['per_task'] for r in runs))
    return {
        'version': REPORT_VERSION, 'kind': 'monet_ros.promote',
        'verdict': 'promoted' if verdict['promoted'] else 'refused',
        'losses': verdict['losses'], 'per_task': verdict['tasks'],
        'candidate': {'path': str(pathlib.Path(candidate).resolve()),
                      'sha256': models['candidate'][1]},
        'baseline': {'path': str(pathlib.Path(baseline).resolve()),
                     'sha256': models['baseline'][1]},
        'worlds': list(worlds), 'seeds': [int(s) for s in seeds],
        'sensor': sensor_fields(cfg),
        'tasks': list(tasks) if tasks else None, 'limit': int(limit),
        'runs': runs, 'baseline_cache': cache_use, 'wall_s': round(time.monotonic() - t0, 1),
        'versions': _versions(), 'created_unix': time.time(), 'installed': None,
    }


def _versions():
    import numpy as np

    from monet_ros.model.checkpoint import software_versions
    return {**software_versions(), 'numpy': np.__version__}


# ---- installing -------------------------------------------------------------------------------
def install(candidate, sha256, folder, name=None):
    """Copy ``candidate`` (of hash ``sha256``) into ``folder`` atomically; return its path.

    The copy is checked against ``sha256`` (the bytes judged), and a SHA256SUMS in ``folder``
    (the shipped model's folder has one) gets the file's line updated.
    """
    from monet_ros.hashing import file_sha256
    src, folder = pathlib.Path(candidate), pathlib.Path(folder)
    target = folder / (name or src.name)
    if target.exists() and target.resolve() == src.resolve():
        raise PromoteError(f'{target}: is the candidate itself')
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{target.name}.', suffix='.tmp', dir=folder)
    try:
        with os.fdopen(fd, 'wb') as out, open(src, 'rb') as f:
            while chunk := f.read(1 << 22):
                out.write(chunk)
            out.flush()
            os.fsync(out.fileno())
        if file_sha256(tmp) != sha256:
            raise PromoteError(f'{src}: changed since it was judged (SHA-256 is no longer '
                               f'{sha256}); nothing installed')
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    sums = folder / SUMS_FILE
    if sums.is_file():
        lines = [line for line in sums.read_text().splitlines()
                 if line.strip() and line.split(maxsplit=1)[-1].lstrip('*') != target.name]
        lines.append(f'{sha256}  {target.name}')
        tmp_sums = sums.with_name(f'.{SUMS_FILE}.tmp')
        tmp_sums.write_text('\n'.join(lines) + '\n')
        os.replace(tmp_sums, sums)
    return target


# ---- command line -----------------------------------------------------------------------------
def add_arguments(parser):
    """Register the promote subcommand's arguments."""
    parser.add_argument('candidate', metavar='CANDIDATE',
                        help='the model to judge: a .pt checkpoint (or an .onnx export)')
    parser.add_argument('--baseline', default=None, metavar='MODEL',
                        help='the model it must not lose to (default: the shipped '
                             'monet_ros/reference/monet_ref.pt, checked against SHA256SUMS)')
    parser.add_argument('--worlds', nargs='+', default=list(DEFAULT_WORLDS), metavar='WORLD',
                        help='held-out evaluation worlds (default: %(default)s; val1 is the '
                             'tuning world)')
    parser.add_argument('--seeds', nargs='+', type=int, default=[0], metavar='SEED',
                        help='evaluation seeds, each run for both models (default: 0)')
    from monet_ros.sim.evaluate import add_sensor_arguments
    add_sensor_arguments(parser)
    parser.add_argument('--tasks', default=None, metavar='ST,SI,...',
                        help='only scenarios of these tasks (a quick check, not a gate)')
    parser.add_argument('--limit', type=int, default=0, metavar='N',
                        help='only the first N scenarios of each world (0: all)')
    parser.add_argument('--out', default=None, metavar='DIR',
                        help=f'write {REPORT_FILE} here (default: promote/<UTC time>)')
    parser.add_argument('--install', default=None, metavar='DIR',
                        help='when promoted, copy the candidate into DIR (atomically; a '
                             f'{SUMS_FILE} there gets its line)')
    parser.add_argument('--install-name', default=None, metavar='NAME',
                        help="the installed file's name (default: the candidate's)")
    parser.add_argument('--sha256', default=None, metavar='HEX',
                        help='refuse the candidate unless it has this SHA-256')
    parser.add_argument('--threads', type=int, default=0,
                        help='inference threads (0: the runtime default)')
    parser.add_argument('--quiet', action='store_true', help='no per-scenario lines')
    parser.add_argument('--baseline-cache', default=None, metavar='DIR',
                        help="keep the baseline's drives here, by what they depend on, and "
                             'reuse them (default: $XDG_CACHE_HOME/monet_ros/promote)')
    parser.add_argument('--no-baseline-cache', action='store_true',
                        help='drive the baseline again and store nothing')


def run(args):
    """Run the gate: 0 promoted, 1 refused, 2 bad input."""
    from monet_ros import reference
    from monet_ros.sim.evaluate import sensor_config_from, sensor_words

    def fail(message):
        print(f'monet-ros promote: error: {message}', file=sys.stderr)
        return 2
    tasks = None
    if args.tasks:
        tasks = [t.strip().upper() for t in args.tasks.split(',') if t.strip()]
    baseline = args.baseline or str(reference.CHECKPOINT)
    try:
        cfg = sensor_config_from(args)
    except ValueError as exc:
        return fail(exc)

    def progress(world, seed, role, r):
        if not args.quiet:
            print(f'  {world:<9}s{seed:<3}{role:<10}{r.name:<28}{r.task:<5}{r.outcome:<15}'
                  f'{r.time_s:6.1f} s', flush=True)
    out = pathlib.Path(args.out or pathlib.Path('promote') / time.strftime(
        '%Y%m%dT%H%M%SZ', time.gmtime()))
    if out.exists() and not out.is_dir():
        return fail(f'--out {out}: exists and is not a folder')
    try:
        report = run_gate(args.candidate, baseline, worlds=args.worlds, seeds=args.seeds,
                          tasks=tasks, limit=args.limit, threads=args.threads,
                          candidate_sha256=args.sha256, progress=progress, cfg=cfg,
                          cache=None if args.no_baseline_cache
                          else pathlib.Path(args.baseline_cache or default_cache_dir()))
    except PromoteError as exc:
        return fail(exc)
    verdict = {'tasks': report['per_task'], 'losses': report['losses'],
               'promoted': report['verdict'] == 'promoted'}
    print(f'candidate {report["candidate"]["path"]} ({report["candidate"]["sha256"][:12]}) '
          f'against {report["baseline"]["path"]} ({report["baseline"]["sha256"][:12]}), '
          f'worlds {" ".join(report["worlds"])}, seeds {" ".join(map(str, report["seeds"]))}'
          + sensor_words(report.get('sensor')))
    print(table(verdict))
    use = report.get('baseline_cache') or {}
    if use.get('hits'):
        print(f"baseline: {use['hits']} of {use['hits'] + use['misses']} (world, seed) runs "
              f"from the cache in {use['folder']} (--no-baseline-cache drives them again)")
    for warning in use.get('warnings', ()):
        print(f'monet-ros promote: warning: {warning}', file=sys.stderr)
    if verdict['promoted'] and args.install:
        try:
            target = install(args.candidate, report['candidate']['sha256'], args.install,
                             args.install_name)
        except (PromoteError, OSError) as exc:
            return fail(exc)
        report['installed'] = str(target.resolve())
        print(f'installed {target} (SHA-256 {report["candidate"]["sha256"]})')
    elif args.install:
        print(f'not installed into {args.install}')
    try:
        out.mkdir(parents=True, exist_ok=True)
        path = out / REPORT_FILE
        tmp = path.with_name(f'.{REPORT_FILE}.tmp')
        tmp.write_text(json.dumps(report, indent=1) + '\n', encoding='utf-8')
        os.replace(tmp, path)
    except OSError as exc:
        return fail(f'{exc.filename or out}: {exc.strerror or exc}')
    print(f'report: {path}')
    return 0 if verdict['promoted'] else 1

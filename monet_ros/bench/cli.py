"""``monet-ros bench``: the sections, the run that writes the JSON, the command line."""
import dataclasses
import datetime
import inspect
import json
import os
import pathlib
import shlex
import sys
import time


from monet_ros.bench.harness import DEFAULT_OUT, machine_info, SCHEMA, versions
from monet_ros.bench.model import model_section
from monet_ros.bench.per_frame import (camera_section, interpreter_section, localisation_section,
                                       topology_map_section)
from monet_ros.bench.replay import replay_section
from monet_ros.bench.report import format_table
from monet_ros.bench.results import (cpu_flags, git_commit, result_path, run_name,
                                     write_new)
from monet_ros.bench.settings import BenchSettings
from monet_ros.bench.stack import (FLIGHT_RECORDER_AB, STACK_CAMERAS, STACK_FORMS,
                                   STACK_NODE_SETS, stack_section, STACK_VARIANTS)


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
    parser.add_argument('--stack-domain-id', type=int, default=None, metavar='N',
                        help="stack: the nodes' ROS_DOMAIN_ID (default a random one of 10-99 "
                             "other than this shell's)")
    parser.add_argument('--stack-camera', choices=STACK_CAMERAS, default='node',
                        help='stack: node (the camera node plays frames the sim rendered '
                             "beforehand; the car's own camera node, no rendering during the "
                             'run) or sim (the sim renders them, as in up sim); default node')
    parser.add_argument('--stack-variants', nargs='+', metavar='NAME',
                        help='stack: only these variants '
                             f'({", ".join(v.key for v in STACK_VARIANTS)})')
    parser.add_argument('--flight-recorder-ab', action='store_true',
                        help='stack: the flight recorder off and on, the same stack otherwise '
                             f'(--stack-variants {" ".join(FLIGHT_RECORDER_AB)}; the section '
                             'stack unless --sections names others too); with --stack-repeats '
                             '2 or more the order alternates, and each on run asks one '
                             'snapshot inside its window (docs/performance.md)')
    parser.add_argument('--stack-forms', nargs='+', metavar='FORM',
                        help='stack: camera forms the camera node publishes '
                             f'({", ".join(f.key for f in STACK_FORMS)}; default the training '
                             'camera, mono8_640x480)')
    parser.add_argument('--stack-nodes', choices=STACK_NODE_SETS, default='minimal',
                        help='stack: minimal (sim, topology_map, monet, serial_bridge; the sim '
                             'publishes the true pose) or full (as up sim: pose and '
                             'interpreter too); default minimal')
    parser.add_argument('--out', metavar='FILE.json',
                        help=f'JSON results (default {DEFAULT_OUT}, or none with --results)')
    parser.add_argument('--results', metavar='DIR',
                        help='also keep the JSON on file: DIR/<CPU model>_<date>/<name>.json, '
                             'never overwriting (a second run gets -2, -3, ...); make bench '
                             'passes bench_results (bench/results.py)')
    parser.add_argument('--name', metavar='NAME',
                        help='the result file name under --results (default: the sections '
                             'joined by +, or bench for all)')
    parser.add_argument('--note', metavar='TEXT',
                        help='a note kept in the result (e.g. the machine was shared)')


def stack_choice(args):
    """Return (sections, stack variants) of the command line; ValueError where they clash.

    ``--flight-recorder-ab`` is ``--stack-variants`` FLIGHT_RECORDER_AB (the recorder off, then
    on) and, without ``--sections``, the stack section alone.
    """
    sections = tuple(args.sections or ())
    variants = tuple(args.stack_variants or ())
    if not getattr(args, 'flight_recorder_ab', False):
        return sections, variants
    if variants:
        raise ValueError('--flight-recorder-ab runs the variants '
                         f'{" ".join(FLIGHT_RECORDER_AB)}; leave out --stack-variants')
    if sections and 'stack' not in sections:
        raise ValueError('--flight-recorder-ab is a stack run: add stack to --sections')
    return sections or ('stack',), FLIGHT_RECORDER_AB


def run(args):
    """Run the benchmark, print the table, write the JSON; 0, or 2 on bad settings."""
    try:
        sections, variants = stack_choice(args)
        stem = run_name(sections, getattr(args, 'name', None))
        settings = BenchSettings(repeats=args.repeats, frames=args.frames, block=args.block,
                                 threads=args.threads,
                                 model=args.model, calibration=args.calibration,
                                 calibration_frames=args.calibration_frames,
                                 eval_frames=args.eval_frames, seed=args.seed,
                                 sections=sections,
                                 stack_duration=args.stack_duration,
                                 stack_repeats=args.stack_repeats,
                                 stack_camera=args.stack_camera,
                                 stack_rate_hz=args.stack_rate,
                                 stack_variants=variants,
                                 stack_forms=tuple(args.stack_forms or ()),
                                 stack_nodes=args.stack_nodes,
                                 stack_domain_id=args.stack_domain_id)
        result = benchmark(settings, log=lambda text: print(text, file=sys.stderr, flush=True))
    except (ValueError, RuntimeError, OSError) as exc:
        # ShardError, QuantizeError, PolicyError, ReferenceError: one line naming the problem.
        print(f'monet-ros bench: {exc}', file=sys.stderr)
        return 2
    argv = getattr(args, '_argv', None)
    result['run'] = {
        'command': shlex.join(['monet-ros', *argv] if argv is not None else sys.argv),
        'git_commit': git_commit(), 'name': stem, 'note': getattr(args, 'note', None)}
    result['machine']['cpu_flags'] = cpu_flags(result['machine'].get('isa'))
    print(format_table(result))
    results = getattr(args, 'results', None)
    if args.out or not results:
        out = pathlib.Path(args.out or DEFAULT_OUT)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + '\n', encoding='utf-8')
        print(f'wrote {out}')
    if results:
        try:
            kept = write_new(result_path(results, result, stem), result)
        except OSError as exc:
            print(f'monet-ros bench: {exc}', file=sys.stderr)
            return 2
        print(f'wrote {kept}')
    return 0

"""``monet-ros demo`` (what ``make demo`` runs): the whole pipeline on its built-in default.

1. collect a short expert drive in the simulator (rosbag2), the way training data is made;
2. closed-loop success per task of the shipped reference model on the held-out world
   (ROS-free evaluator, the ONNX model);
3. the ROS 2 stack closed loop on the held-out world, one process per node: sim (scenario mode,
   hosting a virtual Arduino), pose, topology_map, monet, interpreter and serial_bridge talking
   to the virtual Arduino over a pseudo-terminal, with record writing the run to a bag;
4. a report from that bag: success per task through the stack, command latency, and a Fig. 7
   style PNG (camera + saliency, probabilities, entropy, steering over time); and, from the
   nodes' trace files (nodes/trace.py), the latency hop by hop (sim render, sim publish ->
   monet receive -> command publish -> serial write) and the share of the frames due after the
   first decision that were decided, with the reason for every one that was not, by the
   bench's own figure code (bench/stack.py ``stack_figures``, docs/performance.md);
5. the same scenarios through the hybrid stack (``up sim --hybrid``, docs/hybrid.md): the
   conventional controller and the arbiter beside MoNet, the bridge driving the arbiter's
   /hybrid/command; its report (hybrid/) marks the hand-overs on its Fig. 7 timeline.
Everything is written under --out (default out/demo), the map and road graph that pose and
topology_map run on included (stack_maps/, the held-out world as map files). DDS stays on
loopback.
"""
import datetime
import json
import pathlib
import shutil
import sys
import time

from monet_ros import topics

# Scenarios run through the ROS stack: one per task keeps the demo within its time budget.
STACK_SCENARIOS = ('st_link_narrow', 'si_fourway_north', 'lt_fourway_to_west',
                   'rt_fourway_to_east', 'ca_east_wide')
RECORD_TOPICS = tuple(topics.absolute(name) for name in (
    topics.CAMERA, topics.COMMAND, topics.SALIENCY, topics.PROBABILITIES, topics.ENTROPY,
    topics.LABEL, topics.SIM_OUTCOME, topics.SIM_TRUTH, topics.POSE, topics.VEHICLE_MODE))
HYBRID_TOPICS = tuple(topics.absolute(name) for name in (
    topics.HYBRID_COMMAND, topics.HYBRID_SOURCE, topics.CONTROLLER_COMMAND))


def add_arguments(parser):
    """Options of ``monet-ros demo``."""
    parser.add_argument('--out', default='out/demo', help='output folder (default: %(default)s)')
    parser.add_argument('--collect-minutes', type=float, default=1.0,
                        help='sim minutes of expert driving to record (default: %(default)s)')
    parser.add_argument('--per-task', type=int, default=3,
                        help='held-out scenarios per task for the offline evaluation')
    parser.add_argument('--stack-scenarios', default=','.join(STACK_SCENARIOS),
                        help='comma-separated held-out scenarios to run through the ROS stack')
    parser.add_argument('--stack-timeout', type=float, default=300.0,
                        help='give up on the stack run after this many seconds')
    parser.add_argument('--skip', default='', help='comma-separated steps to skip: '
                        'collect,evaluate,stack,hybrid')


def _say(text):
    print(f'[demo] {text}', flush=True)


def step_collect(out, minutes):
    """Record a short expert drive; return its summary as a dict."""
    from monet_ros.sim.collect import collect, load_collect_config
    bag = out / 'collect_bag'
    if bag.exists():
        shutil.rmtree(bag)
    cfg = load_collect_config(overrides={'world': 'env1', 'minutes': minutes, 'seed': 0})
    summary = collect(cfg, bag)
    _say(f'collected {summary.frames} frames, {summary.scans} scans, {summary.distance_m:.0f} m '
         f'in {summary.wall_s:.1f} s ({summary.frames_per_wall_s:.0f} frames/s) -> {bag}')
    return {'bag': str(bag), 'frames': summary.frames, 'scans': summary.scans,
            'wall_s': summary.wall_s, 'frames_per_wall_s': summary.frames_per_wall_s,
            'collisions': summary.collisions, 'tasks': summary.tasks}


def step_evaluate(out, model_path, per_task):
    """Offline closed-loop evaluation of the reference model; return the results dict."""
    from monet_ros.sim.evaluate import evaluate, policy_factory_for
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.tasks import TASKS
    from monet_ros.sim.world import load_world

    world = load_world('heldout', 0)
    scenarios = load_scenarios('heldout', world, 0)
    chosen = [s for t in TASKS for s in [s for s in scenarios if s.task == t][:per_task]]
    factory, name = policy_factory_for(str(model_path))
    _say(f'evaluating {name} on {len(chosen)} held-out scenarios (ROS-free, no DDS)')
    results = evaluate(factory, world, chosen, seed=0, policy_name=name)
    print(results.table(), flush=True)
    data = results.to_dict()
    (out / 'offline_evaluation.json').write_text(json.dumps(data, indent=2))
    return data


# Trace files of the nodes on the command path, by the roles of bench/stack.py STACK_HOPS (the
# sim is the camera).
TRACE_ROLES = {'camera': 'sim', 'monet': 'monet', 'serial_bridge': 'serial_bridge'}
# Frames due in the run's last second may still be on their way when the sim ends the run.
TRACE_END_GRACE_S = 1.0


def trace_paths(out, prefix=''):
    """Return {role: trace file} of a demo stack run under ``out``."""
    return {role: out / f'{prefix}trace_{node}.txt' for role, node in TRACE_ROLES.items()}


def stack_hops(paths):
    """Return the demo run's latency hop by hop and its decided share, from the trace files.

    The window opens at the frame of the first command (from then on every frame should be
    decided) and closes TRACE_END_GRACE_S before the last frame due. Returns the figures of
    bench/stack.py ``stack_figures`` plus ``decided`` (commands), ``due``, ``decided_share``
    and ``not_decided`` ({reason: frames}: not rendered by the sim, lost between the sim and
    monet, each monet refusal, and any frame monet received but neither commanded nor
    refused), or None when no frame was commanded.
    """
    from monet_ros.bench.stack import read_trace, stack_figures
    traces = {role: read_trace(path) for role, path in paths.items()}
    camera = traces['camera']
    due = camera.get('due') or camera.get('publish') or {}
    commands = traces['monet'].get('command', {})
    stamps = [s for s in commands if s in due]
    if not stamps or not due:
        return None
    t0 = due[min(stamps, key=lambda s: due[s])]
    t1 = max(due.values()) - int(TRACE_END_GRACE_S * 1e9)
    if t1 <= t0:
        t1 = max(due.values()) + 1
    fig = stack_figures([(traces, t0, t1)])
    frames, refused = fig['frames'], fig['monet_refusals']
    not_decided = {'not rendered by the sim (its renderer was still busy)': fig['not_rendered'],
                   'lost between the sim and monet': frames['published'] - frames['received']}
    not_decided.update({f'monet: {kind}': n for kind, n in refused.items()})
    not_decided['monet: received, no command or refusal'] = (
        frames['received'] - frames['commanded'] - sum(refused.values()))
    fig.update({'due': frames['due'], 'decided': frames['commanded'],
                'decided_share': frames['commanded'] / frames['due'] if frames['due'] else 0.0,
                'not_decided': {k: n for k, n in not_decided.items() if n}})
    return fig


def hop_lines(hops):
    """Return the hop-by-hop report of ``stack_hops`` as lines, as the bench prints hops."""
    if hops is None:
        return ['latency hop by hop: no frame was commanded']
    lines = ['latency hop by hop (trace files; ms p50 / p99, frames after the first decision):']
    for r in hops['rows']:
        if r.get('samples'):
            lines.append(f'  {r["name"]}: {r["p50_ms"]:.2f} / {r["p99_ms"]:.2f} '
                         f'({r["samples"]} frames)')
    why = ', '.join(f'{k} {n}' for k, n in hops['not_decided'].items()) or 'none'
    lines.append(f'decided after the first decision: {hops["decided"]} of {hops["due"]} frames '
                 f'due ({100 * hops["decided_share"]:.1f}%); not decided: {why}')
    return lines


def step_stack(out, refs, scenario_names, timeout_s, *, hybrid=False):
    """Run the ROS stack closed loop on the held-out world and record it; return the bag path.

    With ``hybrid`` the stack is ``up sim --hybrid``'s (the controller and the arbiter start
    before the bridge, which drives /hybrid/command), written under ``hybrid_`` names.
    """
    from monet_ros.bringup import node_specs, NodeSpec, Supervisor

    prefix = 'hybrid_' if hybrid else ''
    port_file = out / f'{prefix}arduino_port'
    bag = out / f'{prefix}stack_bag'
    # up sim's map files of the sim's world, kept beside the run: pose and topology_map read
    # only files (the scenarios place their own boxes, so the map has none of the random ones).
    maps = out / f'{prefix}stack_maps'
    traces = trace_paths(out, prefix)
    for p in (port_file, bag, maps, *traces.values()):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    params = {
        'sim': {'world': 'heldout', 'seed': 0, 'scenarios': 'heldout',
                'scenario_names': scenario_names, 'exit_when_done': True, 'bridge': True,
                'port_file': str(port_file), 'trace_file': str(traces['camera'])},
        'monet': {'model_path': str(refs['monet_ref.onnx']),
                  'trace_file': str(traces['monet'])},
        'interpreter': {'decoder_path': str(refs['decoder.json'])},
        'serial_bridge': {'arm_on_start': True, 'trace_file': str(traces['serial_bridge'])},
    }
    if hybrid:
        # --hybrid sets the bridge itself (bringup.HYBRID_LOCKED): the car is always driven
        # through the bridge, which drives the arbiter's /hybrid/command.
        del params['sim']['bridge']
    specs = {s.name: s for s in node_specs('sim', params=params, map_dir=maps, hybrid=hybrid)}
    recorded = RECORD_TOPICS + (HYBRID_TOPICS if hybrid else ())
    record = NodeSpec(name='record', cmd=[
        sys.executable, '-m', 'monet_ros.nodes.record', '--ros-args',
        '-p', f'output:={bag}', '-p', f'topics:={",".join(recorded)}'])
    sup = Supervisor([specs['sim'], record])
    sup.start()
    # The bridge can only open the virtual Arduino once the sim has created it.
    deadline = time.monotonic() + 60.0
    while not (port_file.is_file() and port_file.read_text().strip()):
        if time.monotonic() > deadline or not all(p.poll() is None for p in sup.procs.values()):
            sup.stop()
            raise RuntimeError(f'the sim did not write {port_file} (see its output above)')
        time.sleep(0.2)
    port = port_file.read_text().strip()
    bridge = specs['serial_bridge']
    bridge.cmd += ['-p', f'port:={port}']
    for name in ('pose', 'topology_map', 'monet', 'interpreter') + (
            ('controller', 'arbiter') if hybrid else ()):
        sup.launch(specs[name])
    sup.launch(bridge)
    status = sup.wait(timeout_s=timeout_s)
    if sup.ended is None or sup.ended[0] != 'sim' or status != 0:
        raise RuntimeError(f'the stack run did not finish its scenarios (status {status}, '
                           f'ended: {sup.ended})')
    return bag


def run(args):
    """Run the demo steps and print the report; return the exit status."""
    from monet_ros import reference
    from monet_ros.hashing import file_sha256
    from monet_ros.interpret.stack_report import write_report

    out = pathlib.Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    skip = {s.strip() for s in args.skip.split(',') if s.strip()}
    t0 = time.monotonic()
    try:
        refs = reference.verify()
    except reference.ReferenceError as exc:
        print(f'monet-ros demo: {exc}', file=sys.stderr)
        return 2
    report = {'reference': {k: file_sha256(v) for k, v in refs.items()}}
    if 'collect' not in skip:
        report['collect'] = step_collect(out, args.collect_minutes)
    if 'evaluate' not in skip:
        report['offline_evaluation'] = step_evaluate(out, refs['monet_ref.onnx'],
                                                     args.per_task)['per_task']
    if 'stack' not in skip:
        try:
            bag = step_stack(out, refs, args.stack_scenarios, args.stack_timeout)
        except RuntimeError as exc:
            print(f'monet-ros demo: {exc}', file=sys.stderr)
            return 1
        stack = write_report(bag, out)
        report['stack'] = {k: stack[k] for k in ('success_per_task', 'command_latency',
                                                 'camera_frames', 'decisions', 'figure')
                           if k in stack}
        report['stack']['hops'] = stack_hops(trace_paths(out))
    if 'hybrid' not in skip:
        try:
            bag = step_stack(out, refs, args.stack_scenarios, args.stack_timeout, hybrid=True)
        except RuntimeError as exc:
            print(f'monet-ros demo: {exc}', file=sys.stderr)
            return 1
        stack = write_report(bag, out / 'hybrid',
                             topics={'command': topics.absolute(topics.HYBRID_COMMAND)},
                             title='The hybrid on the held-out world (ROS stack, shaded: '
                                   'the controller drives)')
        report['hybrid'] = {k: stack[k] for k in ('success_per_task', 'command_latency',
                                                  'camera_frames', 'decisions', 'figure',
                                                  'handovers') if k in stack}
        report['hybrid']['hops'] = stack_hops(trace_paths(out, 'hybrid_'))
    report['wall_s'] = time.monotonic() - t0
    # Where the figures were made (the bench's own record: CPU, ISA, cores, library versions).
    from monet_ros.bench.harness import machine_info, versions
    report['machine'], report['versions'] = machine_info(), versions()
    report['date'] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    (out / 'demo_report.json').write_text(json.dumps(report, indent=2))
    _print_summary(report, out)
    return 0


def _print_summary(report, out):
    lines = ['', '=== monet-ros demo report ===']
    if 'collect' in report:
        c = report['collect']
        lines.append(f'collection: {c["frames"]} frames at {c["frames_per_wall_s"]:.0f} frames/s')
    if 'offline_evaluation' in report:
        lines.append('closed loop, held-out world, ROS-free evaluator (success/total):')
        lines += [f'  {t:>3}: {v["success"]}/{v["total"]}'
                  for t, v in report['offline_evaluation'].items()]
    if 'stack' in report:
        s = report['stack']
        lines.append('closed loop through the ROS stack + serial bridge + virtual Arduino:')
        lines += [f'  {t:>3}: {v["success"]}/{v["total"]}'
                  for t, v in s['success_per_task'].items()]
        lat = s['command_latency']
        if lat.get('count'):
            lines.append(f'command latency camera stamp -> command received: median '
                         f'{lat["median_ms"]:.1f} ms, p95 {lat["p95_ms"]:.1f} ms '
                         f'({lat["count"]} commands)')
        lines.append(f'decisions for {s["decisions"]} of {s["camera_frames"]} camera frames')
        if 'hops' in s:
            lines += hop_lines(s['hops'])
        if 'figure' in s:
            lines.append(f'figure: {s["figure"]}')
    if 'hybrid' in report:
        h = report['hybrid']
        lines.append('closed loop through the hybrid stack (MoNet, controller, arbiter; '
                     'docs/hybrid.md):')
        lines += [f'  {t:>3}: {v["success"]}/{v["total"]}'
                  for t, v in h['success_per_task'].items()]
        hand = h.get('handovers', {})
        lines.append(f'hand-overs: {hand.get("switches", 0)} switches, '
                     f'{hand.get("to_controller", 0)} to the controller')
        if 'hops' in h:
            lines += hop_lines(h['hops'])
        if 'figure' in h:
            lines.append(f'figure: {h["figure"]}')
    lines.append(f'report: {out / "demo_report.json"} ({report["wall_s"]:.0f} s)')
    print('\n'.join(lines), flush=True)

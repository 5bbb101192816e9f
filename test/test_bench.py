"""monet-ros bench: every section measured, ratios beside their baselines, JSON and table."""
import json
import os
import pathlib

import numpy as np
import pytest

from monet_ros import bench, bringup, cli
from monet_ros.nodes.trace import Trace

TINY = ['--repeats', '2', '--frames', '3', '--calibration-frames', '4', '--eval-frames', '2']
TIMING = ('p50_ms', 'p99_ms', 'p50_spread_ms', 'p99_spread_ms', 'mean_ms', 'samples')
# The stack section starts DDS nodes; it has tests of its own below.
IN_PROCESS = [name for name, _ in bench.SECTIONS if name != 'stack']


@pytest.mark.slow
def test_bench_writes_every_section_with_ratios(tmp_path, capsys):
    """A tiny run: machine, versions, threads, each section's rows; model ratios and floors."""
    out = tmp_path / 'bench.json'
    assert cli.main(['bench', *TINY, '--sections', *IN_PROCESS, '--out', str(out)]) == 0
    text = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result['schema'] == bench.SCHEMA and result['threads'] == 1
    assert {'cpu', 'cpu_count', 'usable_cpus', 'isa', 'loadavg_start'} <= set(result['machine'])
    assert {'python', 'torch', 'onnxruntime', 'numpy'} <= set(result['versions'])
    sections = {s['name']: s for s in result['sections']}
    assert list(sections) == IN_PROCESS
    for section in sections.values():
        assert section['rows'] and section['title'] in text
        for r in section['rows']:
            assert set(TIMING) <= set(r), r
            assert 0 < r['p50_ms'] <= r['p99_ms'] and r['samples'] >= 2
            assert r['p50_spread_ms'][0] <= r['p50_ms'] <= r['p50_spread_ms'][1]
    model = {r['key']: r for r in sections['model']['rows']}
    assert set(model) == {'torch_eager', 'onnx_fp32', 'onnx_fp32_io_binding', 'onnx_int8',
                          'preprocess', 'onnx_fp32_paced', 'onnx_int8_paced'}
    # Paced as the node runs it, beside the back-to-back row of the same network.
    assert set(model['onnx_fp32_paced']['ratios']) == {'onnx_fp32'}
    assert set(model['onnx_int8_paced']['ratios']) == {'onnx_int8'}
    assert set(model['onnx_int8']['ratios']) == {'torch_eager', 'onnx_fp32'}
    assert set(model['onnx_fp32']['ratios']) == {'torch_eager'}
    assert set(model['onnx_fp32_io_binding']['ratios']) == {'onnx_fp32'}
    for key in ('torch_eager', 'onnx_fp32', 'onnx_fp32_io_binding', 'onnx_int8'):
        assert model[key]['floor_ms'] > 0 and model[key]['x_floor'] > 0
    # A row's ratio is the per-repeat baseline p50 / p50: within the p50 spreads' bounds.
    r = model['onnx_int8']['ratios']['onnx_fp32']
    lo = model['onnx_fp32']['p50_spread_ms'][0] / model['onnx_int8']['p50_spread_ms'][1]
    hi = model['onnx_fp32']['p50_spread_ms'][1] / model['onnx_int8']['p50_spread_ms'][0]
    assert lo <= r['spread'][0] <= r['median'] <= r['spread'][1] <= hi
    q = sections['model']['int8']
    assert q['quantization']['calibration_frames'] == 4
    assert q['action_error_vs_fp32']['frames'] == 2
    assert q['target_met'] == (q['speedup_vs_onnx_fp32'] >= bench.INT8_TARGET_SPEEDUP)
    assert sections['model']['flops_per_frame'] > sections['model']['conv_flops_per_frame'] > 0
    assert all(v > 0 for v in sections['model']['gemm_rates'].values())
    for name in ('localisation', 'topology_map'):
        assert all(r['budget_ms'] == bench.SCAN_PERIOD_MS for r in sections[name]['rows'])
    assert sections['replay']['rows'][0]['realtime_factor'] > 0
    camera = {r['key']: r for r in sections['camera']['rows']}
    assert set(camera) == {'mono8_640x480', 'mono8_848x480', 'rgb8_1280x720', 'jpeg_1280x720'}
    assert all(set(r['ratios']) == {'mono8_640x480'} for k, r in camera.items()
               if k != 'mono8_640x480')
    assert 'int8 vs fp32 ONNX' in text and f'wrote {out}' in text


def test_a_section_is_one_entry_in_sections(monkeypatch):
    """Another section is a function added to SECTIONS."""
    def other_section(settings):
        runs = bench.interleaved({'a': lambda i: None, 'b': lambda i: sum(range(50))}, settings)
        return {'title': 'stand-in stack section',
                'rows': [bench.row('a', 'a', runs['a']),
                         bench.row('b', 'b', runs['b'], ratios={'a': bench.ratio(runs['a'],
                                                                                 runs['b'])})]}

    monkeypatch.setattr(bench.cli, 'SECTIONS', bench.SECTIONS + (('other', other_section),))
    settings = bench.BenchSettings(repeats=3, frames=4, warmup=1, sections=('other',))
    result = bench.benchmark(settings)
    assert [s['name'] for s in result['sections']] == ['other']
    rows = result['sections'][0]['rows']
    assert rows[0]['samples'] == 12 and len(rows[1]['ratios']['a']['spread']) == 2
    assert 'stand-in stack section' in bench.format_table(result)


def test_interleaved_rotates_and_counts_calls_across_repeats():
    """Every function sees one continuous call index; the order rotates call by call."""
    seen = {'x': [], 'y': []}
    order = []

    def record(name):
        def fn(i):
            seen[name].append(i)
            order.append(name)
        return fn

    runs = bench.interleaved({'x': record('x'), 'y': record('y')},
                             bench.BenchSettings(repeats=2, frames=3, warmup=1, block=1))
    assert seen['x'] == seen['y'] == [0, 1, 2, 3, 4, 5, 6]
    assert order[2:6] == ['x', 'y', 'y', 'x']  # after the warm-up calls: rotated each call
    assert [len(r) for r in runs['x']] == [3, 3] and np.all(np.concatenate(runs['x']) >= 0)
    seen, order = {'x': [], 'y': []}, []
    bench.interleaved({'x': record('x'), 'y': record('y')},
                      bench.BenchSettings(repeats=1, frames=5, warmup=0, block=2))
    assert seen['x'] == seen['y'] == [0, 1, 2, 3, 4]  # blocks of 2, the last one shorter
    assert order == ['x', 'x', 'y', 'y', 'y', 'y', 'x', 'x', 'x', 'y']


def test_bad_settings_are_one_line(capsys):
    """Unknown sections and non-positive counts stop before anything runs."""
    assert cli.main(['bench', '--sections', 'warp', '--out', '/nonexistent/x.json']) == 2
    assert 'unknown section' in capsys.readouterr().err
    assert cli.main(['bench', '--repeats', '0']) == 2
    assert '--repeats must be >= 1' in capsys.readouterr().err
    assert cli.main(['bench', '--stack-variants', 'warp']) == 2
    assert 'unknown stack variant' in capsys.readouterr().err
    assert cli.main(['bench', '--stack-duration', '0']) == 2
    assert '--stack-duration must be > 0' in capsys.readouterr().err
    with pytest.raises(ValueError, match='frames'):
        bench.BenchSettings(frames=0)
    assert cli.main(['bench', '--stack-domain-id', '102']) == 2
    assert '--stack-domain-id must be 0 to 101' in capsys.readouterr().err


def test_the_stack_runs_on_the_domain_asked_for_else_a_random_other_one(monkeypatch):
    """--stack-domain-id reaches the nodes' environment; without it, never the caller's own."""
    from monet_ros.bench import cli as bench_cli
    from monet_ros.bench import stack
    seen = []

    def benchmark(settings, log=None):
        seen.append(settings)
        raise ValueError('stopped before running')
    monkeypatch.setattr(bench_cli, 'benchmark', benchmark)
    assert cli.main(['bench', '--sections', 'stack', '--stack-domain-id', '42']) == 2
    assert seen[0].stack_domain_id == 42
    variant = stack.STACK_VARIANTS[0]
    config = bringup.config_dir()
    assert stack.stack_environment(variant, config, seen[0].stack_domain_id)[
        'ROS_DOMAIN_ID'] == '42'
    monkeypatch.setenv('ROS_DOMAIN_ID', '50')
    picked = {stack.stack_environment(variant, config)['ROS_DOMAIN_ID'] for _ in range(300)}
    assert '50' not in picked and picked <= {str(d) for d in range(10, 100)} and len(picked) > 20


# ----- the stack section -----------------------------------------------------------------------
def _traces(frames):
    """Synthetic traces: {stamp: {(node, event): t_ns}} -> {node: {event: {stamp: t_ns}}}."""
    out = {}
    for stamp, events in frames.items():
        for (node, event), t in events.items():
            out.setdefault(node, {}).setdefault(event, {})[stamp] = t
    return out


def _frame(t, *, published=True, received=True, commanded=True, bridged=True, written=True,
           refusal=None):
    """A frame due at ``t`` ms, each stage 1 ms after the one before (ns)."""
    ms = 1_000_000
    events = {('camera', 'due'): t * ms}
    for k, (flag, key) in enumerate(((published, ('camera', 'publish')),
                                     (received, ('monet', 'receive')),
                                     (commanded, ('monet', 'command')),
                                     (bridged, ('serial_bridge', 'receive')),
                                     (written, ('serial_bridge', 'write'))), 1):
        if not flag:
            break
        events[key] = (t + k) * ms
    if refusal is not None:
        events[('monet', refusal)] = (t + 2) * ms
    return events


def test_stack_figures_count_every_stage_and_time_every_hop():
    """Counts per stage, what each stage lost, monet's refusals, foreign stamps; hop times."""
    frames = {k: _frame(100 * k) for k in range(1, 9)}            # 8 frames make it
    frames[20] = _frame(2000, published=False)                    # the sim rendered it late
    frames[21] = _frame(2100, commanded=False, refusal='superseded')
    frames[22] = _frame(2200, commanded=False, refusal='no_map')
    frames[23] = _frame(2300, written=False)                      # superseded at the bridge
    frames[30] = _frame(9000)                                     # due after the window
    traces = _traces(frames)
    traces['monet']['receive'][999] = 1                           # a stamp the sim never made
    ms = 1_000_000
    fig = bench.stack_figures([(traces, 0, 3000 * ms)], window_s=1.0)
    assert fig['frames'] == {'due': 12, 'published': 11, 'received': 11, 'commanded': 9,
                             'bridge_received': 9, 'written': 8}
    assert fig['lost'] == {'published': 1, 'received': 0, 'commanded': 2, 'bridge_received': 0,
                           'written': 1}
    assert fig['dropped'] == 3 and fig['not_rendered'] == 1
    assert fig['monet_refusals'] == {'superseded': 1, 'no_map': 1, 'stale': 0, 'rejected': 0,
                                     'invalid': 0}
    assert fig['foreign'] == 1 and fig['windows'] == 3
    hops = {r['key']: r for r in fig['rows']}
    assert [r['key'] for r in fig['rows']] == [key for key, *_ in bench.STACK_HOPS]
    for key, ms_each in (('render', 1.0), ('camera_to_monet', 1.0), ('monet_to_command', 1.0),
                         ('command_to_serial', 2.0), ('end_to_end', 4.0)):
        assert hops[key]['p50_ms'] == pytest.approx(ms_each), key
        assert hops[key]['p99_ms'] == pytest.approx(ms_each), key
    assert hops['end_to_end']['samples'] == 8 and hops['end_to_end']['windows'] == 1
    assert hops['render']['samples'] == 11
    empty = bench.stack_figures([({}, 0, 10 * ms)])
    assert empty['frames']['due'] == 0 and all(r['samples'] == 0 for r in empty['rows'])
    # Two segments pool their frames; each keeps its own p50 (the per-repeat ratios).
    slower = _traces({k: _frame(100 * k) for k in range(1, 5)})
    slower['serial_bridge']['write'] = {s: t + 6 * ms
                                        for s, t in slower['serial_bridge']['write'].items()}
    two = bench.stack_figures([(traces, 0, 3000 * ms), (slower, 0, 1000 * ms)], window_s=1.0)
    e2e = {r['key']: r for r in two['rows']}['end_to_end']
    assert two['frames']['written'] == 12 and two['segments'] == 2 and two['windows'] == 4
    assert e2e['segment_p50_ms'] == pytest.approx([4.0, 10.0])
    assert e2e['p50_spread_ms'] == pytest.approx([4.0, 10.0])
    # The camera node has no 'due': a frame counts from its publication.
    node = _traces({1: _frame(100)})
    node['camera'].pop('due')
    fig = bench.stack_figures([(node, 0, 1000 * ms)])
    assert fig['frames']['due'] == fig['frames']['written'] == 1 and fig['not_rendered'] == 0
    hops = {r['key']: r for r in fig['rows']}
    assert hops['render']['samples'] == 0 and hops['end_to_end']['samples'] == 1


def test_trace_files_written_by_nodes_read_back(tmp_path):
    """nodes/trace.py writes what bench.read_trace reads: the first time of each stamp."""
    path = tmp_path / 'x.trace'
    trace = Trace.open(str(path), 'test')
    trace.event('write', 5, 200)
    trace.event('write', 5, 100)
    trace.event('receive', 6, 50)
    trace.close()
    trace.event('write', 7, 1)                                    # after close: ignored
    assert bench.read_trace(path) == {'write': {5: 100}, 'receive': {6: 50}}
    assert Trace.open('', 'test') is None
    assert bench.read_trace(tmp_path / 'absent') == {}
    path.write_text('write 5 100\nnonsense\nreceive 6 50\n')
    with pytest.raises(ValueError, match='x.trace:2'):
        bench.read_trace(path)
    path.write_text('write 5 100\nreceive 6')                    # cut by a kill: ignored
    assert bench.read_trace(path) == {'write': {5: 100}}


def _processes_naming(text):
    found = []
    for pid in os.listdir('/proc'):
        try:
            cmdline = pathlib.Path(f'/proc/{pid}/cmdline').read_bytes().decode(errors='ignore')
        except (OSError, ValueError):
            continue
        if text in cmdline:
            found.append(pid)
    return found


@pytest.fixture
def own_domain():
    """The bench's stack on this test process's own ROS domain (conftest: one per xdist worker).

    Left to itself the bench picks a random domain 10..99 other than its caller's (it must not
    join a stack the caller runs): under parallel workers that is at times another worker's,
    whose nodes and probes then trade messages with the bench's stack. Nothing else of this
    worker runs meanwhile, so its own domain is free (``BenchSettings.stack_domain_id``).
    """
    return int(os.environ['ROS_DOMAIN_ID'])


def test_stack_runs_the_real_nodes_and_counts_what_flowed(tmp_path, own_domain):
    """A few seconds of the shipped stack: frames flowed to the port, counts add up, CPU read.

    No timing is asserted (the machine is shared); every node process is gone afterwards.
    """
    settings = bench.BenchSettings(repeats=1, frames=20, warmup=2, stack_duration=3.0,
                                   stack_settle_s=1.0, stack_variants=('shipped',),
                                   stack_domain_id=own_domain)
    variant = {v.key: v for v in bench.STACK_VARIANTS}['shipped']
    run = bench.run_stack(variant, settings, tmp_path)
    assert _processes_naming(str(tmp_path)) == []
    fig = bench.variant_figures(variant, [run])
    f = fig['frames']
    stages = [key for key, _, _ in bench.STACK_STAGES]
    assert f['written'] > 0, fig
    assert all(f[a] >= f[b] for a, b in zip(stages, stages[1:])), f
    assert sum(fig['lost'].values()) == f['due'] - f['written']
    assert fig['dropped'] + fig['not_rendered'] == f['due'] - f['written']
    assert fig['foreign'] == 0
    hops = {r['key']: r for r in fig['rows']}
    assert hops['end_to_end']['samples'] == f['written']
    assert 0 < hops['end_to_end']['p50_ms'] <= hops['end_to_end']['p99_ms']
    assert set(fig['cpu_cores']) == {'sim', 'camera', 'topology_map', 'monet', 'serial_bridge'}
    assert all(c is not None and c > 0 for c in fig['cpu_cores'].values()), fig['cpu_cores']
    json.dumps(fig)
    result = {'machine': bench.machine_info(), 'versions': bench.versions(), 'threads': 1,
              'settings': {'repeats': 1, 'frames': 20, 'block': 10}, 'wall_s': 1.0,
              'date': 'now', 'sections': [{
                  'name': 'stack', 'title': 'stack', 'rows': fig['rows'], 'variants':
                  {'shipped': dict(fig, target={'latency_met': False, 'no_drop_met': False})},
                  'model_p50_ms': 3.0, 'target': {'p99_ms_max': 8.0, 'rule': 'rule'}}]}
    text = bench.format_table(result)
    assert 'camera publish -> serial write' in text and 'dropped by the stack' in text


@pytest.mark.slow
def test_a_node_that_cannot_start_stops_the_run_and_leaves_nothing(tmp_path, own_domain):
    """A camera rate the sim refuses: one error naming the node; no process is left behind."""
    settings = bench.BenchSettings(stack_camera='sim', stack_rate_hz=7.0,
                                   stack_start_timeout_s=60.0, stack_domain_id=own_domain)
    variant = bench.STACK_VARIANTS[0]
    with pytest.raises(RuntimeError, match='node sim exited with status 1'):
        bench.run_stack(variant, settings, tmp_path)
    assert _processes_naming(str(tmp_path)) == []

"""monet-ros bench: every section measured, ratios beside their baselines, JSON and table."""
import json

import numpy as np
import pytest

from monet_ros import bench, cli

TINY = ['--repeats', '2', '--frames', '3', '--calibration-frames', '4', '--eval-frames', '2']
TIMING = ('p50_ms', 'p99_ms', 'p50_spread_ms', 'p99_spread_ms', 'mean_ms', 'samples')


def test_bench_writes_every_section_with_ratios(tmp_path, capsys):
    """A tiny run: machine, versions, threads, each section's rows; model ratios and floors."""
    out = tmp_path / 'bench.json'
    assert cli.main(['bench', *TINY, '--out', str(out)]) == 0
    text = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result['schema'] == bench.SCHEMA and result['threads'] == 1
    assert {'cpu', 'cpu_count', 'usable_cpus', 'isa', 'loadavg_start'} <= set(result['machine'])
    assert {'python', 'torch', 'onnxruntime', 'numpy'} <= set(result['versions'])
    sections = {s['name']: s for s in result['sections']}
    assert list(sections) == [name for name, _ in bench.SECTIONS]
    for section in sections.values():
        assert section['rows'] and section['title'] in text
        for r in section['rows']:
            assert set(TIMING) <= set(r), r
            assert 0 < r['p50_ms'] <= r['p99_ms'] and r['samples'] >= 2
            assert r['p50_spread_ms'][0] <= r['p50_ms'] <= r['p50_spread_ms'][1]
    model = {r['key']: r for r in sections['model']['rows']}
    assert set(model) == {'torch_eager', 'onnx_fp32', 'onnx_int8', 'preprocess'}
    assert set(model['onnx_int8']['ratios']) == {'torch_eager', 'onnx_fp32'}
    assert set(model['onnx_fp32']['ratios']) == {'torch_eager'}
    for key in ('torch_eager', 'onnx_fp32', 'onnx_int8'):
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
    assert 'int8 vs fp32 ONNX' in text and f'wrote {out}' in text


def test_a_section_is_one_entry_in_sections(monkeypatch):
    """Another section (the stack over DDS, later) is a function added to SECTIONS."""
    def stack_section(settings):
        runs = bench.interleaved({'a': lambda i: None, 'b': lambda i: sum(range(50))}, settings)
        return {'title': 'stand-in stack section',
                'rows': [bench.row('a', 'a', runs['a']),
                         bench.row('b', 'b', runs['b'], ratios={'a': bench.ratio(runs['a'],
                                                                                 runs['b'])})]}

    monkeypatch.setattr(bench, 'SECTIONS', bench.SECTIONS + (('stack', stack_section),))
    settings = bench.BenchSettings(repeats=3, frames=4, warmup=1, sections=('stack',))
    result = bench.benchmark(settings)
    assert [s['name'] for s in result['sections']] == ['stack']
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
    with pytest.raises(ValueError, match='frames'):
        bench.BenchSettings(frames=0)

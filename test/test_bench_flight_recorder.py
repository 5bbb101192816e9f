"""The stack bench's flight recorder A/B: the same stack with the recorder on and off, paired.

Issue 25 (docs/performance.md, docs/flight_recorder.md): ``--flight-recorder-ab`` runs the
``shipped`` stack and ``flight_recorder`` (the same with the recorder) side by side, and the
section pairs each 'on' run with its 'off' run. These tests check the plumbing without starting
a node: the plans, the pairing of the figures, the recorder's own figures and the option.
"""
import numpy as np
import pytest

from monet_ros import bench, topics
from monet_ros.bags import messages as m
from monet_ros.bags.flight_recorder import FlightRecorder, FlightRecorderConfig
from monet_ros.bench import cli as bench_cli
from monet_ros.bench import stack

S = 1_000_000_000
VARIANTS = {v.key: v for v in stack.STACK_VARIANTS}


def _plans(tmp_path, key):
    settings = bench.BenchSettings(stack_camera='sim')     # no frames to render
    folder = tmp_path / key
    plans, traces, names = stack.plan_stack(VARIANTS[key], settings, folder)
    # The run's own folder is the one difference the two sides may have on a command line.
    return {p.name: [w.replace(str(folder), 'RUN') for w in p.command()] for p in plans}, names


def test_the_on_side_adds_the_recorder_with_its_folder_and_changes_nothing_else(tmp_path):
    off, off_names = _plans(tmp_path, 'shipped')
    on, on_names = _plans(tmp_path, 'flight_recorder')
    assert stack.FLIGHT_RECORDER_NODE not in off_names
    assert on_names == off_names + (stack.FLIGHT_RECORDER_NODE,)
    recorder = on.pop(stack.FLIGHT_RECORDER_NODE)
    assert recorder[:3] == [recorder[0], '-m', 'monet_ros.nodes.flight_recorder']
    assert f'output_dir:=RUN/{stack.SNAPSHOT_FOLDER}' in recorder
    assert on == off, 'the recorder must be the only difference between the two sides'


def test_each_recorder_variant_has_its_off_side_and_the_option_names_them():
    assert stack.recorder_off(VARIANTS['flight_recorder']).key == 'shipped'
    assert stack.recorder_off(VARIANTS['shipped']) is None
    assert all(stack.recorder_off(v) is not None for v in stack.STACK_VARIANTS
               if v.flight_recorder)
    off, on = (VARIANTS[k] for k in stack.FLIGHT_RECORDER_AB)
    assert not off.flight_recorder and on.flight_recorder and stack.recorder_off(on) == off


def _figures(variant, form, hop_ms, *, lost=0, frames=60):
    """The figures of one run whose frames take ``hop_ms`` per hop (camera, monet, bridge)."""
    t0 = 10 * S
    events = {'camera': {'publish': {}}, 'monet': {e: {} for e in
                                                   ('receive', 'take', 'inferred', 'command')},
              'serial_bridge': {'receive': {}, 'write': {}}}
    for k in range(frames):
        stamp = t = t0 + k * S // 30
        events['camera']['publish'][stamp] = t
        steps = [('monet', 'receive', hop_ms[0]), ('monet', 'take', 0.1),
                 ('monet', 'inferred', hop_ms[1] - 0.2), ('monet', 'command', 0.1),
                 ('serial_bridge', 'receive', hop_ms[2] / 2),
                 ('serial_bridge', 'write', hop_ms[2] / 2)]
        for role, event, ms in steps:
            if k < lost and role == 'serial_bridge':
                break
            t += int(ms * 1e6)
            events[role][event][stamp] = t
    run = {'traces': events, 't0_ns': t0, 't1_ns': t0 + 2 * S, 'wall_s': 2.0,
           'cpu_s': {'monet': 0.5, 'flight_recorder': 0.2} if variant.flight_recorder
           else {'monet': 0.5},
           'busy': [3, 4], 'loadavg': [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]], 'domain_id': 42,
           'nodes': ['monet'] + (['flight_recorder'] if variant.flight_recorder else []),
           'probes': True}
    if variant.flight_recorder:
        run['flight_recorder'] = {'diagnostics': {'buffered_bytes': 2**20, 'snapshots': 1},
                                  'snapshot_calls': [], 'snapshots': [],
                                  'manual_written_in_window': True}
    figures = stack.variant_figures(variant, [run], config=stack.bringup.config_dir())
    figures.update(variant=variant.key, form=form)
    return figures


def test_each_on_run_is_paired_with_the_off_run_of_its_own_form():
    forms = ('mono8_640x480', 'mono8_848x480')
    results = {}
    for k, form in enumerate(forms):
        results[stack.run_key('shipped', form)] = _figures(VARIANTS['shipped'], form,
                                                           (1.0, 8.0 + k, 2.0))
        results[stack.run_key('flight_recorder', form)] = _figures(
            VARIANTS['flight_recorder'], form, (1.5, 10.0 + k, 2.0), lost=2 + k)
    results['baseline'] = _figures(VARIANTS['baseline'], forms[0], (1.0, 20.0, 10.0))
    pairs = stack.flight_recorder_pairs(results)
    assert [(p['off'], p['on']) for p in pairs] == [
        ('shipped', 'flight_recorder'),
        ('shipped.mono8_848x480', 'flight_recorder.mono8_848x480')]
    for k, pair in enumerate(pairs):
        e2e = pair['hops']['end_to_end']
        assert e2e['off'][0] == pytest.approx(11.0 + k, abs=0.01)
        assert e2e['on'][0] == pytest.approx(13.5 + k, abs=0.01)
        assert e2e['diff_ms'] == pytest.approx([2.5, 2.5], abs=0.01)
        assert pair['hops']['monet_to_command']['diff_ms'][0] == pytest.approx(2.0, abs=0.01)
        assert pair['dropped'] == {'off': 0, 'on': 2 + k}
        assert pair['recorder_cpu_cores'] == pytest.approx(0.1)
        assert pair['stack_cpu_cores'] == {'off': pytest.approx(0.25), 'on': pytest.approx(0.25)}
        assert pair['recorder'][0]['diagnostics']['buffered_bytes'] == 2**20
        line = stack.pair_line(pair)
        assert f'{pair["off"]} -> {pair["on"]}' in line and '(+2.50)' in line
        assert f'dropped 0 -> {2 + k}' in line and 'buffered ? msgs / 1.0 MiB' in line
    del results['shipped']
    assert [p['on'] for p in stack.flight_recorder_pairs(results)] == [
        'flight_recorder.mono8_848x480']


def _snapshot(folder):
    """Write one real manual snapshot into ``folder`` with the recorder's core (no ROS)."""
    config = FlightRecorderConfig(output_dir=str(folder), before_s=0.5, after_s=0.2, fsync=False)
    rec = FlightRecorder(config)
    t = 1_700_000_000 * S
    for k in range(12):
        t += S // 10
        rec.on_message(topics.CAMERA, 'sensor_msgs/msg/Image', m.serialize(m.numpy_to_image(
            np.zeros((8, 8), np.uint8), stamp_ns=t, frame_id='camera')), t)
        if k == 5:
            rec.trigger('manual', t, 'by hand')
    assert rec.close(t + 10 * S, timeout=30.0)


def test_the_recorder_figures_say_whether_the_manual_snapshot_was_written_in_the_window(
        tmp_path):
    assert stack.recorder_figures(tmp_path / 'none', {}, [], {}, 20.0)['snapshots'] == []
    _snapshot(tmp_path)
    names = stack._finished_snapshots(tmp_path)
    assert len(names) == 1
    name, = names
    inside = stack.recorder_figures(tmp_path, {'snapshots': 1}, [], {name: 12.0}, 20.0)
    snap, = inside['snapshots']
    assert snap['triggers'] == ['manual'] and snap['messages'] > 0 and snap['bytes'] > 0
    assert snap['written_in_window'] and inside['manual_written_in_window']
    for seen in ({name: 21.0}, {}):        # seen after the window, or only after the run
        late = stack.recorder_figures(tmp_path, {}, [], seen, 20.0)
        assert not late['manual_written_in_window']


def _settings_of(argv, monkeypatch):
    seen = []

    def benchmark(settings, log=None):
        seen.append(settings)
        raise ValueError('stopped before running')
    monkeypatch.setattr(bench_cli, 'benchmark', benchmark)
    from monet_ros import cli
    assert cli.main(['bench', *argv]) == 2
    return seen


def test_the_option_runs_the_stack_off_and_on_and_refuses_other_variants(monkeypatch, capsys):
    settings, = _settings_of(['--flight-recorder-ab'], monkeypatch)
    assert settings.sections == ('stack',)
    assert settings.stack_variants == stack.FLIGHT_RECORDER_AB == ('shipped', 'flight_recorder')
    settings, = _settings_of(['--flight-recorder-ab', '--sections', 'model', 'stack'],
                             monkeypatch)
    assert settings.sections == ('model', 'stack')
    capsys.readouterr()
    assert _settings_of(['--flight-recorder-ab', '--stack-variants', 'baseline'],
                        monkeypatch) == []
    assert 'leave out --stack-variants' in capsys.readouterr().err
    assert _settings_of(['--flight-recorder-ab', '--sections', 'model'], monkeypatch) == []


@pytest.mark.slow
def test_an_on_run_asks_its_snapshot_and_reads_the_recorder(tmp_path, monkeypatch):
    """A short real 'on' run: the snapshot call answered, the recorder's status read, on disk.

    No timing is asserted (the machine is shared), nor whether the write ended inside the window.
    """
    import os
    # On this worker's own domain: a random one may be another worker's (test_bench.py)
    settings = bench.BenchSettings(stack_duration=6.0, stack_settle_s=1.0,
                                   stack_domain_id=int(os.environ['ROS_DOMAIN_ID']))
    run = stack.run_stack(VARIANTS['flight_recorder'], settings, tmp_path)
    assert run['probes'] and stack.FLIGHT_RECORDER_NODE in run['nodes']
    assert run['cpu_s'][stack.FLIGHT_RECORDER_NODE] is not None
    figures = run['flight_recorder']
    call, = [c for c in figures['snapshot_calls'] if c['asked'] == 'call']
    assert call['success'] and 0 < call['at_s'] < settings.stack_duration, call
    assert figures['diagnostics']['triggers_manual'] == 1, figures['diagnostics']
    assert figures['diagnostics']['buffered_messages'] > 0
    assert any('manual' in s['triggers'] and not s['problem'] for s in figures['snapshots'])

"""The hybrid study's two trouble labels: deviation from the route and from the expert's path."""
import copy
import json
from types import SimpleNamespace

import numpy as np
import pytest

from monet_ros.study.hybrid import (add_expert_deviation, HybridStudyConfig, LABELS,
                                    polyline_distance, report_lines, roc_figure,
                                    run_hybrid_study, trouble_labels, warning_analysis)

CFG = {'classes': ['ST', 'LT', 'RT', 'CA'], 'horizon_s': 1.0, 'deviation_limit_m': 0.3,
       'entropy_rise': 0.25, 'steering_rise': 0.25, 'baseline_s': 1.0}


def test_distance_to_a_straight_path_is_to_the_nearest_point_on_it_not_the_nearest_vertex():
    path = [(0.0, 0.0), (10.0, 0.0)]
    d = polyline_distance([(5.0, 2.0), (5.0, 0.0), (-3.0, 4.0), (13.0, -4.0)], path)
    # (5, 2) is 2 m from the segment but sqrt(29) m from either vertex; the last two lie
    # beyond the start and the end, 5 m from the end points.
    assert d == pytest.approx([2.0, 0.0, 5.0, 5.0])


def test_distance_to_an_l_shaped_path_takes_the_nearer_leg_and_the_corner():
    path = np.array([(0.0, 0.0), (4.0, 0.0), (4.0, 4.0)])
    points = [(2.0, 1.0),    # beside the first leg
              (5.0, 2.0),    # beside the second leg
              (2.0, 2.0),    # 2 m from both legs
              (5.0, -1.0),   # outside the corner: nearest is the corner vertex
              (4.0, 6.0),    # beyond the end
              (-1.0, 0.0)]   # beyond the start
    assert polyline_distance(points, path) == pytest.approx(
        [1.0, 1.0, 2.0, np.sqrt(2.0), 2.0, 1.0])
    # A car standing still repeats a vertex: a zero-length segment changes nothing.
    doubled = np.array([(0.0, 0.0), (4.0, 0.0), (4.0, 0.0), (4.0, 4.0)])
    assert polyline_distance(points, doubled) == pytest.approx(polyline_distance(points, path))
    assert polyline_distance([(3.0, 4.0)], [(0.0, 0.0)]) == pytest.approx([5.0])
    with pytest.raises(ValueError):
        polyline_distance([(0.0, 0.0)], np.zeros((0, 2)))


# ---- a deliberate wide pass around a box, by hand --------------------------------------------
# The route runs along y = 0; a box blocks it at x = 5. The expert passes it 0.45 m to the left
# (x 3..7); at 1 m/s, 15 frames a second.
T = np.arange(0.0, 10.0, 1.0 / 15.0)
X = T.copy()
# The frames whose next second, (t, t + 1 s], holds the run's end (its collision, if any).
LAST_SECOND = (T[-1] - T > 0) & (T[-1] - T <= 1.0 + 1e-9)


def _bump(x, height=0.45):
    return height * np.clip(np.minimum(x - 2.0, 8.0 - x), 0.0, 1.0)


def _run(name, y, *, entropy, outcome='success', p_ca=None):
    trace = [{'time_s': float(t), 'entropy': float(e), 'steering': 0.0,
              'probabilities': [0.1, 0.1, 0.1, float(p)], 'x': float(x), 'y': float(yy),
              'deviation_m': abs(float(yy))}            # from the route along y = 0
             for t, x, yy, e, p in zip(T, X, y, entropy,
                                       p_ca if p_ca is not None else np.zeros(len(T)))]
    result = SimpleNamespace(name=name, task='CA', outcome=outcome, time_s=float(T[-1]))
    return result, trace


def test_a_wide_pass_the_expert_makes_too_is_trouble_for_the_route_not_the_expert_path():
    expert_path = np.stack([X, _bump(X)], axis=1)
    # MoNet makes the same pass, 5 cm wider: 0.5 m from the route, 0.05 m from the expert.
    result, trace = _run('ca_wide', _bump(X, 0.5), entropy=np.zeros(len(T)))
    add_expert_deviation([(result, trace)], {'ca_wide': expert_path})
    route_dev = [row['deviation_m'] for row in trace]
    expert_dev = [row['deviation_from_expert_m'] for row in trace]
    assert max(route_dev) == pytest.approx(0.5)
    assert max(expert_dev) < 0.06
    by_route = trouble_labels(T, route_dev, horizon_s=1.0, limit_m=0.3)
    by_expert = trouble_labels(T, expert_dev, horizon_s=1.0, limit_m=0.3)
    assert by_route.any() and not by_expert.any()
    # A pass the expert does not make (it drives straight) is trouble under both labels.
    add_expert_deviation([(result, trace)], {'ca_wide': np.stack([X, 0 * X], axis=1)})
    assert trouble_labels(T, [row['deviation_from_expert_m'] for row in trace],
                          horizon_s=1.0, limit_m=0.3).any()


def _two_runs():
    """A wide pass the expert makes too, and a drive on the expert's line into a collision."""
    paths = {'ca_wide': np.stack([X, _bump(X)], axis=1),
             'ca_crash': np.stack([X, 0 * X], axis=1)}
    # The entropy is high during the wide pass; P(CA) rises only before the crash.
    wide = _run('ca_wide', _bump(X, 0.5), entropy=np.where((X > 3) & (X < 7), 1.0, 0.2))
    crash = _run('ca_crash', np.zeros(len(T)), entropy=np.full(len(T), 0.5),
                 outcome='collision', p_ca=np.where(LAST_SECOND, 0.8, 0.1))
    runs = [wide, crash]
    add_expert_deviation(runs, paths)
    return runs


def test_the_warning_analysis_reports_both_labels_and_keeps_the_old_keys():
    out, arrays = warning_analysis(_two_runs(), CFG)
    assert set(out['labels']) == set(LABELS) == set(arrays)
    route, expert = out['labels']['route'], out['labels']['expert_path']
    # The old top-level keys are the route label's.
    for key in ('frames', 'positive_frames', 'auroc_entropy', 'auroc_p_ca'):
        assert out[key] == route[key]
    assert route['frames'] == expert['frames'] == 2 * len(T)
    # Only the collision is trouble for the expert path; the wide pass adds to the route's.
    crash_positives = int(LAST_SECOND.sum())
    assert expert['positive_frames'] == crash_positives
    assert route['positive_frames'] > crash_positives
    # The entropy, high in the wide pass, scores the route label; P(CA) the crash.
    assert route['auroc_entropy'] > expert['auroc_entropy']
    assert expert['auroc_p_ca'] == pytest.approx(1.0)
    worst = {row['scenario']: row for row in out['max_deviation_m']}
    assert worst['ca_wide']['route'] == pytest.approx(0.5)
    assert worst['ca_wide']['expert_path'] < 0.06
    json.dumps(out)


def test_a_run_without_an_expert_path_is_left_out_of_that_label_only():
    runs = _two_runs()
    for row in runs[1][1]:
        del row['deviation_from_expert_m']
    out, _ = warning_analysis(runs, CFG)
    assert out['labels']['route']['runs'] == 2 and out['labels']['expert_path']['runs'] == 1
    assert out['labels']['expert_path']['frames'] == len(T)
    assert out['labels']['expert_path']['auroc_entropy'] is None    # no trouble left at all
    assert out['max_deviation_m'][1]['expert_path'] is None


def _result(warning):
    per_task = {t: {'success': 1, 'total': 1, 'rate': 1.0}
                for t in ('ST', 'SI', 'LT', 'RT', 'CA', 'all')}
    drivers = ('monet', 'controller', 'hybrid')
    return {'world': 'heldout', 'per_task': {n: per_task for n in drivers},
            'outcomes': {n: {'success': 1} for n in drivers},
            'switches': {'total': 0, 'per_reason': {}, 'per_task': {}, 'controller_share': 0.0},
            'expert': {'per_task': per_task, 'outcomes': {'success': 1}, 'scenarios': []},
            'warning': warning}


def test_the_report_has_one_row_per_label_and_renders_an_old_result_file():
    out, _ = warning_analysis(_two_runs(), CFG)
    text = '\n'.join(report_lines(_result(out)))
    route, expert = out['labels']['route'], out['labels']['expert_path']
    assert (f'| route | the route | {route["frames"]} | {route["positive_frames"]} | '
            f'{route["auroc_entropy"]:.3f} | {route["auroc_p_ca"]:.3f} |') in text
    assert (f"| expert_path | the expert's own path | {expert['frames']} | "
            f"{expert['positive_frames']} | {expert['auroc_entropy']:.3f} | "
            f"{expert['auroc_p_ca']:.3f} |") in text
    assert "The expert's paths" in text and 'AUROC of the entropy' in text
    # A result written before the labels: the route row from the old keys, the other not
    # measured.
    old = _result(copy.deepcopy(out))
    del old['expert']
    for key in ('labels', 'max_deviation_m', 'horizon_s', 'deviation_limit_m'):
        del old['warning'][key]
    text = '\n'.join(report_lines(old))
    assert f'| route | the route | {route["frames"]} |' in text
    assert ("| expert_path | the expert's own path | not measured in this result file"
            in text)


def test_the_roc_figure_draws_a_panel_per_label(tmp_path):
    _, arrays = warning_analysis(_two_runs(), CFG)
    roc_figure(tmp_path / 'roc.png', arrays)
    assert (tmp_path / 'roc.png').stat().st_size > 1000
    # A label without both classes still draws (its panel says not measured).
    arrays['expert_path'] = (arrays['expert_path'][0], arrays['expert_path'][1],
                             np.zeros(len(arrays['expert_path'][2]), dtype=bool))
    roc_figure(tmp_path / 'roc2.png', arrays)
    assert (tmp_path / 'roc2.png').stat().st_size > 1000


def test_one_scenario_end_to_end_carries_the_expert_and_both_labels(tmp_path):
    out = tmp_path / 'hybrid'
    result = run_hybrid_study(HybridStudyConfig(names=('ca_east_wide',), out=str(out)))
    saved = json.loads((out / 'result.json').read_text())
    assert saved == json.loads(json.dumps(result))
    assert saved['expert']['per_task']['all']['total'] == 1
    assert saved['expert']['scenarios'][0]['path_points'] > 10
    w = saved['warning']
    assert set(w['labels']) == set(LABELS)
    for name in LABELS:
        row = w['labels'][name]
        assert row['runs'] == 1 and row['frames'] == w['frames'] > 0
        assert 0 <= row['positive_frames'] <= row['frames']
    assert w['max_deviation_m'][0]['expert_path'] is not None
    assert json.loads((out / 'config.json').read_text())['labels'] == list(LABELS)
    text = '\n'.join(report_lines(saved))
    assert '| route | the route |' in text and "| expert_path | the expert's own path |" in text

"""monet-ros study hybrid: trouble labels, AUROC and rise times, and one scenario end to end."""
import json

import numpy as np
import pytest

from monet_ros import cli
from monet_ros.study.hybrid import (auroc, HybridStudyConfig, report_lines, rise_time,
                                    run_hybrid_study, trouble_labels)
from monet_ros.study.report import build_report


def test_a_step_is_trouble_when_a_deviation_or_the_collision_comes_within_the_horizon():
    t = np.arange(0.0, 5.0, 0.5)                    # 0.0 .. 4.5
    dev = np.zeros_like(t)
    dev[6] = 0.4                                    # off the lane at 3.0 s
    y = trouble_labels(t, dev, horizon_s=1.0, limit_m=0.3)
    assert t[y].tolist() == [2.0, 2.5]              # (t, t + 1] holds 3.0
    y = trouble_labels(t, dev, collided_at=4.6, horizon_s=1.0, limit_m=0.3)
    assert t[y].tolist() == [2.0, 2.5, 4.0, 4.5]           # 3.0, 3.5: 4.6 is > 1 s away
    assert not trouble_labels(t, dev, horizon_s=1.0, limit_m=0.5).any()


@pytest.mark.slow
def test_auroc_orders_scores_and_is_none_without_both_classes():
    labels = np.array([0, 0, 1, 1], dtype=bool)
    assert auroc([0.1, 0.2, 0.8, 0.9], labels) == 1.0
    assert auroc([0.9, 0.8, 0.2, 0.1], labels) == 0.0
    assert auroc([0.5] * 4, labels) == 0.5
    assert auroc([1, 2, 3, 4], np.zeros(4, dtype=bool)) is None


def test_rise_time_is_when_the_signal_leaves_its_start():
    t = np.arange(0.0, 10.0, 0.1)
    v = np.where(t >= 6.0, 1.0, 0.0)
    assert rise_time(t, v, by=0.5, baseline_s=1.0) == pytest.approx(6.0)
    assert rise_time(t, np.zeros_like(t), by=0.5, baseline_s=1.0) is None


@pytest.mark.slow
def test_one_collision_avoidance_scenario_through_all_three_drivers(tmp_path):
    out = tmp_path / 'hybrid'
    result = run_hybrid_study(HybridStudyConfig(names=('ca_east_wide',), out=str(out)))
    saved = json.loads((out / 'result.json').read_text())
    assert saved == json.loads(json.dumps(result))
    assert json.loads((out / 'config.json').read_text())['names'] == ['ca_east_wide']
    for name in ('monet', 'controller', 'hybrid'):
        row = result['per_task'][name]
        assert row['CA']['total'] == 1 and row['all']['total'] == 1
        assert sum(result['outcomes'][name].values()) == 1
    sw = result['switches']
    assert sw['total'] == sum(sw['per_reason'].values()) == sum(sw['per_task'].values())
    assert 0.0 <= sw['controller_share'] <= 1.0
    w = result['warning']
    assert w['frames'] > 0 and 0 <= w['positive_frames'] <= w['frames']
    if 0 < w['positive_frames'] < w['frames']:
        assert 0.0 <= w['auroc_entropy'] <= 1.0 and 0.0 <= w['auroc_p_ca'] <= 1.0
    assert (out / 'roc.png').stat().st_size > 1000
    text = '\n'.join(report_lines(result))
    assert '| hybrid |' in text and 'AUROC of the entropy' in text
    report = build_report([], study_dir=tmp_path, hybrid=result)
    # No study run yet: the report says so and has no hybrid section to hang on.
    assert 'No finished runs yet' in report


def test_study_hybrid_refuses_an_unknown_task_or_arbiter_field(capsys):
    assert cli.main(['study', 'hybrid', '--tasks', 'XX']) == 2
    assert 'study hybrid' in capsys.readouterr().err
    assert cli.main(['study', 'hybrid', '-o', 'arbiter.no_such_rule=1']) == 2
    assert 'no_such_rule' in capsys.readouterr().err
    assert cli.main(['study', 'hybrid', '-o', 'train.max_steps=1']) == 2
    assert 'arbiter.FIELD=VALUE' in capsys.readouterr().err

"""The bench's stack section in the car's three camera forms: the structure of its figures.

A few seconds per form, the shipped defaults: every form's run is there with its frames counted
at every stage, drops that add up, the hops, the model p50 timed before and after it, and one
verdict line. No figure is judged for speed (the machine is shared).
"""
import os

import pytest

from monet_ros import bench
from monet_ros.bench.stack import run_key, STACK_FORMS, stack_section, STACK_STAGES

pytestmark = pytest.mark.slow

FORMS = ('mono8_848x480', 'rgb8_1280x720', 'jpeg_1280x720')


def test_three_camera_forms_are_measured_and_accounted(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    settings = bench.BenchSettings(repeats=1, frames=10, warmup=1, stack_duration=3.0,
                                   stack_settle_s=1.0, stack_variants=('shipped',),
                                   stack_forms=FORMS,
                                   # this worker's own domain: a random one may be another's
                                   stack_domain_id=int(os.environ['ROS_DOMAIN_ID']))
    section = stack_section(settings)
    assert {f.key for f in STACK_FORMS} >= set(FORMS)
    assert len(section['verdicts']) == len(FORMS)
    for form in FORMS:
        fig = section['variants'][run_key('shipped', form)]
        assert fig['form'] == form and fig['variant'] == 'shipped'
        frames = fig['frames']
        assert frames['published'] > 0
        stages = [key for key, _, _ in STACK_STAGES]
        assert all(frames[a] >= frames[b] for a, b in zip(stages, stages[1:]))
        assert fig['dropped'] == frames['published'] - frames['written']
        assert fig['dropped'] == sum(fig['lost'][k] for k in stages[2:])
        assert len(fig['model_p50_ms_around']) == 1
        assert all(v > 0 for v in fig['model_p50_ms_around'][0])
        target = fig['target']
        assert target['p99_ms_max'] == pytest.approx(target['model_p50_ms'] + 5.0)
        assert target['no_drop_met'] == (fig['dropped'] == 0)
        hops = {r['key'] for r in fig['rows'] if r.get('samples')}
        assert {'camera_to_monet', 'monet_to_command', 'command_to_serial',
                'end_to_end'} <= hops
    assert all(('MET' in line) for line in section['verdicts'])

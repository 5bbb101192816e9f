"""Reading a recorded stack run back: latency, outcomes per task, and the Fig. 7 report."""
import json

import numpy as np
import pytest

from monet_ros.bags import messages as m
from monet_ros.bags.writer import BagWriter
from monet_ros.interpret.stack_report import load_run, success_table, write_report

CLASSES = ['ST', 'LT', 'RT', 'CA']


def _write_run(path, frames=12, latency_ns=30_000_000):
    rng = np.random.default_rng(0)
    with BagWriter(path) as w:
        w.add_topic('/camera/image_raw', m.IMAGE)
        w.add_topic('/monet/saliency', m.IMAGE)
        w.add_topic('/monet/command', m.TWIST_STAMPED, qos='command')
        w.add_topic('/monet/decision/probabilities', m.FLOAT32_MULTI_ARRAY, qos='decision')
        w.add_topic('/monet/decision/entropy', m.FLOAT32, qos='decision')
        w.add_topic('/sim/outcome', m.STRING, qos='latched')
        t0 = 1_000_000_000
        for i in range(frames):
            stamp = t0 + i * 66_666_667
            w.write('/camera/image_raw', stamp, m.numpy_to_image(
                rng.integers(0, 256, (480, 640), dtype=np.uint8), stamp_ns=stamp,
                frame_id='camera'))
            done = stamp + latency_ns
            w.write('/monet/saliency', done, m.numpy_to_image(
                np.full((224, 224), 8 * i, np.uint8), stamp_ns=stamp, frame_id='camera'))
            w.write('/monet/command', done, m.command_to_msg(0.1 * (i % 3 - 1), 0.5,
                                                             stamp_ns=stamp))
            p = np.full(4, 0.1, np.float32)
            p[i % 4] = 0.7
            w.write('/monet/decision/probabilities', done + 1000, m.float_array(p, CLASSES))
            w.write('/monet/decision/entropy', done + 1000,
                    m.float32_to_msg(float(-(p * np.log(p)).sum())))
        for name, task, outcome in [('a', 'ST', 'success'), ('b', 'CA', 'collision'),
                                    ('c', 'CA', 'success')]:
            w.write('/sim/outcome', t0 + frames * 66_666_667, m.string_to_msg(
                json.dumps({'name': name, 'task': task, 'outcome': outcome})))


def test_load_run_latency_and_series(tmp_path):
    """Latency is receive time minus the camera stamp; series keep their order and labels."""
    bag = tmp_path / 'run'
    _write_run(bag)
    run = load_run(bag)
    assert run.camera_frames == 12 and run.command_t.size == 12
    np.testing.assert_allclose(run.command_latency_ms, 30.0, atol=1e-6)
    assert run.class_names == CLASSES and run.probabilities.shape == (12, 4)
    assert np.argmax(run.probabilities, 1).tolist() == [i % 4 for i in range(12)]
    assert len(run.outcomes) == 3


def test_success_table():
    """Outcomes are counted per task."""
    table = success_table([{'task': 'CA', 'outcome': 'success'},
                           {'task': 'CA', 'outcome': 'timeout'},
                           {'task': 'ST', 'outcome': 'success'}])
    assert table == {'CA': {'success': 1, 'total': 2}, 'ST': {'success': 1, 'total': 1}}


@pytest.mark.slow
def test_write_report(tmp_path, monkeypatch):
    """The report holds the figures and a PNG with camera + saliency snapshots is written."""
    from figure_checks import assert_not_blank, line_count, saved_figures
    figures = saved_figures(monkeypatch)
    bag = tmp_path / 'run'
    _write_run(bag)
    report = write_report(bag, tmp_path / 'out')
    assert report['command_latency']['median_ms'] == 30.0
    assert report['success_per_task']['CA'] == {'success': 1, 'total': 2}
    assert_not_blank(tmp_path / 'out' / 'fig7.png')
    (fig,) = figures
    snapshots = [ax for ax in fig.axes if ax.images]
    curves = [ax for ax in fig.axes if not ax.images]
    assert snapshots, 'no camera + saliency snapshot drawn'
    # Probabilities (one curve per class), entropy, steering.
    assert [line_count(ax) for ax in curves][1:] == [1, 1] and line_count(curves[0]) >= 2
    assert json.loads((tmp_path / 'out' / 'report.json').read_text())['decisions'] == 12


@pytest.mark.slow
def test_a_hybrid_run_reports_the_driven_command_and_its_hand_overs(tmp_path, monkeypatch):
    """topics={'command': '/hybrid/command'}: steering from what the bridge drove, and the
    arbiter's /hybrid/source texts counted as switches and marked on the figure."""
    from figure_checks import saved_figures
    figures = saved_figures(monkeypatch)
    bag = tmp_path / 'run'
    _write_run(bag)
    hybrid = tmp_path / 'hybrid'
    t0 = 1_000_000_000
    with BagWriter(hybrid) as w:
        w.add_topic('/monet/decision/probabilities', m.FLOAT32_MULTI_ARRAY, qos='decision')
        w.add_topic('/monet/decision/entropy', m.FLOAT32, qos='decision')
        w.add_topic('/hybrid/command', m.TWIST_STAMPED, qos='command')
        w.add_topic('/hybrid/source', m.STRING, qos='latched')
        texts = ['none: waiting for MoNet and the controller', 'controller: unconfirmed',
                 'monet: 10 confident decisions', 'monet: still', 'controller: CA, ttc 1.2 s']
        for k, text in enumerate(texts):
            w.write('/hybrid/source', t0 + k * 10**9, m.string_to_msg(text))
        for i in range(50):
            stamp = t0 + i * 100_000_000
            w.write('/hybrid/command', stamp + 5_000_000,
                    m.command_to_msg(-0.5, 0.3, stamp_ns=stamp))
            p = np.array([0.7, 0.1, 0.1, 0.1], np.float32)
            w.write('/monet/decision/probabilities', stamp, m.float_array(p, CLASSES))
            w.write('/monet/decision/entropy', stamp, m.float32_to_msg(0.9))
    report = write_report(hybrid, tmp_path / 'out', topics={'command': '/hybrid/command'})
    assert report['commands'] == 50 and report['command_latency']['median_ms'] == 5.0
    # none -> controller -> monet (-> monet again, no switch) -> controller.
    assert report['handovers']['switches'] == 3 and report['handovers']['to_controller'] == 2
    (fig,) = figures
    steering = fig.axes[-1]
    np.testing.assert_allclose(steering.get_lines()[0].get_ydata(), -0.5)
    assert [round(p.get_x(), 3) for p in steering.patches] == [1.0, 4.0]
    assert 'handovers' not in write_report(bag, tmp_path / 'plain')

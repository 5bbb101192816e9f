"""The interpretation figures draw what they are given, and refuse inconsistent inputs."""
from figure_checks import assert_not_blank, line_count, saved_figures
import numpy as np
import pytest

from monet_ros.interpret.figures import decision_timeline, learning_curves


@pytest.mark.slow
def test_timeline_draws_probabilities_entropy_steering_and_snapshots(tmp_path, monkeypatch):
    """A Fig. 7 timeline: 2 snapshot panels, 4 probability curves, entropy, steering."""
    figures = saved_figures(monkeypatch)
    t = np.linspace(0, 10, 50)
    p = np.abs(np.stack([np.sin(t), np.cos(t), t * 0 + 0.1, t * 0 + 0.2], 1)) + 1e-3
    p /= p.sum(1, keepdims=True)
    ent = -(p * np.log(p)).sum(1)
    snap = [(2.0, np.zeros((224, 224), np.uint8), np.eye(224)),
            (6.0, np.full((224, 224), 0.5, np.float32), np.ones((224, 224)))]
    out = decision_timeline(tmp_path / 'fig7.png', times_s=t, probabilities=p,
                            class_names=['ST', 'LT', 'RT', 'CA'], entropy=ent,
                            steering=(t, np.sin(t)), snapshots=snap, max_entropy=np.log(4))
    pixels = assert_not_blank(out)
    assert pixels.shape[:2] == (850, 1200)
    (fig,) = figures
    snapshots, probs, entropy, steering = (fig.axes[:2], fig.axes[2], fig.axes[3], fig.axes[4])
    assert len(fig.axes) == 5 and all(ax.images for ax in snapshots)
    assert [ax.get_title() for ax in snapshots] == ['t = 2.0 s', 't = 6.0 s']
    assert line_count(probs) == 4
    assert [t.get_text() for t in probs.get_legend().get_texts()] == ['ST', 'LT', 'RT', 'CA']
    np.testing.assert_allclose(probs.get_lines()[1].get_ydata(), p[:, 1])
    assert line_count(entropy) == 1 and entropy.get_ylabel() == 'entropy (nats)'
    np.testing.assert_allclose(entropy.get_lines()[0].get_ydata(), ent)
    assert line_count(steering) == 1
    np.testing.assert_allclose(steering.get_lines()[0].get_ydata(), np.sin(t))


@pytest.mark.slow
def test_timeline_marks_the_hybrids_hand_overs_and_shades_the_controllers_spans(
        tmp_path, monkeypatch):
    """sources: a dashed line per hand-over, the controller's spans shaded, to the end."""
    figures = saved_figures(monkeypatch)
    t = np.linspace(0, 10, 50)
    p = np.full((50, 4), 0.25)
    sources = [(0.0, 'monet'), (3.0, 'controller'), (5.0, 'monet'), (8.0, 'controller')]
    decision_timeline(tmp_path / 'fig7.png', times_s=t, probabilities=p,
                      class_names=['ST', 'LT', 'RT', 'CA'], entropy=np.zeros(50),
                      steering=np.zeros(50), sources=sources)
    (fig,) = figures
    for ax in fig.axes:
        marks = [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_linestyle() == '--']
        assert marks == [0.0, 3.0, 5.0, 8.0]
        spans = sorted((round(patch.get_x(), 6), round(patch.get_x() + patch.get_width(), 6))
                       for patch in ax.patches)
        assert spans == [(3.0, 5.0), (8.0, 10.0)]
    legend = [t.get_text() for t in fig.axes[-1].get_legend().get_texts()]
    assert legend == ['controller drives']


def test_timeline_rejects_mismatched_classes(tmp_path):
    """Probability columns must match the class names."""
    with pytest.raises(ValueError, match='class names'):
        decision_timeline(tmp_path / 'x.png', times_s=[0, 1], probabilities=[[1, 0], [0, 1]],
                          class_names=['ST', 'LT', 'RT'], entropy=[0, 0], steering=[0, 0])


@pytest.mark.slow
def test_learning_curves_plot_each_key_and_skip_empty_cells(tmp_path, monkeypatch):
    """One panel per key; an empty cell is left out of its series, not drawn as zero."""
    figures = saved_figures(monkeypatch)
    rows = [{'step': 0, 'train_l1': '0.3', 'val_l1': ''},
            {'step': 10, 'train_l1': '0.2', 'val_l1': '0.25'},
            {'step': 20, 'train_l1': '0.1', 'val_l1': '0.15'}]
    out = learning_curves(tmp_path / 'lc.png', rows)
    assert_not_blank(out)
    (fig,) = figures
    train, val = fig.axes
    assert (train.get_ylabel(), val.get_ylabel()) == ('train_l1', 'val_l1')
    np.testing.assert_allclose(train.get_lines()[0].get_xydata(), [[0, 0.3], [10, 0.2],
                                                                   [20, 0.1]])
    np.testing.assert_allclose(val.get_lines()[0].get_xydata(), [[10, 0.25], [20, 0.15]])

"""The interpretation figures are written as real PNGs and refuse inconsistent inputs."""
import numpy as np
import pytest

from monet_ros.interpret.figures import decision_timeline, learning_curves

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def test_timeline_png(tmp_path):
    """A timeline with snapshots is a PNG of the expected pixel size."""
    t = np.linspace(0, 10, 50)
    p = np.abs(np.stack([np.sin(t), np.cos(t), t * 0 + 0.1, t * 0 + 0.2], 1)) + 1e-3
    p /= p.sum(1, keepdims=True)
    ent = -(p * np.log(p)).sum(1)
    snap = [(2.0, np.zeros((224, 224), np.uint8), np.eye(224)),
            (6.0, np.full((224, 224), 0.5, np.float32), np.ones((224, 224)))]
    out = decision_timeline(tmp_path / 'fig7.png', times_s=t, probabilities=p,
                            class_names=['ST', 'LT', 'RT', 'CA'], entropy=ent,
                            steering=(t, np.sin(t)), snapshots=snap, max_entropy=np.log(4))
    data = out.read_bytes()
    assert data[:8] == PNG_MAGIC
    width, height = int.from_bytes(data[16:20], 'big'), int.from_bytes(data[20:24], 'big')
    assert (width, height) == (1200, 850)


def test_timeline_rejects_mismatched_classes(tmp_path):
    """Probability columns must match the class names."""
    with pytest.raises(ValueError, match='class names'):
        decision_timeline(tmp_path / 'x.png', times_s=[0, 1], probabilities=[[1, 0], [0, 1]],
                          class_names=['ST', 'LT', 'RT'], entropy=[0, 0], steering=[0, 0])


def test_learning_curves_png(tmp_path):
    """Learning curves skip empty cells and write a PNG."""
    rows = [{'step': 0, 'train_l1': '0.3', 'val_l1': ''},
            {'step': 10, 'train_l1': '0.2', 'val_l1': '0.25'}]
    assert learning_curves(tmp_path / 'lc.png', rows).read_bytes()[:8] == PNG_MAGIC

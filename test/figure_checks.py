"""Helpers for figure tests: catch the matplotlib Figure a function saves, and read its PNG.

``saved_figures(monkeypatch)`` returns a list that fills with every Figure saved while the test
runs (wrapping ``Figure.savefig``), so a test can check axes, series and labels, not only that
a file exists. ``png_pixels(path)`` returns the image as an (H, W, C) float array in [0, 1].
"""
import numpy as np

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def saved_figures(monkeypatch):
    """Return a list that collects every matplotlib Figure saved from now on."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib.figure import Figure
    figures = []
    original = Figure.savefig

    def savefig(self, *args, **kwargs):
        figures.append(self)
        return original(self, *args, **kwargs)
    monkeypatch.setattr(Figure, 'savefig', savefig)
    return figures


def png_pixels(path):
    """Return the PNG at ``path`` as a float (H, W, C) array; it must be a real PNG."""
    import matplotlib.image
    with open(path, 'rb') as f:
        assert f.read(8) == PNG_MAGIC, f'{path} is not a PNG'
    return np.asarray(matplotlib.image.imread(str(path)), dtype=float)


def assert_not_blank(path, *, min_std=0.02):
    """The image has visible content: its pixels are not (nearly) one colour."""
    pixels = png_pixels(path)
    assert float(pixels[..., :3].std()) > min_std, f'{path} looks blank'
    return pixels


def line_count(axes):
    """Number of data series drawn as lines on ``axes`` (horizontal/vertical guides excluded)."""
    return sum(1 for line in axes.get_lines() if len(line.get_xdata()) > 2)

"""The live Fig. 7: one rgb8 image per decision, drawn with OpenCV for a ROS or Foxglove panel.

The window of the camera frame the network sees, with the perceptual saliency (paper Eq. 9)
blended over it (``sensors/preprocess.py``), the decoded task probabilities as bars, the
entropy, the active source (MoNet or the conventional controller) and a strip chart of the
recent decisions: the live counterpart of the offline timelines in ``interpret/figures.py``
and ``study/run.py``. Plain numpy and cv2 (no matplotlib per frame); ROS-free, so the
interpreter node, a test and ``monet-ros bench`` draw with the same code. ``LivePairing``
matches camera frames and saliency maps to a decision by stamp.
"""
from collections import deque
import dataclasses
import functools
import json
import math
import re

import cv2
import numpy as np

from monet_ros.sensors.preprocess import PreprocessConfig

DEFAULT_SOURCE = 'monet'
# RGB. Class colours follow matplotlib's tab10 order, as the offline timelines draw them.
CLASS_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
                 (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127),
                 (188, 189, 34), (23, 190, 207))
# The arbiter's sources (control/arbiter.py): 'none' means no source can drive (neutral).
SOURCE_COLOURS = {'monet': (40, 170, 70), 'controller': (240, 130, 30), 'none': (180, 40, 40)}
OTHER_SOURCE_COLOUR = (200, 60, 160)
PANEL_BACKGROUND = (24, 24, 28)
TEXT = (235, 235, 235)
DIM_TEXT = (150, 150, 150)
FONT = cv2.FONT_HERSHEY_SIMPLEX
# OpenCV's JET colour map (as saliency.overlay uses) as an RGB lookup table, (1, 256, 3).
_JET_RGB = np.ascontiguousarray(cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, 256),
                                                  cv2.COLORMAP_JET)[:, :, ::-1])
_SOURCE_TEXT = re.compile(r'^\s*([A-Za-z_][\w.-]*)\s*[:(,;-]?\s*(.*?)\s*\)?\s*$', re.DOTALL)


# Fast DDS's shared-memory segment is 512 KiB by default: a best-effort image larger than that
# goes over UDP in fragments and, across processes, most are lost (measured here: a 640x480
# rgb8 image, 3 of 10 arrived; 440x380, 10 of 10). The live view stays well below it.
MAX_IMAGE_BYTES = 480 * 1024


@dataclasses.dataclass(frozen=True)
class LiveViewConfig:
    """How the live view is laid out; the crop window comes from the preprocessing config."""

    side_width: int = 200        # px right of the camera crop: bars, entropy, strip chart
    history: int = 90            # decisions in the strip chart (6 s at 15 Hz)
    alpha: float = 0.45          # weight of the saliency heat map over the camera frame
    preprocess: PreprocessConfig = PreprocessConfig()

    def __post_init__(self):
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f'alpha must be in [0, 1], got {self.alpha}')
        if self.side_width < 160:
            raise ValueError(f'side_width must be >= 160 px, got {self.side_width}')
        if self.history < 2:
            raise ValueError(f'history must be >= 2 decisions, got {self.history}')


def parse_source(text):
    """Return (source, reason) of a ``hybrid/source`` message; (``'monet'``, '') when empty.

    Accepted forms: the arbiter's ``"controller: entropy high"`` (control/arbiter.py), JSON
    ``{"source": ..., "reason": ...}``, ``"controller (entropy high)"`` and a bare name. The
    name is lower-cased.
    """
    text = (text or '').strip()
    if not text:
        return DEFAULT_SOURCE, ''
    if text.startswith('{'):
        try:
            record = json.loads(text)
        except ValueError:
            record = None
        if isinstance(record, dict) and isinstance(record.get('source'), str):
            reason = record.get('reason', '')
            return record['source'].strip().lower() or DEFAULT_SOURCE, str(reason or '')
    match = _SOURCE_TEXT.match(text)
    if match is None:
        return 'unknown', text
    return match.group(1).lower(), match.group(2)


def source_colour(source):
    """Return the RGB colour of a source name (MoNet green, controller orange, none red)."""
    return SOURCE_COLOURS.get(source, OTHER_SOURCE_COLOUR)


@functools.lru_cache(maxsize=64)
def shade_colour(source):
    """Return the strip chart's background colour for decisions ``source`` drove."""
    return tuple(int(c * 0.35) for c in source_colour(source))


def _check_probabilities(probabilities, num_classes):
    p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
    if p.shape != (num_classes,):
        raise ValueError(f'{p.size} probabilities for {num_classes} classes')
    if not np.all(np.isfinite(p)) or np.any(p < 0.0):
        raise ValueError('probabilities must be finite and non-negative')
    return p


def _text(img, text, org, scale, colour, thickness=1):
    cv2.putText(img, text, org, FONT, scale, colour, thickness, cv2.LINE_AA)


def _label(img, text, org, scale, colour):
    """Text on a dark box, readable over any camera image or heat map."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    x, y = org
    cv2.rectangle(img, (x - 2, y - th - 2), (x + tw + 2, y + base), (16, 16, 16), cv2.FILLED)
    _text(img, text, org, scale, colour)


class LiveView:
    """Draws live Fig. 7 images and keeps the recent decisions for the strip chart.

    Left: the window of the camera frame the network sees (``PreprocessConfig`` crop, at the
    camera's resolution) with the saliency heat map over it and the source badge; right: the
    bars, the entropy and the strip chart. ``draw`` is called once per decision, from one
    thread; each call adds that decision to the history. The output is
    (crop height, crop width + side width, 3) uint8 RGB, at most ``MAX_IMAGE_BYTES``.
    """

    def __init__(self, class_names, *, config=LiveViewConfig()):
        self.class_names = tuple(str(c) for c in class_names)
        if not self.class_names:
            raise ValueError('the live view needs at least one class name')
        self.config = config
        pre = config.preprocess
        self.frame_shape = (pre.raw_height, pre.raw_width)
        self.crop = (pre.crop_x, pre.crop_y, pre.crop_width, pre.crop_height)
        x, y, w, h = self.crop
        if x < 0 or y < 0 or x + w > pre.raw_width or y + h > pre.raw_height:
            raise ValueError(f'crop window {self.crop} lies outside the '
                             f'{pre.raw_width}x{pre.raw_height} frame')
        self.shape = (h, w + config.side_width, 3)
        if h < 160 or self.shape[0] * self.shape[1] * 3 > MAX_IMAGE_BYTES:
            raise ValueError(f'a {self.shape[1]}x{self.shape[0]} live view does not fit: at '
                             f'least 160 px high and at most {MAX_IMAGE_BYTES} bytes')
        self.max_entropy = math.log(len(self.class_names)) if len(self.class_names) > 1 else 1.0
        self._history = deque(maxlen=config.history)   # (probabilities, entropy, source)
        self._colours = [CLASS_COLOURS[k % len(CLASS_COLOURS)]
                         for k in range(len(self.class_names))]

    @property
    def history_length(self):
        """Decisions in the strip chart now."""
        return len(self._history)

    def draw(self, frame, saliency, probabilities, entropy, *, source=DEFAULT_SOURCE,
             reason='', stamp_ns=None, notes=()):
        """Return the live view of one decision as (H, W, 3) uint8 RGB.

        ``frame``: the raw (480, 640) mono8 camera frame, or None (drawn black, noted).
        ``saliency``: (h, w) uint8 (the monet node's mono8 map at the model input size) or
        float in [0, 1], stretched over the crop window the network sees; None: no overlay.
        ``probabilities``: one per class name; ``entropy`` in nats; ``source``/``reason``: the
        active source (``parse_source``); ``stamp_ns``: the decision's frame stamp, printed;
        ``notes``: short strings printed under the badge (what could not be paired).
        """
        p = _check_probabilities(probabilities, len(self.class_names))
        entropy = float(entropy)
        if not math.isfinite(entropy) or entropy < 0.0:
            raise ValueError(f'entropy must be finite and >= 0, got {entropy}')
        notes = list(notes)
        _, _, w, h = self.crop
        out = np.empty(self.shape, np.uint8)
        view = out[:, :w]
        if frame is None:
            cv2.rectangle(view, (0, 0), (w, h), (0, 0, 0), cv2.FILLED)
            notes.append('no camera frame')
        else:
            self._camera(view, frame, saliency, notes)
        self._history.append((p, entropy, source))
        self._badge(view, source, reason, stamp_ns, notes)
        side = out[:, w:]
        # cv2 fills a view in place far faster than numpy's broadcast of a colour tuple.
        cv2.rectangle(side, (0, 0), (side.shape[1], h), PANEL_BACKGROUND, cv2.FILLED)
        bottom = self._bars(side, p, entropy)
        self._strip_chart(side, bottom + 6)
        return out

    # ----------------------------------------------------------------- the camera crop
    def _camera(self, view, frame, saliency, notes):
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.shape != self.frame_shape:
            raise ValueError(f'frame must be ({self.frame_shape[0]}, {self.frame_shape[1]}) '
                             f'uint8 mono8, got {frame.shape} {frame.dtype}')
        x, y, w, h = self.crop
        window = frame[y:y + h, x:x + w]
        if saliency is None:
            cv2.cvtColor(window, cv2.COLOR_GRAY2RGB, view)
            notes.append('no saliency')
            return
        grey = cv2.cvtColor(self._saliency_u8(saliency, (w, h)), cv2.COLOR_GRAY2RGB)
        heat = cv2.LUT(grey, _JET_RGB)
        alpha = self.config.alpha
        cv2.addWeighted(cv2.cvtColor(window, cv2.COLOR_GRAY2RGB), 1.0 - alpha, heat, alpha, 0.0,
                        view)

    @staticmethod
    def _saliency_u8(saliency, size):
        s = np.asarray(saliency)
        if s.ndim != 2 or s.size == 0:
            raise ValueError(f'saliency must be one (h, w) map, got shape {s.shape}')
        if s.dtype != np.uint8:
            if not np.issubdtype(s.dtype, np.floating) or not np.all(np.isfinite(s)):
                raise ValueError(f'saliency must be uint8 or finite floats in [0, 1], got '
                                 f'{s.dtype}')
            s = np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)
        # The model input is the crop resized to a square: resizing back undoes that exactly.
        return cv2.resize(s, size, interpolation=cv2.INTER_LINEAR)

    def _badge(self, view, source, reason, stamp_ns, notes):
        name = (source or DEFAULT_SOURCE).upper()
        (tw, th), _ = cv2.getTextSize(name, FONT, 0.6, 2)
        cv2.rectangle(view, (4, 4), (14 + tw, 12 + th), source_colour(source), cv2.FILLED)
        _text(view, name, (9, 8 + th), 0.6, (255, 255, 255), 2)
        if reason:
            # As much of the reason as fits beside the badge.
            room = max(0, (view.shape[1] - 24 - tw) // 8)
            text = str(reason) if len(str(reason)) <= room else str(reason)[:max(room - 2, 0)]
            _label(view, text, (20 + tw, 8 + th), 0.42, TEXT)
        for k, note in enumerate(notes):
            _label(view, note, (6, 42 + 18 * k), 0.4, (255, 230, 90))
        if stamp_ns is not None:
            stamp_ns = int(stamp_ns)
            text = f't {stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000 // 1_000_000:03d}'
            _label(view, text, (6, view.shape[0] - 8), 0.4, TEXT)

    # ----------------------------------------------------------------- the side panel
    def _bars(self, side, p, entropy):
        """Draw a bar per class and the entropy bar; return the y below them."""
        rows = len(self.class_names) + 1                 # the classes, then the entropy
        row_h = max(10, min(20, (side.shape[0] // 2) // rows))
        bar_x, bar_w = 40, side.shape[1] - 100
        best = int(np.argmax(p))
        for k, (name, colour) in enumerate(zip(self.class_names, self._colours)):
            top = 6 + k * row_h
            text_y = top + row_h // 2 + 4
            _text(side, name[:4], (6, text_y), 0.42, TEXT if k == best else DIM_TEXT)
            cv2.rectangle(side, (bar_x, top + 3), (bar_x + bar_w, top + row_h - 3),
                          (60, 60, 66), cv2.FILLED)
            filled = int(round(bar_w * min(p[k], 1.0)))
            if filled > 0:
                cv2.rectangle(side, (bar_x, top + 3), (bar_x + filled, top + row_h - 3), colour,
                              cv2.FILLED)
            if k == best:
                cv2.rectangle(side, (bar_x - 1, top + 2), (bar_x + bar_w + 1, top + row_h - 2),
                              (255, 255, 255), 1)
            _text(side, f'{100.0 * p[k]:.0f}%', (bar_x + bar_w + 6, text_y), 0.42,
                  TEXT if k == best else DIM_TEXT)
        top = 6 + (rows - 1) * row_h + 4
        text_y = top + row_h // 2 + 4
        fraction = min(entropy / self.max_entropy, 1.0)
        # Green when the decoder is sure, red at the entropy of a uniform guess (ln K).
        colour = (int(60 + 195 * fraction), int(200 - 150 * fraction), 60)
        _text(side, 'H', (6, text_y), 0.42, TEXT)
        cv2.rectangle(side, (bar_x, top + 3), (bar_x + bar_w, top + row_h - 3), (60, 60, 66),
                      cv2.FILLED)
        filled = int(round(bar_w * fraction))
        if filled > 0:
            cv2.rectangle(side, (bar_x, top + 3), (bar_x + filled, top + row_h - 3), colour,
                          cv2.FILLED)
        _text(side, f'{entropy:.2f}', (bar_x + bar_w + 6, text_y), 0.42, TEXT)
        return top + row_h

    def _strip_chart(self, side, top):
        """Draw the recent decisions: P (class colours), H / ln K (white), hand-overs shaded."""
        left, right, bottom = 6, side.shape[1] - 6, side.shape[0] - 18
        if bottom - top < 20:
            return
        cv2.rectangle(side, (left, top), (right, bottom), (44, 44, 50), cv2.FILLED)
        n = len(self._history)
        step = (right - left) / (self.config.history - 1)
        xs = right - (n - 1) * step + step * np.arange(n)   # the newest at the right edge
        # Decisions driven by another source than MoNet: shaded, so hand-overs stand out.
        sources = [h[2] for h in self._history]
        k = 0
        while k < n:
            j = k
            while j + 1 < n and sources[j + 1] == sources[k]:
                j += 1
            if sources[k] != DEFAULT_SOURCE:
                shade = shade_colour(sources[k])
                cv2.rectangle(side, (max(left, int(xs[k] - step / 2)), top),
                              (min(right, int(xs[j] + step / 2)), bottom), shade, cv2.FILLED)
            k = j + 1
        middle = (top + bottom) // 2
        cv2.line(side, (left, middle), (right, middle), (70, 70, 78), 1)
        height = bottom - top
        probs = np.stack([h[0] for h in self._history])          # (n, K)
        entropies = np.array([h[1] for h in self._history]) / self.max_entropy
        for k, colour in enumerate(self._colours):
            self._polyline(side, xs, bottom - np.clip(probs[:, k], 0.0, 1.0) * height, colour)
        self._polyline(side, xs, bottom - np.clip(entropies, 0.0, 1.0) * height,
                       (255, 255, 255))
        _text(side, f'last {self.config.history}: P, H/lnK', (left, side.shape[0] - 5), 0.36,
              DIM_TEXT)

    @staticmethod
    def _polyline(img, xs, ys, colour):
        if len(xs) < 2:
            cv2.circle(img, (int(round(xs[0])), int(round(ys[0]))), 1, colour, cv2.FILLED)
            return
        points = np.stack([xs, ys], axis=1).round().astype(np.int32)   # (n, 2) pixel points
        cv2.polylines(img, [points], False, colour, 1, cv2.LINE_8)


@dataclasses.dataclass
class Paired:
    """A decision with the camera frame and saliency drawn beside it.

    ``frame_exact``/``saliency_exact``: whether each has the decision's stamp (False: the most
    recent one was used instead, or None was available).
    """

    decision: object
    stamp_ns: object
    frame: object
    saliency: object
    frame_exact: bool
    saliency_exact: bool


class _StampBuffer:
    """The last ``capacity`` items by stamp; lookup by exact stamp, else the newest."""

    def __init__(self, capacity):
        self._items = deque(maxlen=capacity)     # (stamp_ns, item), in arrival order

    def add(self, stamp_ns, item):
        self._items.append((stamp_ns, item))

    def exact(self, stamp_ns):
        if stamp_ns is None:
            return None
        for stamp, item in reversed(self._items):
            if stamp == stamp_ns:
                return item
        return None

    def newest(self):
        return self._items[-1][1] if self._items else None


class LivePairing:
    """Pairs each decision with the camera frame and saliency map of its stamp.

    The monet node stamps its latent decision and its saliency map with the camera frame's
    stamp, and publishes the latent first, so a decision waits (up to ``wait_ns``) for its
    frame and saliency; past that, or when the next decision comes, it is released with the
    most recent ones instead. A decision without a stamp is released at once with the most
    recent ones. Every decision is released exactly once. Times are the caller's (ns).
    """

    def __init__(self, *, capacity=30, wait_ns=100_000_000):
        if capacity < 1:
            raise ValueError(f'capacity must be >= 1, got {capacity}')
        if wait_ns < 0:
            raise ValueError(f'wait_ns must be >= 0, got {wait_ns}')
        self._frames = _StampBuffer(capacity)
        self._saliency = _StampBuffer(capacity)
        self._wait_ns = int(wait_ns)
        self._pending = None                     # (stamp_ns, decision, deadline_ns)

    def add_frame(self, stamp_ns, frame):
        """Buffer a camera frame; return the decisions it completes."""
        self._frames.add(int(stamp_ns), frame)
        return self._complete()

    def add_saliency(self, stamp_ns, saliency):
        """Buffer a saliency map; return the decisions it completes."""
        self._saliency.add(int(stamp_ns), saliency)
        return self._complete()

    def add_decision(self, stamp_ns, decision, now_ns):
        """Take a decision; return those released now (an older pending one first)."""
        released = []
        if self._pending is not None:
            released.append(self._release())
        stamp_ns = None if stamp_ns is None else int(stamp_ns)
        self._pending = (stamp_ns, decision, int(now_ns) + self._wait_ns)
        if stamp_ns is None:
            released.append(self._release())
        else:
            released += self._complete()
        return released

    def poll(self, now_ns):
        """Return the pending decision once its wait is over (else [])."""
        if self._pending is not None and int(now_ns) >= self._pending[2]:
            return [self._release()]
        return []

    @property
    def pending(self):
        """Whether a decision waits for its frame or saliency."""
        return self._pending is not None

    def _complete(self):
        if self._pending is None:
            return []
        stamp_ns = self._pending[0]
        if (self._frames.exact(stamp_ns) is not None
                and self._saliency.exact(stamp_ns) is not None):
            return [self._release()]
        return []

    def _release(self):
        stamp_ns, decision, _ = self._pending
        self._pending = None
        frame, saliency = self._frames.exact(stamp_ns), self._saliency.exact(stamp_ns)
        frame_exact, saliency_exact = frame is not None, saliency is not None
        if frame is None:
            frame = self._frames.newest()
        if saliency is None:
            saliency = self._saliency.newest()
        return Paired(decision, stamp_ns, frame, saliency, frame_exact, saliency_exact)


def bench_inputs(count=16, *, class_names=('ST', 'LT', 'RT', 'CA'), seed=0):
    """Return ``count`` synthetic (frame, saliency, probabilities, entropy, source) inputs.

    Frames are textured 480x640 mono8 images, saliency maps come from random 36-token
    attention through the monet node's own path (``saliency.saliency_mono8``, 224 px), the
    probabilities are random, and every fourth decision is the controller's.
    """
    from monet_ros.interpret.decoder import entropy
    from monet_ros.interpret.saliency import saliency_mono8
    rng = np.random.default_rng(seed)
    cfg = PreprocessConfig()
    yy, xx = np.mgrid[0:cfg.raw_height, 0:cfg.raw_width]
    inputs = []
    for i in range(count):
        base = 90 + 60 * np.sin(xx / (20.0 + i) + yy / 37.0)
        frame = np.clip(base + rng.normal(0.0, 12.0, base.shape), 0, 255).astype(np.uint8)
        attention = rng.dirichlet(np.ones(36), size=36)                  # (36, 36), rows sum 1
        saliency = saliency_mono8(attention, cfg.output_size)
        p = rng.dirichlet(np.ones(len(class_names)) * 0.6)
        source = 'controller' if i % 4 == 3 else DEFAULT_SOURCE
        inputs.append((frame, saliency, p, float(entropy(p)), source))
    return inputs


def bench_call(*, count=16, class_names=('ST', 'LT', 'RT', 'CA'), seed=0, threads=None,
               config=LiveViewConfig()):
    """Return ``fn(i)`` drawing the live view of prepared input ``i % count`` (for bench).

    ``threads``: when given, OpenCV's thread count (``cv2.setNumThreads``, process-wide) is set
    to it first. Each call is one decision as the interpreter node draws it: the strip chart's
    history fills up over the first ``config.history`` calls and stays full after.
    """
    if threads is not None:
        cv2.setNumThreads(int(threads))
    inputs = bench_inputs(count, class_names=class_names, seed=seed)
    view = LiveView(class_names, config=config)

    def draw(i):
        frame, saliency, p, h, source = inputs[i % len(inputs)]
        reason = 'entropy above threshold' if source != DEFAULT_SOURCE else ''
        return view.draw(frame, saliency, p, h, source=source, reason=reason,
                         stamp_ns=1_700_000_000_000_000_000 + i * 66_666_667)
    return draw

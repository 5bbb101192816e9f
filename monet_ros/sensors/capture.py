"""Camera capture without ROS: a V4L2 device, a video file or an image folder, as mono8 frames.

``open_source(config)`` checks the source at start-up (a missing device, file or folder is a
CaptureError naming it); a ``Grabber`` reads it in its own thread and hands the newest frame
over through a drop-oldest slot. Live devices overwrite (old frames are dropped and counted);
files wait until their frame was taken, so every frame of a video or folder is delivered.
"""
from dataclasses import dataclass, field
import os
import pathlib
import threading
import time
from typing import NamedTuple, Optional

import cv2
import numpy as np

from monet_ros.configio import field_internal as _internal, field_param as _param
from monet_ros.handoff import LatestSlot

KINDS = ('auto', 'device', 'video', 'folder')
# A looping image folder keeps its decoded frames up to this many bytes (FolderSource).
LOOP_CACHE_BYTES = 256 * 1024 * 1024
IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.pgm', '.ppm', '.tif', '.tiff')


class CaptureError(RuntimeError):
    """A source that cannot be opened (missing or unreadable device, file or folder)."""


class ReadError(RuntimeError):
    """One frame could not be read; the source stays usable (counted, then skipped)."""


@dataclass(frozen=True, kw_only=True)
class CaptureConfig:
    """Where frames come from and how they are shaped (the camera node's parameters).

    The camera node declares every field but ``reopen_after_errors`` as a parameter of the same
    name: the defaults, descriptions and ranges here are the parameters' own.
    """

    source: str = field(default='0', metadata=_param(
        'Device index or /dev/videoN, a video file, or a folder of images'))
    kind: str = field(default='auto', metadata=_param(
        'auto, device, video or folder (auto: a number or /dev/* is a device)'))
    loop: bool = field(default=False, metadata=_param('Files: start again at the end'))
    width: int = field(default=0, metadata=_param(
        'Resize to this width (0 = as captured; set with height)', (0, 8192)))
    height: int = field(default=0, metadata=_param(
        'Resize to this height (0 = as captured; set with width)', (0, 8192)))
    device_fps: float = field(default=0.0, metadata=_param(
        'Frame rate asked of a device (0 = its default)', (0.0, 1000.0)))
    reopen_after_errors: int = field(default=30, metadata=_internal(
        'A device whose reads fail this many times in a row is closed and opened again'))

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f'capture kind {self.kind!r} is not one of {KINDS}')
        if (self.width == 0) != (self.height == 0) or self.width < 0 or self.height < 0:
            raise ValueError(f'width and height must both be 0 (as captured) or both > 0, got '
                             f'{self.width}x{self.height}')
        if self.device_fps < 0 or self.reopen_after_errors < 1:
            raise ValueError('device_fps must be >= 0 and reopen_after_errors >= 1')


def to_mono8(frame):
    """Return ``frame`` (gray, BGR, BGRA, 8- or 16-bit) as (H, W) uint8 mono."""
    frame = np.asarray(frame)
    if frame.dtype == np.uint16:
        # 16-bit IR/depth-style images: keep the high byte (a fixed, documented mapping).
        frame = (frame >> 8).astype(np.uint8)
    if frame.dtype != np.uint8:
        raise ReadError(f'unsupported pixel type {frame.dtype}')
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if frame.ndim == 2:
        return np.ascontiguousarray(frame)
    if frame.ndim == 3 and frame.shape[2] == 3:
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if frame.ndim == 3 and frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    raise ReadError(f'unsupported frame shape {frame.shape}')


def _resized(pixels, cfg):
    if cfg.width and (pixels.shape[1], pixels.shape[0]) != (cfg.width, cfg.height):
        interp = cv2.INTER_AREA if pixels.shape[1] > cfg.width else cv2.INTER_LINEAR
        return cv2.resize(pixels, (cfg.width, cfg.height), interpolation=interp)
    return pixels


class FrameSource:
    """Base: ``read()`` returns (H, W) uint8, None at the end, or raises ReadError."""

    live = False

    def __init__(self, cfg):
        self.cfg = cfg

    def read(self):
        raise NotImplementedError

    def close(self):
        """Release the device or file."""

    def describe(self):
        """Return a short text naming the source, for logs and diagnostics."""
        return self.cfg.source


class FolderSource(FrameSource):
    """The images of a folder in sorted file-name order (optionally looping)."""

    def __init__(self, cfg, path):
        super().__init__(cfg)
        self.path = path
        self.files = sorted(p for p in path.iterdir()
                            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise CaptureError(f'image folder {path} holds no images '
                               f'({", ".join(IMAGE_SUFFIXES)})')
        self.index = 0
        # A looping folder is decoded once: its frames are kept (up to LOOP_CACHE_BYTES) and
        # every later pass returns the same arrays, so a reader can key what it derives from
        # a frame (the camera node its message) by the array.
        self._kept = {}
        self._kept_bytes = 0

    def read(self):
        if self.index >= len(self.files):
            if not self.cfg.loop:
                return None
            self.index = 0
        path = self.files[self.index]
        self.index += 1
        kept = self._kept.get(path)
        if kept is not None:
            return kept
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ReadError(f'cannot read image {path}')
        frame = _resized(to_mono8(image), self.cfg)
        if self.cfg.loop and self._kept_bytes + frame.nbytes <= LOOP_CACHE_BYTES:
            frame.setflags(write=False)
            self._kept[path] = frame
            self._kept_bytes += frame.nbytes
        return frame

    def describe(self):
        return f'folder {self.path} ({len(self.files)} images)'


class _CaptureSource(FrameSource):
    """Shared by devices and video files: an OpenCV VideoCapture."""

    def __init__(self, cfg, target):
        super().__init__(cfg)
        self.target = target
        self.cap = None
        self._open()

    def _open(self):
        self.cap = cv2.VideoCapture(self.target)
        if not self.cap.isOpened():
            self.cap.release()
            self.cap = None
            raise CaptureError(f'cannot open {self.describe()}')

    def close(self):
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class VideoSource(_CaptureSource):
    """The frames of a video file (optionally looping)."""

    def __init__(self, cfg, path):
        self.path = path
        super().__init__(cfg, str(path))
        self.frames_read = 0

    def read(self):
        ok, frame = self.cap.read()
        if not ok:
            if not self.cfg.loop or self.frames_read == 0:
                return None
            # Reopen rather than seek: seeking is unreliable for some containers and codecs.
            self.close()
            self._open()
            self.frames_read = 0
            ok, frame = self.cap.read()
            if not ok:
                return None
        self.frames_read += 1
        return _resized(to_mono8(frame), self.cfg)

    def describe(self):
        return f'video file {self.path}'


class DeviceSource(_CaptureSource):
    """A live camera (V4L2 index or /dev path): frames as they come, newest wins."""

    live = True

    # A device that failed to reopen is tried again after this long (not at every read).
    REOPEN_PERIOD_S = 1.0

    def __init__(self, cfg, target):
        self.errors_in_row = 0
        self.reopened = 0
        self._next_open = 0.0
        super().__init__(cfg, target)

    def _open(self):
        super()._open()
        if self.cfg.width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.cfg.width)
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.cfg.height)
        if self.cfg.device_fps:
            self.cap.set(cv2.CAP_PROP_FPS, self.cfg.device_fps)

    def read(self):
        if self.cap is None:
            now = time.monotonic()
            if now < self._next_open:
                time.sleep(min(self._next_open - now, 0.1))
                raise ReadError(f'{self.describe()} is closed; reopening')
            self._next_open = now + self.REOPEN_PERIOD_S
            try:
                self._open()
                self.reopened += 1
            except CaptureError as exc:
                raise ReadError(str(exc)) from None
        ok, frame = self.cap.read()
        if not ok or frame is None:
            self.errors_in_row += 1
            if self.errors_in_row >= self.cfg.reopen_after_errors:
                # An unplugged USB camera stays dead until reopened.
                self.close()
                self.errors_in_row = 0
            raise ReadError(f'read from {self.describe()} failed')
        self.errors_in_row = 0
        return _resized(to_mono8(frame), self.cfg)

    def describe(self):
        return f'camera device {self.target}'


def open_source(cfg):
    """Open the source ``cfg`` names, or raise CaptureError with one line saying why."""
    text = str(cfg.source).strip()
    if not text:
        raise CaptureError('no capture source given')
    kind = cfg.kind
    if kind == 'auto':
        if text.isdigit() or text.startswith('/dev/'):
            kind = 'device'
        elif os.path.isdir(text):
            kind = 'folder'
        else:
            kind = 'video'
    if kind == 'device':
        if text.isdigit():
            target = int(text)
            if not os.path.exists(f'/dev/video{target}'):
                raise CaptureError(f'camera device /dev/video{target} does not exist')
        else:
            target = text
            if not os.path.exists(text):
                raise CaptureError(f'camera device {text} does not exist')
        return DeviceSource(cfg, target)
    path = pathlib.Path(text).expanduser()
    if kind == 'folder':
        if not path.is_dir():
            raise CaptureError(f'image folder {path} does not exist')
        return FolderSource(cfg, path)
    if not path.is_file():
        raise CaptureError(f'video file {path} does not exist')
    if not os.access(path, os.R_OK):
        raise CaptureError(f'video file {path} is not readable')
    return VideoSource(cfg, path)


class Frame(NamedTuple):
    """One captured frame: mono8 pixels, the clock reading at capture, its sequence number."""

    pixels: np.ndarray
    stamp_ns: int
    index: int


class Grabber:
    """Reads a FrameSource in its own thread and keeps the newest frame for ``take()``.

    ``clock()`` returns int nanoseconds (the node passes its ROS clock), read just after each
    frame arrives. Counters: ``captured``, ``dropped`` (replaced before being taken),
    ``read_errors``; ``finished`` once a non-looping file source is exhausted.
    """

    def __init__(self, source, *, clock=time.monotonic_ns, error_backoff_s=0.05,
                 on_error=None):
        self.source = source
        self._clock = clock
        self._backoff = float(error_backoff_s)
        self._on_error = on_error
        self._slot = LatestSlot()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='capture', daemon=True)
        self.captured = 0
        self.read_errors = 0
        self.last_error: Optional[str] = None
        self.finished = threading.Event()

    @property
    def dropped(self):
        """Frames replaced by a newer one before anyone took them."""
        return self._slot.dropped

    def start(self):
        """Start the capture thread; returns self."""
        self._thread.start()
        return self

    def take(self, timeout=0.0):
        """Return the newest Frame not yet taken, or None."""
        return self._slot.get(timeout)

    def _run(self):
        try:
            while not self._stop.is_set():
                try:
                    pixels = self.source.read()
                except ReadError as exc:
                    self.read_errors += 1
                    self.last_error = str(exc)
                    if self._on_error is not None:
                        self._on_error(str(exc))
                    self._stop.wait(self._backoff)
                    continue
                if pixels is None:
                    self.finished.set()
                    return
                frame = Frame(pixels, int(self._clock()), self.captured)
                self.captured += 1
                # Files wait for the consumer (nothing is lost); a live camera never waits.
                if not self.source.live:
                    while not self._slot.wait_empty(0.1):
                        if self._stop.is_set() or self._slot.closed:
                            return
                self._slot.put(frame)
        finally:
            self.source.close()

    def stop(self, timeout=2.0):
        """Stop the thread and close the source."""
        self._stop.set()
        self._slot.close()
        if self._thread.is_alive():
            self._thread.join(timeout)

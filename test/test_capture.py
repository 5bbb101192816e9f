"""Capture core and the drop-oldest hand-off: folders, videos, errors, and what is dropped."""
import threading
import time

import cv2
import numpy as np
import pytest

from monet_ros.handoff import LatestSlot, LatestWorker
from monet_ros.sensors import capture
from monet_ros.sensors.capture import CaptureConfig, CaptureError, Grabber, open_source


def _folder(tmp_path, levels, size=(12, 16)):
    folder = tmp_path / 'frames'
    folder.mkdir()
    for k, level in enumerate(levels):
        # Colour images: the source must convert them to mono8.
        bgr = np.zeros((*size, 3), np.uint8)
        bgr[:] = (level, level // 2, 255 - level)
        cv2.imwrite(str(folder / f'img_{k:03d}.png'), bgr)
    (folder / 'notes.txt').write_text('not an image')
    return folder


def _video(tmp_path, levels, size=(24, 32)):
    path = tmp_path / 'clip.avi'
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'FFV1'), 10, size[::-1])
    assert writer.isOpened()
    for level in levels:
        writer.write(np.full((*size, 3), level, np.uint8))
    writer.release()
    return path


def _mono(level):
    pixel = np.array([[[level, level // 2, 255 - level]]], np.uint8)
    return int(cv2.cvtColor(pixel, cv2.COLOR_BGR2GRAY)[0, 0])


def test_folder_in_sorted_order_as_mono8(tmp_path):
    """Images come in file-name order, converted BGR -> gray; then the end (None)."""
    levels = [10, 120, 250]
    src = open_source(CaptureConfig(source=str(_folder(tmp_path, levels))))
    assert isinstance(src, capture.FolderSource) and not src.live
    frames = [src.read() for _ in range(3)]
    assert all(f.dtype == np.uint8 and f.shape == (12, 16) for f in frames)
    assert [int(f[0, 0]) for f in frames] == [_mono(v) for v in levels]
    assert src.read() is None


def test_folder_loop_and_resize(tmp_path):
    """With loop the folder starts again; width/height resize every frame."""
    src = open_source(CaptureConfig(source=str(_folder(tmp_path, [10, 200])), loop=True,
                                    width=8, height=6))
    values = [int(src.read()[0, 0]) for _ in range(5)]
    assert values == [_mono(10), _mono(200)] * 2 + [_mono(10)]
    assert src.read().shape == (6, 8)


def test_unreadable_image_is_a_read_error(tmp_path):
    """A corrupt image file raises ReadError and the next file still reads."""
    folder = _folder(tmp_path, [50, 60])
    (folder / 'img_000.png').write_bytes(b'\x89PNG broken')
    src = open_source(CaptureConfig(source=str(folder)))
    with pytest.raises(capture.ReadError, match='img_000.png'):
        src.read()
    assert int(src.read()[0, 0]) == _mono(60)


def test_video_frames_and_loop(tmp_path):
    """A lossless video yields its frames in order; looping reopens it at the end."""
    path = _video(tmp_path, [20, 90, 160])
    src = open_source(CaptureConfig(source=str(path), loop=True))
    assert isinstance(src, capture.VideoSource)
    values = [int(src.read().mean()) for _ in range(7)]
    assert values == [20, 90, 160, 20, 90, 160, 20]
    src.close()
    once = open_source(CaptureConfig(source=str(path)))
    assert [once.read() is None for _ in range(4)] == [False, False, False, True]


@pytest.mark.parametrize('kind, source, words', [
    ('auto', 'missing_dir/clip.avi', 'video file'),
    ('folder', 'no_such_folder', 'image folder'),
    ('device', '/dev/video_not_here', 'camera device'),
    ('device', '97', '/dev/video97'),
])
def test_missing_sources_fail_with_their_name(tmp_path, kind, source, words):
    """A missing file, folder or device is a CaptureError naming it."""
    with pytest.raises(CaptureError, match=words):
        open_source(CaptureConfig(source=str(tmp_path / source) if '/dev' not in source
                                  and not source.isdigit() else source, kind=kind))


def test_empty_folder_and_bad_video_fail(tmp_path):
    """A folder without images and a file that is no video are refused at open."""
    (tmp_path / 'empty').mkdir()
    with pytest.raises(CaptureError, match='no images'):
        open_source(CaptureConfig(source=str(tmp_path / 'empty')))
    bogus = tmp_path / 'bogus.avi'
    bogus.write_bytes(b'not a video at all' * 10)
    with pytest.raises(CaptureError, match='cannot open video file'):
        open_source(CaptureConfig(source=str(bogus)))


def test_to_mono8_shapes():
    """Gray, BGR, BGRA and 16-bit inputs become (H, W) uint8; others are refused."""
    assert capture.to_mono8(np.full((2, 3), 7, np.uint8)).tolist() == [[7] * 3] * 2
    assert capture.to_mono8(np.full((2, 3, 4), 100, np.uint8)).shape == (2, 3)
    assert capture.to_mono8(np.full((2, 2), 0x1234, np.uint16))[0, 0] == 0x12
    with pytest.raises(capture.ReadError):
        capture.to_mono8(np.zeros((2, 2), np.float32))


class _LiveSource(capture.FrameSource):
    """A fake camera producing frames as fast as asked; every third read fails."""

    live = True

    def __init__(self, n):
        super().__init__(CaptureConfig(source='fake'))
        self.n = n
        self.reads = 0

    def read(self):
        self.reads += 1
        if self.reads > self.n:
            return None
        if self.reads % 3 == 0:
            raise capture.ReadError('glitch')
        return np.full((2, 2), self.reads, np.uint8)


def test_grabber_live_drops_old_frames_and_counts_errors():
    """A live source nobody reads: frames are replaced (dropped), errors counted, newest kept."""
    g = Grabber(_LiveSource(30), error_backoff_s=0.0).start()
    assert g.finished.wait(5.0)
    assert g.read_errors == 10 and g.captured == 20
    assert g.dropped == g.captured - 1
    newest = g.take()
    assert int(newest.pixels[0, 0]) == 29 and newest.index == 19
    assert g.take() is None
    g.stop()


def test_grabber_file_source_loses_nothing(tmp_path):
    """A file source waits for its consumer: every frame arrives once, in order."""
    levels = [10, 60, 110, 160, 210]
    g = Grabber(open_source(CaptureConfig(source=str(_folder(tmp_path, levels))))).start()
    got = []
    while len(got) < len(levels):
        frame = g.take(timeout=2.0)
        assert frame is not None
        got.append(int(frame.pixels[0, 0]))
        time.sleep(0.01)
    assert got == [_mono(v) for v in levels] and g.dropped == 0
    assert g.finished.wait(2.0)
    g.stop()


def test_latest_slot_and_worker():
    """The slot keeps the newest item; the worker processes the newest and survives errors."""
    slot = LatestSlot()
    assert slot.put(1) is False and slot.put(2) is True and slot.get() == 2
    assert slot.get() is None and slot.dropped == 1
    done = []
    gate = threading.Event()
    busy = threading.Event()

    def process(item):
        busy.set()
        gate.wait(30.0)
        if item == 'bad':
            raise ValueError('bad item')
        done.append(item)

    errors = []
    w = LatestWorker(process, on_error=lambda exc, item: errors.append(str(exc))).start()
    w.submit('bad')
    assert busy.wait(30.0)   # the worker now blocks on 'bad'
    for item in ('a', 'b', 'c'):
        w.submit(item)       # 'a' and 'b' are replaced while it is busy
    gate.set()
    deadline = time.monotonic() + 5.0
    while not done and time.monotonic() < deadline:
        time.sleep(0.01)
    w.stop()
    assert done == ['c'] and errors == ['bad item'] and w.dropped == 2

"""The one rule that turns any camera frame into the training camera's view, ROS-free.

The model was trained on the simulator's camera (sim/camera.py ``CameraConfig``): 640x480
mono8, a pinhole with an 87 deg horizontal field of view (focal 337.2 px) whose principal point
is at column 320, row 190. The preprocessing crop (sensors/preprocess.py, rows 70-310, columns
100-540) is centred on that principal point, so what the model sees is a window of 66.2 x 39.2
deg around the optical axis.

A real camera's frame becomes that view in three steps, the same in the monet node,
``build-dataset`` and the evaluator:

1. **Pixels** (``image_pixels``, ``decode_compressed``): a sensor_msgs/Image in mono8, mono16
   (the top 8 bits), rgb8, bgr8, rgba8, bgra8, yuv422 (UYVY), yuv422_yuy2 (YUYV) or an 8-bit
   bayer pattern, or a sensor_msgs/CompressedImage (jpeg, png), as an (H, W) or (H, W, C) array.
2. **Grey** (``to_grey``): ITU-R 601 luma (OpenCV's ``cvtColor``), as the D435i's infrared
   stream would see brightness; bayer through OpenCV's demosaic, YUV by its Y plane.
3. **Field of view** (``to_training_view``): with the source's pinhole intrinsics
   (``Intrinsics``: from its CameraInfo, or from a horizontal field of view), each training
   pixel is mapped through the two optical axes: source = principal point + (training -
   principal point) * f_source / f_training. The source window that covers the training frame
   is cropped and resized (INTER_AREA when shrinking), and the part of the training frame the
   source cannot see is filled by repeating its edge pixels; ``coverage`` says how much of the
   model's crop the source really covers, so a caller can warn.

Fields of view (the D435i datasheet, Intel, 2020, gives 87 x 58 deg for the infrared streams in
16:9 modes and 69 x 42 deg for colour; with square pixels 848x480 is 87 x 56.5 deg):

| stream | size | horizontal x vertical | source window -> training view | crop covered |
| --- | --- | --- | --- | --- |
| training camera (simulator) | 640x480 | 87.0 x 70.1 deg (principal row 190) | itself | 100% |
| D435i infra1 / infra2 | 848x480 | 87.0 x 56.5 deg | whole frame -> rows 9-371 | 100% |
| D435i colour | 1280x720 | 69.0 x 42.3 deg | x 2-1278 -> x 89-551, rows 60-320 | 100% |

Both D435i streams cover the model's whole crop; the training view's edges outside them (which
preprocessing crops away) are repeated edge pixels.
A frame already of the training camera's size with the training intrinsics is passed through
untouched (no copy).

**Straight to the model's crop** (``to_model_crop``, ``CameraInput.model_crop_from_image`` /
``model_crop_from_compressed``: the monet node's path, docs/performance.md "Three camera
forms"). The training view is only ever cropped (rows 70-310, columns 100-540) and resized to
the model's input, so the source window under that crop is resized once, straight to the
model's input, instead of twice (source -> 640x480 view -> crop). A colour frame is turned grey
only inside that window, and a JPEG is decoded at 1/2, 1/4 or 1/8 of its size (libjpeg's DCT
scaling) while the window is still at least the model's input in both directions. A source
that covers less than the whole crop goes the two-step way, so its repeated edges stay as
they are.
"""
from dataclasses import dataclass
import math

import cv2
import numpy as np

from monet_ros.sensors.preprocess import PreprocessConfig

# Channels per pixel and the OpenCV grey conversion of each raw encoding (None: already grey).
_ENCODINGS = {
    'mono8': (1, np.uint8, None),
    '8UC1': (1, np.uint8, None),
    'mono16': (1, np.uint16, None),
    '16UC1': (1, np.uint16, None),
    'rgb8': (3, np.uint8, cv2.COLOR_RGB2GRAY),
    'bgr8': (3, np.uint8, cv2.COLOR_BGR2GRAY),
    '8UC3': (3, np.uint8, cv2.COLOR_BGR2GRAY),
    'rgba8': (4, np.uint8, cv2.COLOR_RGBA2GRAY),
    'bgra8': (4, np.uint8, cv2.COLOR_BGRA2GRAY),
    # ROS 'yuv422' is UYVY (sensor_msgs/image_encodings.hpp); 'yuv422_yuy2' is YUYV.
    'yuv422': (2, np.uint8, cv2.COLOR_YUV2GRAY_UYVY),
    'yuv422_yuy2': (2, np.uint8, cv2.COLOR_YUV2GRAY_YUYV),
    # OpenCV names a bayer pattern by its 2x2 block's first row: ROS 'rggb' is BayerRGGB.
    'bayer_rggb8': (1, np.uint8, cv2.COLOR_BayerRGGB2GRAY),
    'bayer_bggr8': (1, np.uint8, cv2.COLOR_BayerBGGR2GRAY),
    'bayer_gbrg8': (1, np.uint8, cv2.COLOR_BayerGBRG2GRAY),
    'bayer_grbg8': (1, np.uint8, cv2.COLOR_BayerGRBG2GRAY),
}
ENCODINGS = tuple(_ENCODINGS)
COMPRESSED_FORMATS = ('jpeg', 'png')


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: image size and focal lengths / principal point in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        if self.width < 2 or self.height < 2:
            raise ValueError(f'camera size must be at least 2x2, got {self.width}x{self.height}')
        if not (math.isfinite(self.fx) and math.isfinite(self.fy) and self.fx > 0
                and self.fy > 0):
            raise ValueError(f'focal lengths must be finite and > 0, got {self.fx}, {self.fy}')
        if not (math.isfinite(self.cx) and math.isfinite(self.cy)):
            raise ValueError('principal point must be finite')

    @classmethod
    def from_hfov(cls, width, height, hfov_deg, *, cy=None):
        """Return a camera of ``hfov_deg`` horizontal field of view, square pixels, centred."""
        if not 0 < hfov_deg < 180:
            raise ValueError(f'horizontal field of view must be in (0, 180) deg, got {hfov_deg}')
        f = 0.5 * width / math.tan(math.radians(0.5 * hfov_deg))
        return cls(int(width), int(height), f, f, 0.5 * width, 0.5 * height if cy is None
                   else float(cy))

    @classmethod
    def from_camera_info(cls, width, height, k):
        """Return the camera of a sensor_msgs/CameraInfo's size and K (row-major 3x3)."""
        k = [float(v) for v in k]
        if len(k) != 9 or k[0] <= 0 or k[4] <= 0:
            raise ValueError(f'CameraInfo K must hold fx > 0 and fy > 0, got {k}')
        return cls(int(width), int(height), k[0], k[4], k[2], k[5])

    def hfov_deg(self):
        """Horizontal field of view, degrees."""
        return math.degrees(2 * math.atan(0.5 * self.width / self.fx))

    def vfov_deg(self):
        """Vertical field of view, degrees."""
        return math.degrees(2 * math.atan(0.5 * self.height / self.fy))


# The training camera: the simulator renders with these (sim/camera.py ``CameraConfig``).
TRAINING_WIDTH, TRAINING_HEIGHT = 640, 480
TRAINING_HFOV_DEG = 87.0        # the D435i infrared stream's
TRAINING_PRINCIPAL_ROW = 190.0  # the middle of the preprocessing crop (rows 70-310)


def training_intrinsics():
    """Return the simulator camera the model was trained on."""
    return Intrinsics.from_hfov(TRAINING_WIDTH, TRAINING_HEIGHT, TRAINING_HFOV_DEG,
                                cy=TRAINING_PRINCIPAL_ROW)


# D435i streams by (kind, width, height), for a frame that comes without CameraInfo: the
# horizontal field of view, degrees (the datasheet figures above). 640x480 mono is not here:
# it is the training camera's own size, and what the simulator publishes.
D435I_HFOV_DEG = {('mono', 848, 480): 87.0, ('mono', 1280, 720): 87.0,
                  ('colour', 1280, 720): 69.0, ('colour', 848, 480): 69.0,
                  ('colour', 1920, 1080): 69.0, ('colour', 640, 360): 69.0}


def encoding_kind(encoding):
    """Return 'mono' for a single-channel encoding (infrared), else 'colour'."""
    return 'mono' if encoding in ('mono8', '8UC1', 'mono16', '16UC1') else 'colour'


def default_intrinsics(kind, width, height):
    """Intrinsics for a frame without CameraInfo: the training camera's, a D435i stream's, or None.

    ``kind`` is 'mono', 'colour' or 'compressed' (a compressed frame's kind is not known, so
    only its size decides, and only where that size names one D435i stream).
    """
    train = training_intrinsics()
    if kind in ('mono', 'compressed') and (width, height) == (train.width, train.height):
        return train
    kinds = ('mono', 'colour') if kind == 'compressed' else (kind,)
    found = {D435I_HFOV_DEG[(k, width, height)] for k in kinds
             if (k, width, height) in D435I_HFOV_DEG}
    if len(found) != 1:
        return None
    return Intrinsics.from_hfov(width, height, found.pop())


def image_pixels(encoding, height, width, step, data):
    """Return an Image's pixels as (H, W) or (H, W, C) of its dtype, validated (a view).

    A wrong encoding, a step shorter than a row, or a data length other than step * height is
    a ValueError; mono16 data is read little-endian unless the caller byte-swaps first.
    """
    if encoding not in _ENCODINGS:
        raise ValueError(f'unsupported image encoding {encoding!r} (supported: '
                         f'{", ".join(ENCODINGS)})')
    channels, dtype, _ = _ENCODINGS[encoding]
    height, width, step = int(height), int(width), int(step)
    if height < 1 or width < 1:
        raise ValueError(f'image is {height}x{width}')
    itemsize = np.dtype(dtype).itemsize
    row = width * channels * itemsize
    if encoding.startswith('yuv422') and width % 2:
        raise ValueError(f'{encoding} needs an even width, got {width}')
    if step < row:
        raise ValueError(f'image step {step} is shorter than a row ({row} bytes)')
    raw = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else (
        np.asarray(data, dtype=np.uint8).reshape(-1))
    if raw.size != step * height:
        raise ValueError(f'image data has {raw.size} bytes, expected step*height = '
                         f'{step * height}')
    rows = raw.reshape(height, step)[:, :row]  # (H * step,) -> (H, W * C * itemsize)
    if itemsize > 1:
        rows = np.ascontiguousarray(rows).view(dtype)  # bytes -> (H, W * C) of dtype
    return rows.reshape(height, width, channels) if channels > 1 else rows.reshape(
        height, width)


def to_grey(pixels, encoding):
    """Return (H, W) uint8 grey from ``image_pixels``' array of ``encoding``."""
    channels, dtype, code = _ENCODINGS[encoding]
    if dtype == np.uint16:
        return (pixels >> 8).astype(np.uint8)  # the top 8 bits: mono16 infrared, as mono8
    if code is None:
        return pixels
    if encoding.startswith('yuv422'):
        pixels = np.ascontiguousarray(pixels)  # (H, W, 2) as OpenCV's packed 4:2:2 wants
    return cv2.cvtColor(pixels, code)


def _compressed_buffer(data):
    if isinstance(data, np.ndarray):
        buf = np.asarray(data, dtype=np.uint8).reshape(-1)
    else:
        try:
            buf = np.frombuffer(data, dtype=np.uint8)    # bytes, array.array: no copy
        except TypeError:
            buf = np.frombuffer(bytes(data), dtype=np.uint8)
    if buf.size == 0:
        raise ValueError('compressed image has no data')
    return buf


def decode_compressed(fmt, data):
    """Return (H, W) uint8 grey from a CompressedImage's ``format`` and ``data`` (jpeg, png).

    image_transport writes ``format`` as 'jpeg', 'png', or 'bgr8; jpeg compressed bgr8'; the
    codec is the word before 'compressed' (or the whole text). Depth formats are refused.
    """
    codec = compressed_codec(fmt)
    buf = _compressed_buffer(data)
    grey = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise ValueError(f'compressed image ({codec}, {buf.size} bytes) could not be decoded')
    return grey


def _jpeg_size(buf):
    """Return (width, height) from a JPEG's start-of-frame marker, or None."""
    data = memoryview(buf)
    n, i = len(data), 2
    if n < 4 or data[0] != 0xFF or data[1] != 0xD8:
        return None
    while i + 9 < n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:      # fill byte
            i += 1
            continue
        length = (data[i + 2] << 8) | data[i + 3]
        # SOF0-SOF15, without DHT (C4), JPG (C8) and DAC (CC).
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height = (data[i + 5] << 8) | data[i + 6]
            width = (data[i + 7] << 8) | data[i + 8]
            return width, height
        i += 2 + length
    return None


def compressed_codec(fmt):
    """Return the codec ('jpeg', 'png') of a CompressedImage ``format``; ValueError if none."""
    text = str(fmt).strip().lower()
    if 'compresseddepth' in text.replace(' ', ''):
        raise ValueError(f'compressed image format {fmt!r} is a depth image, not a camera frame')
    codec = text
    if ';' in text:
        codec = text.split(';', 1)[1].strip().split(' ', 1)[0]
    codec = {'jpg': 'jpeg'}.get(codec, codec)
    if codec not in COMPRESSED_FORMATS:
        raise ValueError(f'unsupported compressed image format {fmt!r} (supported: '
                         f'{", ".join(COMPRESSED_FORMATS)})')
    return codec


def compressed_kind(fmt):
    """Return the kind ('mono', 'colour') a CompressedImage ``format`` names, or 'compressed'.

    image_transport's compressed plugin writes the raw encoding first ('rgb8; jpeg compressed
    bgr8'); a bare 'jpeg' says nothing about the stream.
    """
    text = str(fmt).strip()
    if ';' not in text:
        return 'compressed'
    encoding = text.split(';', 1)[0].strip()
    return encoding_kind(encoding) if encoding in _ENCODINGS else 'compressed'


def _span(n_target, c_target, n_source, c_source, scale):
    """Training-pixel range [t0, t1) whose source window lies inside the source, and that window.

    Returns (t0, t1, s0, s1) with integer training bounds and integer source bounds.
    """
    lo = c_target - c_source / scale
    hi = c_target + (n_source - c_source) / scale
    t0, t1 = max(0, int(math.ceil(lo - 1e-6))), min(n_target, int(math.floor(hi + 1e-6)))
    s0 = int(round(c_source + (t0 - c_target) * scale))
    s1 = int(round(c_source + (t1 - c_target) * scale))
    return t0, t1, max(0, s0), min(n_source, s1)


@dataclass(frozen=True)
class ViewMap:
    """How a source camera's frame becomes the training view (computed once per camera)."""

    source: Intrinsics
    target: Intrinsics
    identity: bool
    cols: tuple     # (t0, t1, s0, s1) along x
    rows: tuple     # (t0, t1, s0, s1) along y
    coverage: float  # share of the model's crop the source sees, 0..1

    def describe(self):
        """One line for a log: the source's field of view and what the rule does with it."""
        s = self.source
        if self.identity:
            return f'{s.width}x{s.height}: the training camera itself, passed through'
        x0, x1, u0, u1 = self.cols
        y0, y1, v0, v1 = self.rows
        return (f'{s.width}x{s.height} at {s.hfov_deg():.1f} x {s.vfov_deg():.1f} deg: source '
                f'window x {u0}-{u1}, y {v0}-{v1} -> training view x {x0}-{x1}, y {y0}-{y1}; '
                f"it covers {100 * self.coverage:.0f}% of the model's crop")


def view_map(source, target=None, preprocess=PreprocessConfig()):
    """Return the ViewMap from ``source`` intrinsics to the training camera ``target``."""
    target = training_intrinsics() if target is None else target
    same = (source.width, source.height) == (target.width, target.height) and all(
        abs(a - b) < 1e-3 for a, b in ((source.fx, target.fx), (source.fy, target.fy),
                                       (source.cx, target.cx), (source.cy, target.cy)))
    sx, sy = source.fx / target.fx, source.fy / target.fy
    cols = _span(target.width, target.cx, source.width, source.cx, sx)
    rows = _span(target.height, target.cy, source.height, source.cy, sy)
    # Coverage of the crop window (in training pixels) by the covered span.
    cx0, cx1 = preprocess.crop_x, preprocess.crop_x + preprocess.crop_width
    cy0, cy1 = preprocess.crop_y, preprocess.crop_y + preprocess.crop_height
    wide = max(0, min(cols[1], cx1) - max(cols[0], cx0)) / (cx1 - cx0)
    tall = max(0, min(rows[1], cy1) - max(rows[0], cy0)) / (cy1 - cy0)
    return ViewMap(source, target, same, cols, rows, wide * tall)


def to_training_view(grey, vmap):
    """Return the (target.height, target.width) uint8 training view of a grey source frame."""
    src = vmap.source
    if grey.shape != (src.height, src.width):
        raise ValueError(f'frame is {grey.shape[0]}x{grey.shape[1]} (HxW), the camera '
                         f'{src.height}x{src.width}')
    if vmap.identity:
        return grey
    x0, x1, u0, u1 = vmap.cols
    y0, y1, v0, v1 = vmap.rows
    if x1 <= x0 or y1 <= y0 or u1 <= u0 or v1 <= v0:
        raise ValueError(f'the camera ({vmap.describe()}) sees none of the training view')
    window = grey[v0:v1, u0:u1]
    shrink = (u1 - u0) > (x1 - x0)
    fitted = cv2.resize(window, (x1 - x0, y1 - y0),
                        interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    tw, th = vmap.target.width, vmap.target.height
    if (x0, y0, x1, y1) == (0, 0, tw, th):
        return fitted
    # Outside what the source sees: its edge pixels repeated (no black band for the model).
    return cv2.copyMakeBorder(fitted, y0, th - y1, x0, tw - x1, cv2.BORDER_REPLICATE)


def crop_window(vmap, preprocess=PreprocessConfig()):
    """Return the source window (u0, u1, v0, v1), source pixels, under the model's crop."""
    s, t = vmap.source, vmap.target
    sx, sy = s.fx / t.fx, s.fy / t.fy
    x0, y0 = preprocess.crop_x, preprocess.crop_y
    x1, y1 = x0 + preprocess.crop_width, y0 + preprocess.crop_height
    return (s.cx + (x0 - t.cx) * sx, s.cx + (x1 - t.cx) * sx,
            s.cy + (y0 - t.cy) * sy, s.cy + (y1 - t.cy) * sy)


def _window(vmap, preprocess, scale_x=1.0, scale_y=1.0):
    u0, u1, v0, v1 = crop_window(vmap, preprocess)
    return (int(round(u0 * scale_x)), int(round(u1 * scale_x)), int(round(v0 * scale_y)),
            int(round(v1 * scale_y)))


def _direct(vmap):
    # The one-resize path needs a source that covers the whole crop (else: repeated edges).
    return not vmap.identity and vmap.coverage >= 0.999


def _crop_resize(grey, preprocess):
    """Return the model's crop of a training view, resized (preprocess_image's steps)."""
    x, y = preprocess.crop_x, preprocess.crop_y
    crop = grey[y:y + preprocess.crop_height, x:x + preprocess.crop_width]
    side = preprocess.output_size
    return cv2.resize(crop, (side, side), interpolation=cv2.INTER_AREA)


def _area_to(grey, side):
    """Resize ``grey`` to (side, side) by area: halvings first, then one INTER_AREA.

    A halving is OpenCV's fast integer INTER_AREA (a 2x2 mean), taken while both sides stay at
    least twice ``side``.

    OpenCV's INTER_AREA at a non-integer factor costs by the source's size: a 1216x662 window
    straight to 224x224 took 6.9 ms here, a halving and then the rest 1.3 ms (AMD EPYC, one
    thread; docs/performance.md "Three camera forms").
    """
    while min(grey.shape[0], grey.shape[1]) >= 2 * side:
        h, w = grey.shape[0] // 2 * 2, grey.shape[1] // 2 * 2
        grey = cv2.resize(grey[:h, :w], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return cv2.resize(grey, (side, side), interpolation=cv2.INTER_AREA)


def to_model_crop(pixels, encoding, vmap, preprocess=PreprocessConfig()):
    """Return the (S, S) uint8 model crop of ``image_pixels``' array, resized once.

    The source window under the model's crop is resized straight to the model's input; a
    colour frame is turned grey only inside it. The training camera itself, and a source that
    covers less than the whole crop, take the two-step rule (``to_training_view``, then the
    crop), as ``preprocess_image`` would.
    """
    src = vmap.source
    if pixels.shape[:2] != (src.height, src.width):
        raise ValueError(f'frame is {pixels.shape[0]}x{pixels.shape[1]} (HxW), the camera '
                         f'{src.height}x{src.width}')
    if not _direct(vmap):
        return _crop_resize(to_training_view(to_grey(pixels, encoding), vmap), preprocess)
    u0, u1, v0, v1 = _window(vmap, preprocess)
    if encoding in _WINDOW_FIRST:
        grey = to_grey(pixels[v0:v1, u0:u1], encoding)   # per-pixel: commutes with the crop
    else:
        grey = to_grey(pixels, encoding)[v0:v1, u0:u1]
    return _area_to(grey, preprocess.output_size)


# Encodings whose grey conversion is per pixel (no 4:2:2 pairs, no bayer blocks, no mono16
# shift to a new array): converted inside the crop window only.
_WINDOW_FIRST = ('mono8', '8UC1', 'rgb8', 'bgr8', '8UC3', 'rgba8', 'bgra8')
# libjpeg's DCT scaling (OpenCV IMREAD_REDUCED_GRAYSCALE_n), largest first.
_JPEG_REDUCED = ((8, cv2.IMREAD_REDUCED_GRAYSCALE_8), (4, cv2.IMREAD_REDUCED_GRAYSCALE_4),
                 (2, cv2.IMREAD_REDUCED_GRAYSCALE_2))


class CameraInput:
    """Frames of one camera stream -> training views, the ViewMap kept per intrinsics.

    ``intrinsics`` (an Intrinsics, a callable of (kind, width, height) returning one, or None
    for ``default_intrinsics``) says what the source camera is; a frame whose intrinsics
    cannot be found is a ValueError that says which setting gives them.
    """

    def __init__(self, intrinsics=None, target=None):
        self._intrinsics = intrinsics
        self._target = training_intrinsics() if target is None else target
        self._maps = {}
        self.last_view_map = None  # the ViewMap of the last frame converted

    def _view_map(self, kind, width, height):
        # The source is looked up every frame (a CameraInfo may arrive after the first frames);
        # the mapping is computed once per source camera.
        source = self._intrinsics
        if callable(source):
            source = source(kind, width, height)
        elif source is None:
            source = default_intrinsics(kind, width, height)
        if source is None:
            raise ValueError(
                f'no field of view known for a {width}x{height} {kind} frame: publish its '
                'CameraInfo or set camera_hfov_deg')
        if (source.width, source.height) != (width, height):
            raise ValueError(f'frame is {width}x{height} but its camera info says '
                             f'{source.width}x{source.height}')
        vmap = self._maps.get(source)
        if vmap is None:
            vmap = self._maps[source] = view_map(source, self._target)
        self.last_view_map = vmap
        return vmap

    def view_map_for(self, kind, width, height):
        """Return the ViewMap used for frames of this kind and size (for a start-up log)."""
        return self._view_map(kind, width, height)

    def from_image(self, encoding, height, width, step, data):
        """Return the training view of a raw Image's fields."""
        pixels = image_pixels(encoding, height, width, step, data)
        grey = to_grey(pixels, encoding)
        return to_training_view(grey, self._view_map(encoding_kind(encoding), width, height))

    def from_compressed(self, fmt, data):
        """Return the training view of a CompressedImage's fields."""
        grey = decode_compressed(fmt, data)
        height, width = grey.shape
        return to_training_view(grey, self._view_map(compressed_kind(fmt), width, height))

    def model_crop_from_image(self, encoding, height, width, step, data,
                              preprocess=PreprocessConfig()):
        """Return the (S, S) uint8 model crop of a raw Image's fields (``to_model_crop``)."""
        pixels = image_pixels(encoding, height, width, step, data)
        vmap = self._view_map(encoding_kind(encoding), int(width), int(height))
        return to_model_crop(pixels, encoding, vmap, preprocess)

    def model_crop_from_compressed(self, fmt, data, preprocess=PreprocessConfig()):
        """Return the (S, S) uint8 model crop of a CompressedImage's fields.

        A JPEG is decoded at the smallest libjpeg scale (1/8, 1/4, 1/2) at which the window
        under the model's crop is still at least the model's input in both directions.
        """
        codec = compressed_codec(fmt)
        buf = _compressed_buffer(data)
        size = _jpeg_size(buf) if codec == 'jpeg' else None
        if size is not None:
            vmap = self._view_map(compressed_kind(fmt), *size)
            if _direct(vmap):
                u0, u1, v0, v1 = crop_window(vmap, preprocess)
                side = preprocess.output_size
                for factor, flag in _JPEG_REDUCED:
                    if min(u1 - u0, v1 - v0) / factor >= side:
                        grey = cv2.imdecode(buf, flag)
                        if grey is None:
                            break
                        h, w = grey.shape
                        x0, x1, y0, y1 = _window(vmap, preprocess, w / size[0], h / size[1])
                        return _area_to(grey[y0:y1, x0:x1], side)
        grey = decode_compressed(fmt, buf)
        height, width = grey.shape
        vmap = self._view_map(compressed_kind(fmt), width, height)
        return to_model_crop(grey, 'mono8', vmap, preprocess)


IMAGE = 'sensor_msgs/msg/Image'
COMPRESSED_IMAGE = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)


def camera_info_topic(image_topic):
    """Return the CameraInfo topic beside an image topic, as image_transport names them.

    ``/camera/camera/color/image_raw`` and ``.../image_raw/compressed`` both give
    ``/camera/camera/color/camera_info``.
    """
    topic = str(image_topic).rstrip('/')
    for suffix in ('/compressed', '/compressedDepth', '/theora'):
        if topic.endswith(suffix):
            topic = topic[:-len(suffix)]
            break
    parent = topic.rsplit('/', 1)[0] if '/' in topic else ''
    return f'{parent}/camera_info'


def intrinsics_for(hfov_deg=0.0, camera_info=None):
    """Return how CameraInput finds a source camera from the settings users give.

    ``hfov_deg`` > 0 wins (a centred pinhole of that field of view at the frame's size); else
    ``camera_info`` (an Intrinsics from the stream's CameraInfo) where given; else None, which
    CameraInput reads as ``default_intrinsics`` (the training camera, or a D435i stream).
    """
    if hfov_deg and hfov_deg > 0:
        return lambda kind, width, height: Intrinsics.from_hfov(width, height, hfov_deg)
    return camera_info

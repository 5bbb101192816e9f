"""The camera as a node subscribes it: image_transport, CameraInfo, and the one camera rule.

``CameraFeed`` subscribes ``camera/image_raw`` (sensor_msgs/Image) or, with transport
'compressed', ``camera/image_raw/compressed`` (sensor_msgs/CompressedImage), as image_transport
names them, plus the stream's sensor_msgs/CameraInfo, and turns a frame into the training
camera's 640x480 mono8 view by sensors/camera_input.py (``training_view``), or straight into the
model's crop (``model_crop``: the monet node's path). The monet node and the interpreter's
live view share it, so both see the frame the same way.

The source camera's field of view: ``hfov_deg`` when set, else the latest CameraInfo of the
frame's size, else the frame's size (640x480: the training camera; a D435i stream's size: that
stream's). The mapping is logged once per camera geometry, with a WARN when the camera sees
less than the model's whole crop.

With ``inputs`` (nodes/input_watch.py) the image topic is watched as input ``camera``: absent,
published as the other image type (a CompressedImage under camera/image_raw: the line says
which image_transport and remap take it), or refused (the node reports verdicts on
``feed.input``); the CameraInfo topic is watched for its type only (it is optional).
"""
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from monet_ros import topics
from monet_ros.nodes import qos
from monet_ros.nodes.input_watch import type_name
from monet_ros.sensors import camera_input

IMAGE_TOPIC = topics.CAMERA
TRANSPORTS = ('raw', 'compressed')
DEFAULT_CAMERA_INFO_TOPIC = topics.CAMERA_INFO


class CameraFeed:
    """Camera subscriptions of ``node``; ``training_view(msg)`` -> (480, 640) uint8."""

    def __init__(self, node, callback, *, transport='raw', camera_info_topic='',
                 hfov_deg=0.0, diagnostics=None, inputs=None):
        if transport not in TRANSPORTS:
            raise ValueError(f'image_transport {transport!r}: choose one of '
                             f'{", ".join(TRANSPORTS)}')
        self._node = node
        self._diag = diagnostics
        self.transport = transport
        self._hfov_deg = float(hfov_deg)
        self._camera_info = None
        self._camera = camera_input.CameraInput(self._source_intrinsics)
        self._views_logged = set()
        # What a frame of the other image type needs, for the wrong-type line.
        if transport == 'compressed':
            msg_type, topic = CompressedImage, topics.CAMERA_COMPRESSED
            hints = {type_name(Image): "set image_transport to 'raw' (and remap "
                                       f'{IMAGE_TOPIC} to this topic)'}
        else:
            msg_type, topic = Image, IMAGE_TOPIC
            hints = {type_name(CompressedImage): "set image_transport to 'compressed' and "
                                                 f'remap {topics.CAMERA_COMPRESSED} to this topic'}
        # The watched input the node reports verdicts on (accepted/refused), or None.
        self.input = None
        if inputs is None:
            self.subscription = node.create_subscription(msg_type, topic, callback, qos.SENSOR)
        else:
            self.subscription = inputs.subscribe('camera', msg_type, topic, callback,
                                                 qos.SENSOR, hints=hints)
            self.input = inputs['camera']
        self._info_sub = None
        if camera_info_topic and not self._hfov_deg:
            args = (CameraInfo, camera_info_topic, self._on_camera_info, qos.SENSOR)
            # Optional (hfov or the frame size stand in), so watched for its type only.
            self._info_sub = (node.create_subscription(*args) if inputs is None
                              else inputs.subscribe('camera_info', *args, absent_s=None))
        self._info_in = None if inputs is None or self._info_sub is None \
            else inputs['camera_info']
        if diagnostics is not None:
            diagnostics.set('camera_view', 'no frame yet')
            diagnostics.set('camera_info', 'none received' if self._info_sub else 'not used')
            diagnostics.set('image_transport', transport)

    @property
    def topic_name(self):
        """The resolved image topic."""
        return self.subscription.topic_name

    def _on_camera_info(self, msg):
        try:
            info = camera_input.Intrinsics.from_camera_info(msg.width, msg.height, msg.k)
        except ValueError as exc:
            if self._info_in is not None:
                self._info_in.refused('invalid', str(exc))
            if self._diag is not None:
                # Watched: the watch logs the first refusal and a lasting episode.
                self._diag.problem(f'{self._info_sub.topic_name}: {exc}',
                                   log=self._info_in is None)
            return
        if self._info_in is not None:
            self._info_in.accepted()
        if info != self._camera_info and self._diag is not None:
            self._diag.set('camera_info', f'{info.width}x{info.height} fx {info.fx:.1f} fy '
                                          f'{info.fy:.1f} cx {info.cx:.1f} cy {info.cy:.1f}')
        # Read from a worker thread: one reference swap, never a half-built object.
        self._camera_info = info

    def _source_intrinsics(self, kind, width, height):
        if self._hfov_deg > 0:
            return camera_input.Intrinsics.from_hfov(width, height, self._hfov_deg)
        info = self._camera_info
        if info is not None and (info.width, info.height) == (width, height):
            return info
        return camera_input.default_intrinsics(kind, width, height)

    def training_view(self, msg):
        """Return a frame message as the training camera's view; ValueError if it cannot be."""
        if self.transport == 'compressed':
            view = self._camera.from_compressed(msg.format, msg.data)
        else:
            view = self._camera.from_image(msg.encoding, msg.height, msg.width, msg.step,
                                           msg.data)
        self._log_view()
        return view

    def model_crop(self, msg, preprocess):
        """Return a frame message as the model's (S, S) uint8 crop, resized once.

        The same camera rule as ``training_view`` then the crop (sensors/camera_input.py,
        ``to_model_crop``), without the 640x480 view in between; ValueError if it cannot be.
        """
        if self.transport == 'compressed':
            crop = self._camera.model_crop_from_compressed(msg.format, msg.data, preprocess)
        else:
            crop = self._camera.model_crop_from_image(msg.encoding, msg.height, msg.width,
                                                      msg.step, msg.data, preprocess)
        self._log_view()
        return crop

    def _log_view(self):
        vmap = self._camera.last_view_map
        if vmap not in self._views_logged:
            self._views_logged.add(vmap)
            text = f'{self.topic_name}: {vmap.describe()}'
            if self._diag is not None:
                self._diag.set('camera_view', text)
            if vmap.coverage < 0.999:
                self._node.get_logger().warning(
                    text + ': the model sees the rest as repeated edge pixels; a wider camera '
                    'gives it its trained view')
            else:
                self._node.get_logger().info(text)

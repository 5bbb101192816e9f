"""The inference node: camera frame + topology map -> command, latent decision and saliency.

Thin glue over ``monet_ros.model.inference`` (Policy, MapBuffer); the network runs in one
worker thread (``handoff.LatestWorker``) on the newest frame, so callbacks never wait for it.

/monet/model_sha256 (std_msgs/String, latched) announces the SHA-256 of the checkpoint the
running model comes from: the .pt file's own, or for an ONNX export the checkpoint SHA-256 its
metadata records (the shipped monet_ref.onnx records monet_ref.pt's, which the shipped decoder
is bound to); an export without that record announces its own file hash. The interpreter
publishes decisions only for a decoder fitted on that checkpoint.

/monet/latent_decision carries the camera frame's stamp as a second layout dimension, label
``stamp=<sec>.<nanosec, 9 digits>``, size 0 (``stamps.stamp_dimension``); dim[0] and the
data are as before.

When the node clock jumps back (/clock of a looped replay) the buffered topology maps are
cleared, with one WARN line (nodes/clock_jump.py).

Camera input (nodes/camera_feed.py over sensors/camera_input.py, the one rule that the node,
build-dataset and the evaluator share): ``image_transport`` 'raw' takes sensor_msgs/Image on
camera/image_raw in any encoding a driver publishes (mono8, mono16, rgb8, bgr8, rgba8, bgra8,
yuv422, bayer), 'compressed' takes sensor_msgs/CompressedImage (jpeg, png) on
camera/image_raw/compressed, as image_transport names them; frames of any size are turned into
the training camera's view by their field of view. The field of view comes from
``camera_hfov_deg`` when set, else from the sensor_msgs/CameraInfo on ``camera_info_topic``
(realsense-ros publishes one beside every stream), else from the frame's size (the training
camera's 640x480, or a D435i stream). The mapping is logged once per camera (and shown as
``camera_view`` on /diagnostics), with a WARN when the camera sees less than the model's whole
crop.

Inputs are watched (nodes/input_watch.py): the camera (``camera``) and the topology map
(``topology_map``) each say in one ERROR line and on /diagnostics when they are absent for 5 s,
published as another type (a CompressedImage under camera/image_raw), or refused frame after
frame for 5 s (counted as ``camera_refused_<reason>``, reason rejected, stale or no_map, and
``topology_map_refused_rejected``); a frame counts as accepted when it gives a command.

With ``model_path`` reference (or a folder of exports of one model) and ``backend`` auto the
node runs the export measured fastest on this machine among those whose actions agree with fp32
(``model/backend_choice.py``, cached per machine); one INFO line gives every candidate's
figures and /diagnostics ``backend_choice`` the chosen one.

With ``realtime_priority`` every thread of the node (the middleware's, the executor, the
inference worker) runs on SCHED_FIFO at that priority (nodes/priority.py; ``up robot`` sets
it); a system that refuses it leaves the node on the normal scheduler with one WARN.

With ``trace_file`` the node records, per camera stamp, the frame's arrival, the command's
publication and any refusal (nodes/trace.py, for monet-ros bench).
"""
from dataclasses import dataclass, field
import sys
import time

from geometry_msgs.msg import TwistStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, String

from monet_ros import reference, topics
from monet_ros.handoff import LatestWorker
from monet_ros.interpret.saliency import saliency_mono8
from monet_ros.model import backend_choice
from monet_ros.model.inference import BACKENDS, MapBuffer, Policy, PolicyError
from monet_ros.navigation.topology_map import to_model_input as map_to_model_input
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.camera_feed import CameraFeed, DEFAULT_CAMERA_INFO_TOPIC
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.priority import realtime_priority_field, take_realtime_priority
from monet_ros.nodes.runner import interruptible, spin_node, StartupError
from monet_ros.nodes.stamps import stamp_dimension
from monet_ros.nodes.trace import Trace
from monet_ros.sensors import camera_input
from monet_ros.sensors.preprocess import to_model_range

MAP_TOPIC = topics.MAP
COMMAND_TOPIC = topics.COMMAND
LATENT_TOPIC = topics.LATENT
SALIENCY_TOPIC = topics.SALIENCY
MODEL_SHA_TOPIC = topics.MODEL_SHA256


@dataclass
class MonetParams:
    """Parameters of the monet node (read once at start-up)."""

    model_path: str = field(default='reference', metadata=param(
        'Trained policy: a .pt checkpoint, an .onnx export, an engine, a folder of exports of '
        'one model, or "reference" for the shipped folder (checked against its SHA256SUMS)'))
    model_sha256: str = field(default='', metadata=param(
        'Expected SHA-256 of the model file; a file of another hash is refused (empty: any). '
        'With a folder it names the file of the folder to load'))
    backend: str = field(default='auto', metadata=param(
        f'Runtime, one of {", ".join(BACKENDS)} (auto: for a file by its suffix; for a folder '
        'the export measured fastest here among those that agree with fp32, cached per '
        "machine; an explicit backend loads the folder's file of that kind)"))
    num_threads: int = field(default=1, metadata=param(
        'CPU threads of the runtime (0: the library default). One keeps up (ONNX ~3 ms/frame) '
        'and leaves the other cores to the sensors; more made the worker drop frames in bursts',
        range=(0, 64)))
    io_binding: bool = field(default=False, metadata=param(
        'ONNX Runtime on preallocated input and output buffers bound to the session '
        '(run_with_iobinding) instead of a feed dict per frame; other backends ignore it'))
    map_tolerance_s: float = field(default=0.2, metadata=param(
        'Largest stamp gap between a frame and the topology map it is paired with',
        range=(0.001, 10.0)))
    map_buffer_size: int = field(default=20, metadata=param(
        'Topology maps kept for stamp matching', range=(1, 1000)))
    max_frame_age_s: float = field(default=0.5, metadata=param(
        'Frames whose stamp is further than this from the node clock are rejected',
        range=(0.01, 60.0)))
    publish_saliency: bool = field(default=True, metadata=param(
        'Publish the saliency map (mono8 at the model input size)'))
    frame_id: str = field(default='base_link', metadata=param(
        'frame_id of the published command'))
    image_transport: str = field(default='raw', metadata=param(
        "How camera frames arrive, as image_transport names it: 'raw' (sensor_msgs/Image on "
        "camera/image_raw) or 'compressed' (sensor_msgs/CompressedImage jpeg/png on "
        'camera/image_raw/compressed)'))
    camera_info_topic: str = field(default=DEFAULT_CAMERA_INFO_TOPIC, metadata=param(
        'sensor_msgs/CameraInfo of the camera (its field of view); empty: none'))
    camera_hfov_deg: float = field(default=0.0, metadata=param(
        "The camera's horizontal field of view, degrees; 0: from its CameraInfo, else from the "
        "frame size (640x480: the training camera; a D435i stream's size: that stream's)",
        range=(0.0, 179.0)))
    trace_file: str = field(default='', metadata=param(
        "Append each frame's arrival, its command's publication and any refusal to this file "
        '(monet-ros bench; empty: off)'))
    direct_crop: bool = field(default=True, metadata=param(
        'Resize the source window under the model crop once, straight to the model input '
        '(sensors/camera_input.py to_model_crop), instead of to the 640x480 training view and '
        'then the crop; the same view to within resampling (docs/performance.md)'))
    realtime_priority: int = realtime_priority_field()


PARAMS = MonetParams


def _choice_text(choice):
    """Return the diagnostics value of backend auto's choice (or why there was none)."""
    if choice is None:
        return 'none (a file or an explicit backend)'
    chosen = next(c for c in choice['candidates'] if c['file'] == choice['chosen'])
    return (f'{chosen["kind"]} {chosen["file"]}, {chosen["p50_ms"]:.2f} ms p50 of '
            f'{len(choice["candidates"])} candidates ({choice["cache"]["status"]})')


# Every key is registered at start-up: the worker thread then only updates existing entries
# while the diagnostics timer iterates them in the executor thread.
_COUNTERS = ('frames_in', 'frames_dropped', 'rejected_frames', 'stale_frames', 'no_map',
             'maps_in', 'rejected_maps', 'commands', 'invalid_commands', 'inference_errors',
             'errors')


class MonetNode(Node):
    """Subscribes the camera and the topology map, publishes the policy's outputs."""

    def __init__(self):
        super().__init__('monet')
        try:
            self.params = p = declare_params(self, MonetParams)
        except ParameterException as exc:  # out of range, wrong type: one line, no traceback
            self.destroy_node()
            raise StartupError(f'monet: {exc}') from None
        try:
            self._trace = Trace.open(p.trace_file, 'monet')
        except StartupError:
            self.destroy_node()
            raise
        self._last_submitted_ns = None
        if not p.model_path:
            self.destroy_node()
            raise StartupError('monet: parameter model_path is not set (a .pt checkpoint or '
                               'an .onnx export)')
        try:
            # Loading (and backend auto's timing) may take long on a starved machine: a stop
            # request cuts it short (nodes/runner.py).
            with interruptible():
                self._load_policy(p)
        except KeyboardInterrupt:
            self.destroy_node()
            raise
        self._raw_h, self._raw_w = self.policy.raw_size
        if (self._raw_h, self._raw_w) != (camera_input.TRAINING_HEIGHT,
                                          camera_input.TRAINING_WIDTH):
            self.destroy_node()
            raise StartupError(f'monet: the model crops a {self._raw_w}x{self._raw_h} frame; '
                               'the camera rule maps onto the 640x480 training camera')
        self._maps = MapBuffer(capacity=p.map_buffer_size)
        self._tolerance_ns = int(p.map_tolerance_s * 1e9)
        self._max_age_ns = int(p.max_frame_age_s * 1e9)

        self.diag = Diagnostics(self)
        for key in _COUNTERS:
            self.diag.count(key, 0)
        choice = self.policy.choice
        for key, value in (('model', str(self.policy.path)), ('backend', self.policy.backend),
                           ('backend_choice', _choice_text(choice)),
                           ('model_sha256', self.policy.sha256),
                           ('checkpoint_sha256', self.policy.checkpoint_sha256 or
                            'not recorded (announcing the file hash)'),
                           ('variant', self.policy.model_cfg.variant),
                           ('latency_ms', ''), ('latency_ms_max', ''), ('inference_ms', ''),
                           ('map_gap_ms', '')):
            self.diag.set(key, value)
        self._latency_max_ms = 0.0
        self._inputs = InputWatch(self, self.diag)

        self.command_pub = self.create_publisher(TwistStamped, COMMAND_TOPIC, qos.COMMAND)
        self.latent_pub = self.create_publisher(Float32MultiArray, LATENT_TOPIC, qos.DECISION)
        self.saliency_pub = self.create_publisher(Image, SALIENCY_TOPIC, qos.SENSOR)
        # Latched: an interpreter started later still learns which checkpoint this is.
        self.model_sha = self.policy.checkpoint_sha256 or self.policy.sha256
        self.model_sha_pub = self.create_publisher(String, MODEL_SHA_TOPIC, qos.LATCHED)
        self.model_sha_pub.publish(String(data=self.model_sha))
        try:
            self._camera = CameraFeed(self, self._on_image, transport=p.image_transport,
                                      camera_info_topic=p.camera_info_topic,
                                      hfov_deg=p.camera_hfov_deg, diagnostics=self.diag,
                                      inputs=self._inputs)
        except ValueError as exc:
            self.destroy_node()
            raise StartupError(f'monet: {exc}') from None
        self._image_sub = self._camera.subscription
        self._camera_in = self._camera.input
        self._map_sub = self._inputs.subscribe('topology_map', Image, MAP_TOPIC, self._on_map,
                                               qos.SENSOR)
        self._map_in = self._inputs['topology_map']
        # On bag time a looped replay runs /clock back: the maps of the pass before would stay
        # the newest and every new one would be dropped as the oldest (nodes/clock_jump.py).
        self._clock_jumps = ClockJumpWatch(self, self._on_clock_jump, diagnostics=self.diag)
        # One thread runs the network on the newest frame (drop-oldest, like BufferQueue).
        self._worker = LatestWorker(self._process, name='monet-inference',
                                    on_error=self._on_worker_error).start()
        # After the worker and the middleware's threads exist: every one of them goes on it.
        take_realtime_priority(self, self.diag, p.realtime_priority)
        if choice is not None:
            self.get_logger().info(backend_choice.describe(choice))
        self.get_logger().info(f'loaded {self.policy.model_cfg.variant} from '
                               f'{self.policy.path} ({self.policy.backend}, sha256 '
                               f'{self.policy.sha256[:12]})')

    def _load_policy(self, p):
        """Load ``model_path``'s policy into self.policy (the shipped folder verified first)."""
        try:
            if p.model_path == 'reference':
                # The shipped folder: backend auto chooses between its exports
                # (model/backend_choice.py), an explicit backend or model_sha256 names one.
                reference.verify()
                p.model_path = str(reference.HERE)
        except reference.ReferenceError as exc:
            self.destroy_node()
            raise StartupError(f'monet: model_path reference: {exc}') from None
        try:
            self.policy = Policy.load(p.model_path, expected_sha256=p.model_sha256 or None,
                                      backend=p.backend, num_threads=p.num_threads,
                                      io_binding=p.io_binding)
        except PolicyError as exc:
            self.destroy_node()
            raise StartupError(str(exc)) from None

    # ------------------------------------------------------------ callbacks (never block)

    def _on_image(self, msg):
        trace = self._trace
        if trace is not None:
            stamp_ns = conv.stamp_to_ns(msg.header.stamp)
            trace.event('receive', stamp_ns)
        self.diag.count('frames_in')
        if self._worker.submit(msg):
            self.diag.count('frames_dropped')
            if trace is not None and self._last_submitted_ns is not None:
                # The frame replaced is the one submitted before this (callbacks are serial).
                trace.event('superseded', self._last_submitted_ns)
        if trace is not None:
            self._last_submitted_ns = stamp_ns

    def _on_map(self, msg):
        self.diag.count('maps_in')
        side = self.policy.map_size
        try:
            topology_map = conv.image_to_numpy(msg, encoding='rgb8', height=side, width=side)
        except ValueError as exc:
            self.diag.count('rejected_maps')
            self._map_in.refused('rejected', str(exc))
            # The watch logs the first refusal and a lasting episode, not every map.
            self.diag.problem(f'{self._map_sub.topic_name}: {exc}', log=False)
            return
        self._map_in.accepted()
        self._maps.add(conv.stamp_to_ns(msg.header.stamp), topology_map)

    def _on_clock_jump(self):
        return f'cleared {self._maps.clear()} buffered topology maps'

    # ------------------------------------------------------------ the worker

    def _on_worker_error(self, exc, msg):
        # The worker outlives any one bad frame; the error is reported, not raised.
        self.diag.count('inference_errors')
        self.diag.problem(f'inference failed: {type(exc).__name__}: {exc}', ERROR)

    def _refused(self, kind, stamp_ns):
        if self._trace is not None:
            self._trace.event(kind, stamp_ns)

    def _process(self, msg):
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
        if self._trace is not None:
            self._trace.event('take', stamp_ns)
        try:
            if self.params.direct_crop:
                frame = self._camera.model_crop(msg, self.policy.preprocess_cfg)
            else:
                frame = self._camera.training_view(msg)
        except ValueError as exc:
            self._refused('rejected', stamp_ns)
            self.diag.count('rejected_frames')
            self._camera_in.refused('rejected', str(exc))
            # Logged by the watch (the first refusal, a lasting episode), not per frame.
            self.diag.problem(f'{self._image_sub.topic_name}: {exc}', log=False)
            return
        age_ns = self.get_clock().now().nanoseconds - stamp_ns
        if abs(age_ns) > self._max_age_ns:
            self._refused('stale', stamp_ns)
            self.diag.count('stale_frames')
            what = 'old' if age_ns > 0 else 'in the future'
            text = (f'frame stamp is {abs(age_ns) / 1e9:.3f} s {what} '
                    f'(limit {self.params.max_frame_age_s:g} s)')
            self._camera_in.refused('stale', text)
            self.diag.problem(f'{self._image_sub.topic_name}: {text}', log=False)
            return
        match = self._maps.nearest(stamp_ns, self._tolerance_ns)
        if match is None:
            self._refused('no_map', stamp_ns)
            self.diag.count('no_map')
            text = (f'no topology map within {self.params.map_tolerance_s:g} s of the frame '
                    f'stamp ({len(self._maps)} maps buffered)')
            self._camera_in.refused('no_map', text)
            self.diag.problem(text, log=False)
            return
        map_stamp_ns, topology_map = match
        t0 = time.perf_counter()
        if self.params.direct_crop:
            # The crop is the model's input already: only the scaling and the map remain.
            out = self.policy.run_prepared(to_model_range(frame)[None, None],
                                           map_to_model_input(topology_map)[None])
        else:
            out = self.policy(frame, topology_map)
        inference_ms = (time.perf_counter() - t0) * 1e3
        if self._trace is not None:
            self._trace.event('inferred', stamp_ns)
        if not conv.command_is_valid(out.steering, out.throttle):
            # Never clipped: a network that outputs NaN or |a| > 1 is broken, not saturated.
            self._refused('invalid', stamp_ns)
            self.diag.count('invalid_commands')
            self.diag.problem(f'network produced an invalid command (steering {out.steering}, '
                              f'throttle {out.throttle}); nothing published', ERROR)
            return
        command = conv.command_to_msg(out.steering, out.throttle, stamp_ns=stamp_ns,
                                      frame_id=self.params.frame_id)
        if self._trace is not None:
            self._trace.event('command', stamp_ns)
        self._camera_in.accepted()
        self.command_pub.publish(command)
        if out.latent_decision is not None:
            latent = conv.float_array(out.latent_decision)
            latent.layout.dim.append(stamp_dimension(stamp_ns))
            self.latent_pub.publish(latent)
        if self.params.publish_saliency:
            self.saliency_pub.publish(conv.numpy_to_image(
                saliency_mono8(out.attention, self.policy.image_size), stamp_ns=stamp_ns,
                frame_id=msg.header.frame_id))
        latency_ms = (self.get_clock().now().nanoseconds - stamp_ns) / 1e6
        self._latency_max_ms = max(self._latency_max_ms, latency_ms)
        self.diag.count('commands')
        self.diag.set('latency_ms', f'{latency_ms:.1f}')
        self.diag.set('latency_ms_max', f'{self._latency_max_ms:.1f}')
        self.diag.set('inference_ms', f'{inference_ms:.1f}')
        self.diag.set('map_gap_ms', f'{(stamp_ns - map_stamp_ns) / 1e6:.1f}')
        self.diag.clear()

    def destroy_node(self):
        """Stop the worker before the publishers it uses go away, then report the last counts."""
        worker = getattr(self, '_worker', None)
        if worker is not None:
            worker.stop(timeout=5.0)
            # Its counts as they stand now, the frames decided after the last tick among them
            # (up's summary reads the last status: bringup/summary.py).
            self.diag.publish_last()
        trace = getattr(self, '_trace', None)
        if trace is not None:
            trace.close()
            self._trace = None
        return super().destroy_node()


def main(args=None):
    """Run the monet node (``ros2 run monet_ros monet``)."""
    sys.exit(spin_node(MonetNode, args))


if __name__ == '__main__':
    main()

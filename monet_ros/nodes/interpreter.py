"""The interpreter node: latent decision -> task probabilities, entropy and label (paper 3.4).

Thin glue over the stored decoder (``monet_ros.interpret.decoder``, plain JSON, no pickle);
prediction costs microseconds, so it runs in the subscription callback itself.

Binding: the decoder file records the SHA-256 of the checkpoint it was fitted on; the monet
node announces the checkpoint SHA-256 of the model it runs on /monet/model_sha256 (latched;
for an ONNX export, the checkpoint its metadata records). With ``require_model_sha256`` (the
default) decisions are published only while the two agree: before the announcement latent
decisions are dropped (``unbound_latents``), and for another model they are refused with an
ERROR diagnostic (``refused_latents``). ``checkpoint_sha256`` checks the file at start-up too.

Stamps: a latent decision carries its camera frame's stamp as an extra layout dimension after
the first, label ``stamp=<sec>.<nanosec, 9 digits>``, size 0 (nodes/stamps.py). The outputs
keep it: /monet/decision/probabilities has the class names in dim[0] and the same stamp
dimension in dim[1]; /monet/decision/stamped (std_msgs/String, JSON) carries stamp, label,
entropy and probabilities of each decision together, for subscribers that need Float32 entropy
and String label matched to a frame. /monet/decision/entropy and /monet/decision/label are
unchanged (no header).

Live Fig. 7 (``live_view``, off by default): the node also subscribes the camera, the saliency
map and the latched /hybrid/source, and publishes /monet/live_view (sensor_msgs/Image rgb8,
``interpret/live_view.py``) once per decision: the frame and saliency of the decision's stamp
(``LivePairing``; the most recent ones when those do not come within LIVE_VIEW_WAIT_S), drawn
in a worker thread (drop-oldest, counted) so the decision callback never waits for it. With
``live_view`` false nothing of this is subscribed or published. When the node clock jumps back
(/clock of a looped replay) the live view's frames and saliency maps are cleared, with one WARN
line (nodes/clock_jump.py).

Inputs are watched (nodes/input_watch.py): the latent decision (``latent``) absent for 5 s,
published as another type, or refused for 5 s (``latent_refused_unbound`` before the model's
announcement, ``_other_model``, ``_rejected``) is one ERROR line and an ERROR on /diagnostics;
/monet/model_sha256 (``model_sha``, latched) for its type only. With the live view, the camera
(``camera``, refused when its frame cannot be drawn) and the saliency (``saliency``) too, and
hybrid/source (``source``) for its type only.
"""
from dataclasses import dataclass, field
import json
import sys
import time

from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros import reference, topics
from monet_ros.handoff import LatestWorker
from monet_ros.interpret.decoder import DecoderError, load_decoder
from monet_ros.interpret.live_view import LivePairing, LiveView, parse_source
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.camera_feed import CameraFeed, DEFAULT_CAMERA_INFO_TOPIC
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.stamps import stamp_dimension, stamp_label, stamp_of, STAMP_PREFIX

LATENT_TOPIC = topics.LATENT
PROBABILITIES_TOPIC = topics.PROBABILITIES
ENTROPY_TOPIC = topics.ENTROPY
LABEL_TOPIC = topics.LABEL
CLASSES_TOPIC = topics.CLASSES
STAMPED_TOPIC = topics.STAMPED
MODEL_SHA_TOPIC = topics.MODEL_SHA256
SALIENCY_TOPIC = topics.SALIENCY
SOURCE_TOPIC = topics.HYBRID_SOURCE
LIVE_VIEW_TOPIC = topics.LIVE_VIEW
# How long a decision waits for the camera frame and saliency map of its stamp (the monet node
# publishes the saliency just after the latent decision), and how often that is checked.
LIVE_VIEW_WAIT_S = 0.1
LIVE_VIEW_POLL_S = 0.02
# Camera frames and saliency maps kept for stamp matching (2 s at 15 Hz).
LIVE_VIEW_BUFFER = 30
_LIVE_COUNTERS = ('live_views', 'live_view_dropped', 'live_view_inexact', 'live_view_frames_in',
                  'live_view_saliency_in', 'live_view_errors')
# The only feature this node is fed; a decoder fitted on z_p or z_c belongs elsewhere.
FEATURE = 'latent_decision'


@dataclass
class InterpreterParams:
    """Parameters of the interpreter node (read once at start-up)."""

    decoder_path: str = field(default='reference', metadata=param(
        'Decoder JSON written by monet-ros fit-decoder, or "reference" for the shipped one '
        '(checked against its SHA256SUMS)'))
    checkpoint_sha256: str = field(default='', metadata=param(
        'SHA-256 of the model checkpoint in use; a decoder fitted on another is refused '
        '(empty: not checked)'))
    require_model_sha256: bool = field(default=True, metadata=param(
        'Publish decisions only while the model announced on /monet/model_sha256 is the '
        "decoder's checkpoint (another: ERROR, nothing published); false: any latent"))
    live_view: bool = field(default=False, metadata=param(
        'Publish monet/live_view, the live Fig. 7 (camera + saliency, probabilities, entropy, '
        'active source; rgb8, ~1.5 ms a decision, docs/live_view.md); subscribes the camera, '
        'saliency and hybrid/source'))
    image_transport: str = field(default='raw', metadata=param(
        "Live view: how camera frames arrive, 'raw' (Image on camera/image_raw) or "
        "'compressed' (CompressedImage on camera/image_raw/compressed), as the monet node"))
    camera_info_topic: str = field(default=DEFAULT_CAMERA_INFO_TOPIC, metadata=param(
        'Live view: sensor_msgs/CameraInfo of the camera (its field of view); empty: none'))
    camera_hfov_deg: float = field(default=0.0, metadata=param(
        "Live view: the camera's horizontal field of view, degrees; 0: from its CameraInfo, "
        'else from the frame size (as the monet node)', range=(0.0, 179.0)))


PARAMS = InterpreterParams


class InterpreterNode(Node):
    """Publishes the decoder's reading of every latent decision, and the class names once."""

    def __init__(self):
        super().__init__('interpreter')
        try:
            self.params = p = declare_params(self, InterpreterParams)
        except ParameterException as exc:  # out of range, wrong type: one line, no traceback
            self.destroy_node()
            raise StartupError(f'interpreter: {exc}') from None
        if not p.decoder_path:
            self.destroy_node()
            raise StartupError('interpreter: parameter decoder_path is not set (a decoder JSON '
                               'from monet-ros fit-decoder)')
        try:
            p.decoder_path = reference.resolve(p.decoder_path, 'decoder.json')
        except reference.ReferenceError as exc:
            self.destroy_node()
            raise StartupError(f'interpreter: decoder_path reference: {exc}') from None
        try:
            self.decoder = load_decoder(p.decoder_path, p.checkpoint_sha256 or None)
        except DecoderError as exc:
            self.destroy_node()
            raise StartupError(str(exc)) from None
        if self.decoder.feature != FEATURE:
            self.destroy_node()
            raise StartupError(f'{p.decoder_path}: decoder reads {self.decoder.feature!r}, but '
                               f'this node is fed {FEATURE!r}')
        self.classes = tuple(self.decoder.classes)

        self.diag = Diagnostics(self)
        for key in ('decisions', 'rejected', 'unbound_latents', 'refused_latents', 'errors'):
            self.diag.count(key, 0)
        for key, value in (('decoder', p.decoder_path), ('classes', ','.join(self.classes)),
                           ('feature_dim', self.decoder.feature_dim),
                           ('checkpoint_sha256', self.decoder.checkpoint_sha256),
                           ('model_sha256', 'not announced yet'),
                           ('entropy_base', 'e (nats)'), ('label', ''), ('entropy', '')):
            self.diag.set(key, value)

        self.probabilities_pub = self.create_publisher(Float32MultiArray, PROBABILITIES_TOPIC,
                                                       qos.DECISION)
        self.entropy_pub = self.create_publisher(Float32, ENTROPY_TOPIC, qos.DECISION)
        self.label_pub = self.create_publisher(String, LABEL_TOPIC, qos.DECISION)
        self.stamped_pub = self.create_publisher(String, STAMPED_TOPIC, qos.DECISION)
        self.classes_pub = self.create_publisher(String, CLASSES_TOPIC, qos.LATCHED)
        self._model_sha = None
        self._inputs = InputWatch(self, self.diag)
        # Published once (latched); without it the latents are refused, which the watch says.
        self._model_sha_sub = self._inputs.subscribe('model_sha', String, MODEL_SHA_TOPIC,
                                                     self._on_model_sha, qos.LATCHED,
                                                     absent_s=None)
        # Latched: published once, late subscribers still get it.
        self.classes_pub.publish(String(data=','.join(self.classes)))
        self._latent_sub = self._inputs.subscribe('latent', Float32MultiArray, LATENT_TOPIC,
                                                  self._on_latent, qos.DECISION)
        self._latent_in = self._inputs['latent']
        self._live = None
        if p.live_view:
            self._start_live_view()
        self._clock_jumps = ClockJumpWatch(self, self._on_clock_jump, diagnostics=self.diag)
        self.get_logger().info(f'decoder {p.decoder_path}: classes {",".join(self.classes)}, '
                               f'{self.decoder.feature_dim}-d {FEATURE}'
                               + (f'; live view on {LIVE_VIEW_TOPIC}' if p.live_view else ''))

    # ------------------------------------------------------------ the live Fig. 7

    def _start_live_view(self):
        """Subscribe the camera, saliency and source; draw in a worker (drop-oldest)."""
        self._live = LiveView(self.classes)
        self._pairing = LivePairing(capacity=LIVE_VIEW_BUFFER,
                                    wait_ns=int(LIVE_VIEW_WAIT_S * 1e9))
        self._source = parse_source('')
        # Every key exists before the worker starts: it then only updates existing entries.
        for key in _LIVE_COUNTERS:
            self.diag.count(key, 0)
        for key, value in (('live_view_ms', ''), ('live_view_source', self._source[0])):
            self.diag.set(key, value)
        self.live_view_pub = self.create_publisher(Image, LIVE_VIEW_TOPIC, qos.SENSOR)
        # The frame as the monet node sees it, so the saliency lies on what the model saw.
        p = self.params
        self._camera = CameraFeed(self, self._on_image, transport=p.image_transport,
                                  camera_info_topic=p.camera_info_topic,
                                  hfov_deg=p.camera_hfov_deg, diagnostics=self.diag,
                                  inputs=self._inputs)
        self._image_sub = self._camera.subscription
        self._saliency_sub = self._inputs.subscribe('saliency', Image, SALIENCY_TOPIC,
                                                    self._on_saliency, qos.SENSOR)
        # Latched and optional: only an arbiter publishes it (the view then says 'monet').
        self._source_sub = self._inputs.subscribe('source', String, SOURCE_TOPIC,
                                                  self._on_source, qos.LATCHED, absent_s=None)
        self._live_worker = LatestWorker(self._draw_live_view, name='live-view',
                                         on_error=self._on_live_error).start()
        self._live_timer = self.create_timer(LIVE_VIEW_POLL_S, self._poll_live_view)

    def _on_clock_jump(self):
        if self._live is None:
            return 'nothing kept by stamp'
        # A looped replay brings the same stamps again: a decision must not be drawn on the
        # frame of the pass before. The one waiting is released first, as every decision is.
        self._submit_live(self._pairing.poll(2**63 - 1))
        self._pairing = LivePairing(capacity=LIVE_VIEW_BUFFER,
                                    wait_ns=int(LIVE_VIEW_WAIT_S * 1e9))
        return 'cleared the buffered camera frames and saliency maps of the live view'

    def _on_image(self, msg):
        self.diag.count('live_view_frames_in')
        self._submit_live(self._pairing.add_frame(conv.stamp_to_ns(msg.header.stamp), msg))

    def _on_saliency(self, msg):
        self.diag.count('live_view_saliency_in')
        self._submit_live(self._pairing.add_saliency(conv.stamp_to_ns(msg.header.stamp), msg))

    def _on_source(self, msg):
        self._source = parse_source(msg.data)
        self.diag.set('live_view_source', self._source[0])

    def _poll_live_view(self):
        self._submit_live(self._pairing.poll(time.monotonic_ns()))

    def _submit_live(self, released):
        for paired in released:
            if self._live_worker.submit(paired):
                self.diag.count('live_view_dropped')

    def _on_live_error(self, exc, paired):
        self.diag.count('live_view_errors')
        self.diag.problem(f'{LIVE_VIEW_TOPIC}: drawing failed: {type(exc).__name__}: {exc}',
                          ERROR)

    def _draw_live_view(self, paired):
        """Draw one decision (worker thread) and publish it, stamped like the decision."""
        t0 = time.perf_counter()
        probabilities, entropy, source = paired.decision
        notes, frame, saliency = [], None, None
        if paired.frame is not None:
            try:
                frame = self._camera.training_view(paired.frame)
            except ValueError as exc:
                notes.append('camera frame refused')
                self._camera.input.refused('rejected', str(exc))
                # The watch logs the first refusal and a lasting episode, not every frame.
                self.diag.problem(f'{self._image_sub.topic_name}: {exc}', log=False)
            else:
                self._camera.input.accepted()
        if paired.saliency is not None:
            try:
                saliency = conv.image_to_numpy(paired.saliency, encoding='mono8')
            except ValueError as exc:
                notes.append('saliency refused')
                self._inputs['saliency'].refused('rejected', str(exc))
                self.diag.problem(f'{self._saliency_sub.topic_name}: {exc}', log=False)
            else:
                self._inputs['saliency'].accepted()
        if frame is not None and not paired.frame_exact:
            notes.append('frame: the most recent, not the decision stamp')
        if saliency is not None and not paired.saliency_exact:
            notes.append('saliency: the most recent, not the decision stamp')
        if not (paired.frame_exact and paired.saliency_exact):
            self.diag.count('live_view_inexact')
        pixels = self._live.draw(frame, saliency, probabilities, entropy, source=source[0],
                                 reason=source[1], stamp_ns=paired.stamp_ns, notes=notes)
        stamp_ns = paired.stamp_ns
        if stamp_ns is None:
            stamp_ns = (conv.stamp_to_ns(paired.frame.header.stamp) if paired.frame is not None
                        else self.get_clock().now().nanoseconds)
        frame_id = paired.frame.header.frame_id if paired.frame is not None else 'camera'
        self.live_view_pub.publish(conv.numpy_to_image(pixels, stamp_ns=stamp_ns,
                                                       frame_id=frame_id, encoding='rgb8'))
        self.diag.count('live_views')
        self.diag.set('live_view_ms', f'{(time.perf_counter() - t0) * 1e3:.1f}')

    def destroy_node(self):
        """Stop the live-view worker before the publisher it uses goes away; last counts."""
        worker = getattr(self, '_live_worker', None)
        if worker is not None:
            worker.stop(timeout=5.0)
        diag = getattr(self, 'diag', None)
        if diag is not None:
            # Decisions interpreted after the last tick of a timer on bag time are counted too
            # (up's summary reads the last status: nodes/diagnostics.py, publish_last).
            diag.publish_last()
        return super().destroy_node()

    def _bound(self):
        """Whether latent decisions come from the decoder's model (or binding is not required)."""
        return (not self.params.require_model_sha256
                or self._model_sha == self.decoder.checkpoint_sha256)

    def _on_model_sha(self, msg):
        self._model_sha = msg.data.strip().lower()
        self.diag.set('model_sha256', self._model_sha)
        if self._bound():
            self.get_logger().info(f'model {self._model_sha[:12]}: the checkpoint of the decoder')
            self.diag.clear()
        elif self.params.require_model_sha256:
            self._refuse()

    def _refuse(self, log=True):
        text = (f'{self._model_sha_sub.topic_name}: the model runs checkpoint {self._model_sha}, '
                f'but decoder {self.params.decoder_path} was fitted on '
                f'{self.decoder.checkpoint_sha256}: no decisions published')
        self.diag.problem(text, ERROR, log=log)
        return text

    def _on_latent(self, msg):
        if not self._bound():
            # Per latent: logged by the watch (the first refusal, a lasting episode).
            if self._model_sha is None:
                self.diag.count('unbound_latents')
                text = (f'waiting for {self._model_sha_sub.topic_name} (the model that '
                        'produced this latent decision): nothing published')
                self._latent_in.refused('unbound', text)
                self.diag.problem(text, log=False)
            else:
                self.diag.count('refused_latents')
                self._latent_in.refused('other_model', self._refuse(log=False))
            return
        values, _ = conv.float_array_values(msg)
        try:
            probabilities = self.decoder.predict_proba(values)
        except ValueError as exc:  # wrong length, non-finite values
            self.diag.count('rejected')
            self._latent_in.refused('rejected', str(exc))
            self.diag.problem(f'{self._latent_sub.topic_name}: {exc}; nothing published',
                              log=False)
            return
        self._latent_in.accepted()
        entropy = float(self.decoder.entropy(probabilities))
        label = self.decoder.label(probabilities)
        stamp_ns = stamp_of(msg)
        out = conv.float_array(probabilities, self.classes)
        if stamp_ns is not None:
            out.layout.dim.append(stamp_dimension(stamp_ns))
        self.probabilities_pub.publish(out)
        self.entropy_pub.publish(Float32(data=entropy))
        self.label_pub.publish(String(data=label))
        self.stamped_pub.publish(String(data=json.dumps({
            'stamp': None if stamp_ns is None else stamp_label(stamp_ns)[len(STAMP_PREFIX):],
            'stamp_ns': stamp_ns, 'label': label, 'entropy': entropy,
            'probabilities': dict(zip(self.classes, (float(v) for v in probabilities)))})))
        self.diag.count('decisions')
        self.diag.set('label', label)
        self.diag.set('entropy', f'{entropy:.3f}')
        self.diag.clear()
        if self._live is not None:
            # With the source in force when the decision was made, not when it is drawn.
            self._submit_live(self._pairing.add_decision(
                stamp_ns, (probabilities, entropy, self._source), time.monotonic_ns()))


def main(args=None):
    """Run the interpreter node (``ros2 run monet_ros interpreter``)."""
    sys.exit(spin_node(InterpreterNode, args))


if __name__ == '__main__':
    main()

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
the first, label ``stamp=<sec>.<nanosec, 9 digits>``, size 0 (``stamp_dimension``). The outputs
keep it: /monet/decision/probabilities has the class names in dim[0] and the same stamp
dimension in dim[1]; /monet/decision/stamped (std_msgs/String, JSON) carries stamp, label,
entropy and probabilities of each decision together, for subscribers that need Float32 entropy
and String label matched to a frame. /monet/decision/entropy and /monet/decision/label are
unchanged (no header).
"""
from dataclasses import dataclass, field
import json
import sys

from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_msgs.msg import Float32, Float32MultiArray, MultiArrayDimension, String

from monet_ros import reference
from monet_ros.interpret.decoder import DecoderError, load_decoder
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

LATENT_TOPIC = 'monet/latent_decision'
PROBABILITIES_TOPIC = 'monet/decision/probabilities'
ENTROPY_TOPIC = 'monet/decision/entropy'
LABEL_TOPIC = 'monet/decision/label'
CLASSES_TOPIC = 'monet/decision/classes'
STAMPED_TOPIC = 'monet/decision/stamped'
MODEL_SHA_TOPIC = 'monet/model_sha256'
STAMP_PREFIX = 'stamp='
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


PARAMS = InterpreterParams


def stamp_label(stamp_ns):
    """Return the layout label ``stamp=<sec>.<nanosec, 9 digits>`` of a stamp in nanoseconds."""
    stamp_ns = int(stamp_ns)
    return f'{STAMP_PREFIX}{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}'


def stamp_dimension(stamp_ns):
    """Return the size-0 MultiArrayDimension that carries a frame stamp in an array's layout."""
    return MultiArrayDimension(label=stamp_label(stamp_ns), size=0, stride=0)


def stamp_of(msg):
    """Return the stamp (ns) a Float32MultiArray carries in its layout, or None."""
    for dim in msg.layout.dim[1:]:
        if dim.label.startswith(STAMP_PREFIX) and dim.size == 0:
            sec, _, nanosec = dim.label[len(STAMP_PREFIX):].partition('.')
            try:
                return int(sec) * 1_000_000_000 + int(nanosec.ljust(9, '0')[:9])
            except ValueError:
                return None
    return None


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
        self._model_sha_sub = self.create_subscription(String, MODEL_SHA_TOPIC, self._on_model_sha,
                                                       qos.LATCHED)
        # Latched: published once, late subscribers still get it.
        self.classes_pub.publish(String(data=','.join(self.classes)))
        self._latent_sub = self.create_subscription(Float32MultiArray, LATENT_TOPIC,
                                                    self._on_latent, qos.DECISION)
        self.get_logger().info(f'decoder {p.decoder_path}: classes {",".join(self.classes)}, '
                               f'{self.decoder.feature_dim}-d {FEATURE}')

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

    def _refuse(self):
        self.diag.problem(f'{self._model_sha_sub.topic_name}: the model runs checkpoint '
                          f'{self._model_sha}, but decoder {self.params.decoder_path} was fitted '
                          f'on {self.decoder.checkpoint_sha256}: no decisions published', ERROR)

    def _on_latent(self, msg):
        if not self._bound():
            if self._model_sha is None:
                self.diag.count('unbound_latents')
                self.diag.problem(f'waiting for {self._model_sha_sub.topic_name} (the model '
                                  'that produced this latent decision): nothing published')
            else:
                self.diag.count('refused_latents')
                self._refuse()
            return
        values, _ = conv.float_array_values(msg)
        try:
            probabilities = self.decoder.predict_proba(values)
        except ValueError as exc:  # wrong length, non-finite values
            self.diag.count('rejected')
            self.diag.problem(f'{self._latent_sub.topic_name}: {exc}; nothing published')
            return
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


def main(args=None):
    """Run the interpreter node (``ros2 run monet_ros interpreter``)."""
    sys.exit(spin_node(InterpreterNode, args))


if __name__ == '__main__':
    main()

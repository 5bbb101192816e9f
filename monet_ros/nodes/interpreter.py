"""The interpreter node: latent decision -> task probabilities, entropy and label (paper 3.4).

Thin glue over the stored decoder (``monet_ros.interpret.decoder``, plain JSON, no pickle);
prediction costs microseconds, so it runs in the subscription callback itself.
"""
import sys
from dataclasses import dataclass, field

from rclpy.exceptions import ParameterException
from rclpy.node import Node
from std_msgs.msg import Float32, Float32MultiArray, String

from monet_ros import reference
from monet_ros.interpret.decoder import DecoderError, load_decoder
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

LATENT_TOPIC = '/monet/latent_decision'
PROBABILITIES_TOPIC = '/monet/decision/probabilities'
ENTROPY_TOPIC = '/monet/decision/entropy'
LABEL_TOPIC = '/monet/decision/label'
CLASSES_TOPIC = '/monet/decision/classes'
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
        for key in ('decisions', 'rejected', 'errors'):
            self.diag.count(key, 0)
        for key, value in (('decoder', p.decoder_path), ('classes', ','.join(self.classes)),
                           ('feature_dim', self.decoder.feature_dim),
                           ('checkpoint_sha256', self.decoder.checkpoint_sha256),
                           ('entropy_base', 'e (nats)'), ('label', ''), ('entropy', '')):
            self.diag.set(key, value)

        self.probabilities_pub = self.create_publisher(Float32MultiArray, PROBABILITIES_TOPIC,
                                                       qos.DECISION)
        self.entropy_pub = self.create_publisher(Float32, ENTROPY_TOPIC, qos.DECISION)
        self.label_pub = self.create_publisher(String, LABEL_TOPIC, qos.DECISION)
        self.classes_pub = self.create_publisher(String, CLASSES_TOPIC, qos.LATCHED)
        # Latched: published once, late subscribers still get it.
        self.classes_pub.publish(String(data=','.join(self.classes)))
        self.create_subscription(Float32MultiArray, LATENT_TOPIC, self._on_latent, qos.DECISION)
        self.get_logger().info(f'decoder {p.decoder_path}: classes {",".join(self.classes)}, '
                               f'{self.decoder.feature_dim}-d {FEATURE}')

    def _on_latent(self, msg):
        values, _ = conv.float_array_values(msg)
        try:
            probabilities = self.decoder.predict_proba(values)
        except ValueError as exc:  # wrong length, non-finite values
            self.diag.count('rejected')
            self.diag.problem(f'{LATENT_TOPIC}: {exc}; nothing published')
            return
        entropy = float(self.decoder.entropy(probabilities))
        label = self.decoder.label(probabilities)
        self.probabilities_pub.publish(conv.float_array(probabilities, self.classes))
        self.entropy_pub.publish(Float32(data=entropy))
        self.label_pub.publish(String(data=label))
        self.diag.count('decisions')
        self.diag.set('label', label)
        self.diag.set('entropy', f'{entropy:.3f}')
        self.diag.clear()


def main(args=None):
    """Run the interpreter node (``ros2 run monet_ros interpreter``)."""
    sys.exit(spin_node(InterpreterNode, args))


if __name__ == '__main__':
    main()

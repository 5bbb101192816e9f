"""The stack's topic names and each interface's QoS kind, named once (README, "Nodes and topics").

Plain data, no project imports: the nodes, bringup, the simulator's recorder, build-dataset, the
demo and the reports all take their names from here. Names are as the nodes use them, relative
to the node's namespace ('camera/image_raw' is /car1/camera/image_raw in /car1); the few that
ROS keeps absolute in every namespace start with '/'. A bag recorded in the root namespace
stores ``absolute(name)``.

``QOS`` gives each topic its QoS kind, a key of monet_ros/nodes/qos.py's PROFILES (which builds
the rclpy profiles; rclpy stays there) and, but for the tf kinds, of bags/writer.py's
QOS_PROFILES (the offered QoS a bag records).
"""

# Camera (camera node, sim; the monet node subscribes one of the two image topics).
CAMERA = 'camera/image_raw'
CAMERA_COMPRESSED = CAMERA + '/compressed'   # image_transport 'compressed'
CAMERA_INFO = 'camera/camera_info'

# LiDAR scan (the car's driver, sim).
SCAN = 'scan'

# Pose: pose node's localisation, its initial pose, and the tf2 tree (absolute, as tf2 has it).
POSE = 'localization/pose'
ODOMETRY = 'localization/odometry'
INITIAL_POSE = 'initialpose'
TF = '/tf'
TF_STATIC = '/tf_static'

# Map and route (topology_map node).
MAP = 'topology_map'
GOAL = 'route/goal'
PATH = 'route/path'

# Model (monet node): the command it drives, its latent decision, saliency and the model's hash.
COMMAND = 'monet/command'
LATENT = 'monet/latent_decision'
SALIENCY = 'monet/saliency'
MODEL_SHA256 = 'monet/model_sha256'

# Decisions (interpreter node), and its live Fig. 7.
PROBABILITIES = 'monet/decision/probabilities'
ENTROPY = 'monet/decision/entropy'
LABEL = 'monet/decision/label'
STAMPED = 'monet/decision/stamped'
CLASSES = 'monet/decision/classes'
LIVE_VIEW = 'monet/live_view'

# Hybrid (up --hybrid): the conventional controller's command, the arbiter's output and choice.
CONTROLLER_COMMAND = 'controller/command'
HYBRID_COMMAND = 'hybrid/command'
HYBRID_SOURCE = 'hybrid/source'

# Vehicle (serial bridge): human override, arming, the RC receiver's command, the board's mode.
TELEOP_COMMAND = 'teleop/command'
ARM = 'vehicle/arm'
RC_COMMAND = 'rc/command'
VEHICLE_MODE = 'vehicle/mode'

# Diagnostics and time: one aggregator and one clock, absolute in every namespace.
DIAGNOSTICS = '/diagnostics'
CLOCK = '/clock'

# Sim only (sim node; the last three only in collect's recordings).
SIM_TRUTH = 'sim/ground_truth_pose'
SIM_COLLISION = 'sim/collision'
SIM_PORT = 'sim/serial_port'
SIM_SCENARIO = 'sim/scenario'
SIM_OUTCOME = 'sim/outcome'
SIM_SUMMARY = 'sim/summary'
SIM_TASK = 'sim/task'
SIM_PERTURBING = 'sim/perturbing'
SIM_DRIVEN = 'sim/driven_command'
# Bridge mode: the RC override switch of the sim's virtual Arduino, set by hand or by a test.
SIM_RC_OVERRIDE = 'sim/rc_override'

# rcl's own topics (no QoS of the stack's): a recorder leaves them out by default.
ROSOUT = '/rosout'
PARAMETER_EVENTS = '/parameter_events'
RCL_TOPICS = (ROSOUT, PARAMETER_EVENTS)

# Each topic's QoS kind (nodes/qos.py: PROFILES).
QOS = {
    CAMERA: 'sensor', CAMERA_COMPRESSED: 'sensor', CAMERA_INFO: 'sensor',
    SCAN: 'sensor',
    POSE: 'sensor', ODOMETRY: 'sensor', TF: 'tf', TF_STATIC: 'tf_static',
    # RViz's "2D Pose Estimate" publishes reliable and volatile; only the newest one matters.
    INITIAL_POSE: 'command',
    MAP: 'sensor', GOAL: 'latched', PATH: 'latched',
    COMMAND: 'command', LATENT: 'decision', SALIENCY: 'sensor', MODEL_SHA256: 'latched',
    PROBABILITIES: 'decision', ENTROPY: 'decision', LABEL: 'decision', STAMPED: 'decision',
    CLASSES: 'latched', LIVE_VIEW: 'sensor',
    CONTROLLER_COMMAND: 'command', HYBRID_COMMAND: 'command', HYBRID_SOURCE: 'latched',
    TELEOP_COMMAND: 'command', ARM: 'command', RC_COMMAND: 'command', VEHICLE_MODE: 'latched',
    DIAGNOSTICS: 'diagnostics', CLOCK: 'sensor',
    SIM_TRUTH: 'sensor', SIM_COLLISION: 'latched', SIM_PORT: 'latched', SIM_SCENARIO: 'latched',
    SIM_OUTCOME: 'decision', SIM_SUMMARY: 'latched', SIM_TASK: 'decision',
    SIM_PERTURBING: 'decision', SIM_DRIVEN: 'command', SIM_RC_OVERRIDE: 'latched',
}
# Every topic of the stack, in the order above.
TOPICS = tuple(QOS)
# Names that stay absolute in every namespace (a replay publishes them as recorded).
GLOBAL_TOPICS = frozenset({TF, TF_STATIC, CLOCK, DIAGNOSTICS, *RCL_TOPICS})


def absolute(name):
    """Return ``name`` as a bag recorded in the root namespace stores it ('/camera/image_raw')."""
    return '/' + name.lstrip('/')

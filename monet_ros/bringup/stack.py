"""What the stack is: each mode's nodes, in start order, and what the mode sets itself.

``MODES`` (robot, sim, replay), the ``--hybrid`` and ``--foxglove`` additions
(``mode_nodes``), the mode's own parameters (``MODE_PARAMS``) and those no --param or overlay
may change (``LOCKED``, ``HYBRID_LOCKED``). ``monet-ros up`` (up.py), the launch file
(launch/monet.launch.py) and the bench's stack runner (bench/stack.py) all start what is
described here, through ``specs.node_plans``.
"""
from monet_ros import realtime, topics


# The nodes of each mode, in start order (sensors first, the car link last).
MODES = {
    'robot': ('camera', 'pose', 'topology_map', 'monet', 'interpreter', 'serial_bridge'),
    'sim': ('sim', 'pose', 'topology_map', 'monet', 'interpreter', 'serial_bridge'),
    # Replay never drives hardware: there is no serial bridge in this mode (docs/protocol.md,
    # section 7, item 10).
    'replay': ('replay', 'pose', 'topology_map', 'monet', 'interpreter'),
}

# `up sim|robot --hybrid` (docs/hybrid.md): the conventional controller and the arbiter start
# before the bridge, and the bridge alone drives the arbiter's output instead of MoNet's.
HYBRID_NODES = ('controller', 'arbiter')
HYBRID_MODES = ('sim', 'robot')
BRIDGE_NODE = 'serial_bridge'
BRIDGE_REMAP = ('-r', f'{topics.COMMAND}:={topics.HYBRID_COMMAND}')
# `up --foxglove`: the Foxglove WebSocket server, after the stack's nodes.
FOXGLOVE_NODE = 'foxglove_server'
# `up --flight-recorder DIR`: the flight recorder (docs/flight_recorder.md), after the stack's
# nodes; off by default.
FLIGHT_RECORDER_NODE = 'flight_recorder'
# Every node `up` can start, in any mode and with any option.
ALL_NODES = tuple(sorted({n for names in MODES.values() for n in names}
                         | set(HYBRID_NODES) | {FOXGLOVE_NODE, FLIGHT_RECORDER_NODE}))
# Nodes `up` never starts, run by hand (`ros2 run monet_ros record`).
HAND_NODES = ('record',)
# Every node of the package: each is monet_ros/nodes/<name>.py with a console script <name>
# (setup.py; test_launch_plan.py checks the two agree).
NODES = tuple(sorted(set(ALL_NODES) | set(HAND_NODES)))
# The simulator's own nodes; every other node runs on the car and never imports the simulator
# (test_dependencies.py).
SIM_NODES = ('sim',)
CAR_NODES = tuple(n for n in NODES if n not in SIM_NODES)


def mode_nodes(mode, *, hybrid=False, foxglove=False, nodes=None, flight_recorder=False):
    """Return the names of the nodes ``up MODE`` starts, in start order.

    ``nodes`` narrows the mode's own node set (replay leaves out what the bag makes
    unnecessary); ``hybrid`` inserts HYBRID_NODES before the bridge, ``foxglove`` appends the
    Foxglove server, ``flight_recorder`` the flight recorder. An unknown mode, or ``hybrid``
    in a mode without a bridge, is a ValueError in one line.
    """
    if mode not in MODES:
        raise ValueError(f'unknown mode {mode!r}; choose one of {sorted(MODES)}')
    names = [n for n in MODES[mode] if nodes is None or n in nodes]
    if hybrid:
        if mode not in HYBRID_MODES or BRIDGE_NODE not in names:
            raise ValueError(f'--hybrid chooses the command the serial bridge drives, and '
                             f'{mode} runs no bridge (it never drives the car): use up sim '
                             '--hybrid or up robot --hybrid')
        k = names.index(BRIDGE_NODE)
        names[k:k] = HYBRID_NODES
    if foxglove:
        names.append(FOXGLOVE_NODE)
    if flight_recorder:
        names.append(FLIGHT_RECORDER_NODE)
    return tuple(names)


# What each mode sets itself, after config/<node>.yaml and --overlay (a later -p wins in rcl).
# sim: the simulator hosts a virtual Arduino and announces its pty on /sim/serial_port; the
# bridge opens that, and only a pseudo-terminal, so `up sim` can never drive a real board. It
# is armed from the start (the board is virtual). robot: the bridge opens config's `port`, never
# a port some topic announces.
SIM_PORT_TOPIC = topics.absolute(topics.SIM_PORT)
MODE_PARAMS = {
    'sim': {'sim': {'bridge': True},
            'serial_bridge': {'port_topic': SIM_PORT_TOPIC, 'require_pty': True,
                              'arm_on_start': True}},
    # robot: the control path (camera frame -> serial frame) on SCHED_FIFO, each node refusing
    # it with a WARN where the system does not allow it (nodes/priority.py; docs/performance.md)
    'robot': {'serial_bridge': {'port_topic': '', 'require_pty': False,
                                'realtime_priority': realtime.ROBOT_PRIORITY},
              'monet': {'realtime_priority': realtime.ROBOT_PRIORITY}},
    # pose dead-reckons between scans from the commands that drive the car
    # (motion_command_topic, docs/control.md); in a replay the stack's commands drive nothing,
    # so pose predicts at constant velocity as it did before the hint.
    'replay': {'pose': {'motion_command_topic': ''}, 'replay': {'play_command_topics': ''}},
}
# The mode's own settings that neither --param nor --overlay may change, and why.
_SIM_MAP = ('up sim exports the simulated world as this map: set sim.world, sim.seed, '
            'sim.obstacle_count instead')
_SIM_START = ('up sim starts pose where the sim starts the car: set sim.spawn, or '
              'sim.use_spawn_pose with sim.spawn_x/spawn_y/spawn_yaw, instead')
LOCKED = {
    'sim': {'serial_bridge': {
        'port': 'up sim drives the virtual Arduino on the pty the sim announces; a real board '
                'is driven by up robot',
        'port_topic': 'up sim takes the port from /sim/serial_port',
        'require_pty': 'up sim never opens a real device'},
        # The car nodes localise and route on the world the sim simulates, never another map.
        'pose': {'map_file': _SIM_MAP, 'use_initial_pose': _SIM_START, 'initial_x': _SIM_START,
                 'initial_y': _SIM_START, 'initial_yaw': _SIM_START},
        'topology_map': {'graph_file': "up sim exports the simulated world's road graph as "
                                       'this file: set sim.world instead'}},
    'robot': {'serial_bridge': {
        'port_topic': 'up robot opens the port its configuration names, never an announced one'}},
    'replay': {'replay': {'play_command_topics': 'up replay never drives: it plays no command, '
                                                 'arming or override topic'}},
}
# What --hybrid sets itself: in sim the car is driven through the bridge (which the arbiter
# feeds), never by the sim reading monet/command directly.
HYBRID_LOCKED = {
    'sim': {'sim': {'bridge': 'up sim --hybrid drives the simulated car through the bridge, '
                              'which drives hybrid/command, the arbiter output'}},
    'robot': {},
}
# Parameters rclpy declares on every node.
ROS_PARAMETERS = frozenset({'use_sim_time'})


# The stack's topics as a bag recorded in the root namespace names them (absolute).
CAMERA = topics.absolute(topics.CAMERA)
SCAN = topics.absolute(topics.SCAN)
POSE = topics.absolute(topics.POSE)
MAP = topics.absolute(topics.MAP)
INITIAL_POSE = topics.absolute(topics.INITIAL_POSE)
GOAL = topics.absolute(topics.GOAL)
LATENT = topics.absolute(topics.LATENT)


# Nodes whose normal exit ends the run without it being a failure: replay at the end of a bag,
# sim after its last scenario (exit_when_done).
FINITE_NODES = frozenset({'replay', 'sim'})

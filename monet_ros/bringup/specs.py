"""The stack's node processes: a plan per node and its command line.

The stack's node processes: one plan per node (``node_plans``: its module, namespace, params
files, parameter values and remaps), and the command line of each (``node_specs``).
"""
import dataclasses
import os
import pathlib
import sys
import typing

from monet_ros.bringup.inputs import robot_setup
from monet_ros.bringup.maps import check_robot_maps, sim_map_params
from monet_ros.bringup.namespaces import in_namespace, namespaced_params_file, ros_namespace
from monet_ros.bringup.params import (check_parameters, config_dir, overlays, param_text,
                                      TOPIC_OPTIONS, UP_SECTION, up_settings)
from monet_ros.bringup.replay_plan import replay_setup
from monet_ros.bringup.stack import (BRIDGE_NODE, BRIDGE_REMAP, FINITE_NODES,
                                     FLIGHT_RECORDER_NODE, mode_nodes, MODE_PARAMS)


@dataclasses.dataclass
class NodeSpec:
    """One node process: its name and the full command line."""

    name: str
    cmd: list
    finite: bool = False


@dataclasses.dataclass(frozen=True)
class NodePlan:
    """One node of the stack as it starts, whoever starts it (up, the launch file, the bench).

    ``params_files`` in order (config/<name>.yaml, then the overlays; namespaced copies in a
    namespace), then ``values`` (the mode's own settings and --param overrides) over them;
    ``remaps`` are (from, to) rules; ``finite``: its normal exit ends the run without failure.
    """

    name: str
    namespace: typing.Optional[str] = None
    params_files: tuple = ()
    values: dict = dataclasses.field(default_factory=dict)
    remaps: tuple = ()
    finite: bool = False

    @property
    def module(self):
        """The node's module, ``monet_ros.nodes.<name>`` (its console script is ``<name>``)."""
        return f'monet_ros.nodes.{self.name}'

    def command(self, python=sys.executable):
        """Return the node's command line: ``python -m <module> --ros-args ...``."""
        cmd = [python, '-m', self.module, '--ros-args']
        if self.namespace is not None:
            cmd += ['-r', f'__ns:={self.namespace}']
        for source, target in self.remaps:
            cmd += ['-r', f'{source}:={target}']
        for path in self.params_files:
            cmd += ['--params-file', path]
        for key, value in self.values.items():
            cmd += ['-p', f'{key}:={param_text(value)}']
        return cmd


def node_plans(mode, *, params=None, overlay=None, cfg_dir=None, nodes=None, map_dir=None,
               namespace=None, params_dir=None, hybrid=False, foxglove=False, remaps=(),
               flight_recorder=False):
    """Build the NodePlans of ``mode``; ``params`` maps node -> {param: value} overrides.

    ``nodes`` narrows the mode's node set (replay leaves out what the bag makes unnecessary).
    ``hybrid`` adds the controller and the arbiter and remaps the bridge's monet/command to
    hybrid/command (BRIDGE_REMAP, the bridge's command line only); ``foxglove`` adds the
    Foxglove server and ``flight_recorder`` the flight recorder (``mode_nodes``). ``remaps``
    ('from:=to' rules) go on every node's command line (``up robot`` on the drivers' topics:
    ``robot_setup``).
    Unknown parameters (misspelt names, in ``params`` or the ``overlay`` file), a missing or
    unreadable overlay and a parameter the mode sets itself (``LOCKED``) raise ValueError in
    one line before anything starts. The mode's own settings (``MODE_PARAMS``) go last.
    In sim mode pose and topology_map get the sim's world as map files written into
    ``map_dir`` (``sim_map_params``), which the caller keeps until the nodes have ended.
    With a ``namespace`` every node gets ``-r __ns:=/NS`` and its params files as copies under
    the namespace, written into ``params_dir`` (``namespaced_params_file``); a namespace that
    breaks the ROS name rules is a ValueError in one line.
    """
    names = list(mode_nodes(mode, hybrid=hybrid, foxglove=foxglove, nodes=nodes,
                            flight_recorder=flight_recorder))
    namespace = ros_namespace(namespace)
    if namespace is not None and params_dir is None:
        raise ValueError('a namespace needs a folder for the namespaced params files '
                         '(params_dir)')
    cfg_dir = pathlib.Path(cfg_dir) if cfg_dir else config_dir()
    params = params or {}
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise ValueError(f'--param names node(s) {unknown} that mode {mode!r} does not run '
                         f'({", ".join(names)})')
    overlay_keys = check_parameters(mode, names, params, overlay, cfg_dir, hybrid=hybrid)
    mode_params = {node: dict(values) for node, values in MODE_PARAMS[mode].items()}
    bridge = mode_params.get('serial_bridge', {})
    if bridge.get('port_topic'):
        # The sim announces its port in its namespace; the bridge looks for it there.
        bridge['port_topic'] = in_namespace(bridge['port_topic'], namespace)
    if mode == 'sim' and {'pose', 'topology_map'} & set(names):
        if map_dir is None:
            raise ValueError('sim mode needs a folder for the map files of the sim world '
                             '(map_dir)')
        for node, values in sim_map_params(map_dir, params=params, overlay=overlay,
                                           cfg_dir=cfg_dir).items():
            mode_params.setdefault(node, {}).update(values)
    files = {}

    def params_file(path):
        if namespace is None:
            return str(path)
        if path not in files:
            files[path] = str(namespaced_params_file(path, namespace, params_dir))
        return files[path]
    rules = [tuple(rule.split(':=', 1)) for rule in remaps]
    plans = []
    for name in names:
        node_remaps = []
        if hybrid and name in (BRIDGE_NODE, 'pose'):
            # Relative, so it also holds in a namespace: /car1/monet/command -> /car1/hybrid/...
            # pose follows the command the bridge drives for its motion hint (docs/control.md).
            node_remaps.append(tuple(BRIDGE_REMAP[1].split(':=', 1)))
        node_remaps += rules
        node_files = []
        base = cfg_dir / f'{name}.yaml'
        if base.is_file():
            node_files.append(params_file(base))
        node_files += [params_file(path) for path in overlays(overlay)]
        values = {key: value for key, value in mode_params.get(name, {}).items()
                  if key not in overlay_keys.get(name, ())}
        values.update(params.get(name, {}))
        plans.append(NodePlan(name=name, namespace=namespace, params_files=tuple(node_files),
                              values=values, remaps=tuple(node_remaps),
                              finite=name in FINITE_NODES))
    return plans


def node_specs(mode, *, python=sys.executable, **kwargs):
    """Return the NodeSpecs (command lines) of ``node_plans(mode, **kwargs)``."""
    return [NodeSpec(name=plan.name, cmd=plan.command(python), finite=plan.finite)
            for plan in node_plans(mode, **kwargs)]


@dataclasses.dataclass
class StackPlan:
    """What a mode starts: its node plans, the environment they add, and notes to print."""

    nodes: list
    env: dict = dataclasses.field(default_factory=dict)
    notes: list = dataclasses.field(default_factory=list)


def stack_plan(mode, *, params=None, overlay=None, bag=None, goal=None, namespace=None,
               map_dir=None, params_dir=None, hybrid=False, foxglove=False, cfg_dir=None,
               camera_topic=None, scan_topic=None, odom_topic=None, flight_recorder=None):
    """Plan ``mode`` whole, as ``monet-ros up`` and the launch file (monet.launch.py) run it.

    replay: the bag's inputs, topics and maps (``replay_setup``); robot: the drivers' topics
    (``robot_setup``) and the car's own map and graph (``check_robot_maps``); sim: the sim's
    world as map files. Then ``node_plans``. Every refusal is a ValueError in one line before
    anything starts; nothing here starts a process or touches the ROS graph.
    ``flight_recorder`` (a folder) adds the flight recorder writing its snapshots there.
    """
    params = {node: dict(values) for node, values in (params or {}).items()}
    namespace = ros_namespace(namespace)
    mode_nodes(mode, hybrid=hybrid, foxglove=foxglove)      # refuses replay --hybrid
    topics = {'camera_topic': camera_topic, 'scan_topic': scan_topic, 'odom_topic': odom_topic}
    nodes, remaps, notes, env = None, [], [], {}
    if mode == 'replay':
        if not bag:
            raise ValueError('replay mode needs a BAG argument')
        if not os.path.exists(bag):
            raise ValueError(f'{bag}: no such bag')
        setup = replay_setup(bag, goal=goal, params=params, overlay=overlay, map_dir=map_dir,
                             namespace=namespace, cfg_dir=cfg_dir, **topics)
        params, nodes, notes, env = setup.params, setup.nodes, setup.notes, dict(setup.env)
    elif bag or goal:
        raise ValueError(f'BAG and --goal only make sense in replay mode, not {mode}')
    elif mode == 'robot':
        setup = robot_setup(params, overlay, namespace=namespace, **topics)
        params, nodes, remaps, notes = setup.params, setup.nodes, setup.remaps, setup.notes
    else:
        given = [TOPIC_OPTIONS[key] for key, value in topics.items() if value is not None]
        given += [f"the overlay's {UP_SECTION}.{key}" for key in up_settings(overlay)]
        if given:
            raise ValueError(f'{", ".join(given)}: name the drivers\' topics (up robot) or '
                             f"the bag's (up replay); up {mode} runs its own")
    if flight_recorder:
        recorder = params.setdefault(FLIGHT_RECORDER_NODE, {})
        recorder['output_dir'] = str(flight_recorder)
        if mode == 'replay':
            recorder.setdefault('use_sim_time', True)     # bag time, as the replayed nodes
    plans = node_plans(mode, params=params, overlay=overlay, cfg_dir=cfg_dir, nodes=nodes,
                       map_dir=map_dir, namespace=namespace, params_dir=params_dir,
                       hybrid=hybrid, foxglove=foxglove, remaps=remaps,
                       flight_recorder=bool(flight_recorder))
    if mode == 'robot':
        check_robot_maps(params, overlay, cfg_dir=cfg_dir)
    return StackPlan(nodes=plans, env=env, notes=list(notes))

"""The stack's node processes: a plan per node and its command line.

The stack's node processes: one plan per node (``node_plans``: its module, namespace, params
files, parameter values and remaps), and the command line of each (``node_specs``).
"""
import dataclasses
import pathlib
import sys

from monet_ros.bringup.maps import sim_map_params
from monet_ros.bringup.namespaces import in_namespace, namespaced_params_file, ros_namespace
from monet_ros.bringup.params import check_parameters, config_dir, overlays, param_text
from monet_ros.bringup.stack import (BRIDGE_NODE, BRIDGE_REMAP, FINITE_NODES, mode_nodes,
                                     MODE_PARAMS)


@dataclasses.dataclass
class NodeSpec:
    """One node process: its name and the full command line."""

    name: str
    cmd: list
    finite: bool = False


def node_specs(mode, *, params=None, overlay=None, python=sys.executable, cfg_dir=None,
               nodes=None, map_dir=None, namespace=None, params_dir=None, hybrid=False,
               foxglove=False, remaps=()):
    """Build the NodeSpecs of ``mode``; ``params`` maps node -> {param: value} overrides.

    ``nodes`` narrows the mode's node set (replay leaves out what the bag makes unnecessary).
    ``hybrid`` adds the controller and the arbiter and remaps the bridge's monet/command to
    hybrid/command (BRIDGE_REMAP, the bridge's command line only); ``foxglove`` adds the
    Foxglove server (``mode_nodes``). ``remaps`` ('from:=to' rules) go on every node's
    command line (``up robot`` on the drivers' topics: ``robot_setup``).
    Unknown parameters (misspelt names, in ``params`` or the ``overlay`` file), a missing or
    unreadable overlay and a parameter the mode sets itself (``LOCKED``) raise ValueError in
    one line before anything starts. The mode's own settings (``MODE_PARAMS``) go last.
    In sim mode pose and topology_map get the sim's world as map files written into
    ``map_dir`` (``sim_map_params``), which the caller keeps until the nodes have ended.
    With a ``namespace`` every node gets ``-r __ns:=/NS`` and its params files as copies under
    the namespace, written into ``params_dir`` (``namespaced_params_file``); a namespace that
    breaks the ROS name rules is a ValueError in one line.
    """
    names = list(mode_nodes(mode, hybrid=hybrid, foxglove=foxglove, nodes=nodes))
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
    remap_args = [arg for rule in remaps for arg in ('-r', rule)]
    specs = []
    for name in names:
        cmd = [python, '-m', f'monet_ros.nodes.{name}', '--ros-args']
        if namespace is not None:
            cmd += ['-r', f'__ns:={namespace}']
        if hybrid and name in (BRIDGE_NODE, 'pose'):
            # Relative, so it also holds in a namespace: /car1/monet/command -> /car1/hybrid/...
            # pose follows the command the bridge drives for its motion hint (docs/control.md).
            cmd += list(BRIDGE_REMAP)
        cmd += list(remap_args)
        base = cfg_dir / f'{name}.yaml'
        if base.is_file():
            cmd += ['--params-file', params_file(base)]
        for path in overlays(overlay):
            cmd += ['--params-file', params_file(path)]
        values = {key: value for key, value in mode_params.get(name, {}).items()
                  if key not in overlay_keys.get(name, ())}
        values.update(params.get(name, {}))
        for key, value in values.items():
            cmd += ['-p', f'{key}:={param_text(value)}']
        specs.append(NodeSpec(name=name, cmd=cmd, finite=name in FINITE_NODES))
    return specs

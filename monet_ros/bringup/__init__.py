"""Bring-up: ``monet-ros up`` and the stack description it, the launch file and the bench share.

Where each thing lives (docs/architecture.md, "Where a change is made"):

- ``stack``: the nodes of each mode, the mode's own and locked parameters;
- ``specs``: one plan per node (module, namespace, params files, values, remaps) and its
  command line; the launch file turns the same plans into launch_ros ``Node`` actions;
- ``params``: config/<node>.yaml, overlays and ``--param``, checked before anything starts;
- ``namespaces``: ``--namespace`` names and namespaced params files;
- ``maps``: the sim world exported as map files, a collect bag's world, ``up robot``'s maps;
- ``inputs``: the camera, scan and odometry topics found in a bag or named for the drivers;
- ``replay_plan``: ``up replay``'s plan; ``transport``: Fast DDS shared memory for big frames;
- ``processes``: spawning, stop signals, the supervisor; ``domain``: one stack per domain;
- ``summary``: the per-node summary at the end of a run; ``up``: the command itself.

The names below are the package's public surface, re-exported from the modules that hold them.
"""
from monet_ros.bringup.domain import (DOMAIN_CHECK_S, DomainBusy, look_for_stack, stack_found,
                                      STACK_TOPICS, take_domain)
from monet_ros.bringup.inputs import bag_inputs, BagInputs, camera_streams, robot_setup, RobotSetup
from monet_ros.bringup.maps import (check_robot_maps, export_world, MAP_RESOLUTION,
                                    recorded_world, RecordedWorld, sim_map_params, WorldMaps)
from monet_ros.bringup.namespaces import in_namespace, namespaced_params_file, ros_namespace
from monet_ros.bringup.params import (check_parameters, config_dir, effective_parameters,
                                      known_parameters, overlays, param_text, parse_param,
                                      read_overlay, TOPIC_OPTIONS, UP_SECTION, up_settings)
from monet_ros.bringup.processes import (folder_reaper, release_reaper, ros_environment, spawn,
                                         stop_on_signals, StopSignal, Supervisor)
from monet_ros.bringup.replay_plan import replay_setup, ReplaySetup
from monet_ros.bringup.specs import node_specs, NodeSpec
from monet_ros.bringup.stack import (ALL_NODES, BRIDGE_NODE, BRIDGE_REMAP, CAMERA, FINITE_NODES,
                                     FOXGLOVE_NODE, GOAL, HYBRID_LOCKED, HYBRID_MODES,
                                     HYBRID_NODES, INITIAL_POSE, LATENT, LOCKED, MAP, mode_nodes,
                                     MODE_PARAMS, MODES, POSE, ROS_PARAMETERS, SCAN,
                                     SIM_PORT_TOPIC)
from monet_ros.bringup.summary import (finish_run, NO_DECISION_STATUS, node_summary,
                                       start_summary, stop_summary, summary_failures)
from monet_ros.bringup.transport import DDS_PROFILE_VARS, large_frame_transport, SHM_PROFILE
from monet_ros.bringup.up import add_arguments, run

__all__ = [
    'ALL_NODES', 'BRIDGE_NODE', 'BRIDGE_REMAP', 'CAMERA', 'DDS_PROFILE_VARS', 'DOMAIN_CHECK_S',
    'DomainBusy', 'FINITE_NODES', 'FOXGLOVE_NODE', 'GOAL', 'HYBRID_LOCKED', 'HYBRID_MODES',
    'HYBRID_NODES', 'INITIAL_POSE', 'LATENT', 'LOCKED', 'MAP', 'MAP_RESOLUTION', 'MODES',
    'MODE_PARAMS', 'NO_DECISION_STATUS', 'NodeSpec', 'POSE', 'ROS_PARAMETERS', 'SCAN',
    'SHM_PROFILE', 'SIM_PORT_TOPIC', 'STACK_TOPICS', 'TOPIC_OPTIONS', 'UP_SECTION', 'BagInputs',
    'RecordedWorld', 'ReplaySetup', 'RobotSetup', 'StopSignal', 'Supervisor', 'WorldMaps',
    'add_arguments', 'bag_inputs', 'camera_streams', 'check_parameters', 'check_robot_maps',
    'config_dir', 'effective_parameters', 'export_world', 'finish_run', 'folder_reaper',
    'in_namespace', 'known_parameters', 'large_frame_transport', 'look_for_stack', 'mode_nodes',
    'namespaced_params_file', 'node_specs', 'node_summary', 'overlays', 'param_text',
    'parse_param', 'read_overlay', 'recorded_world', 'release_reaper', 'replay_setup',
    'robot_setup', 'ros_environment', 'ros_namespace', 'run', 'sim_map_params', 'spawn',
    'stack_found', 'start_summary', 'stop_on_signals', 'stop_summary', 'summary_failures',
    'take_domain', 'up_settings',
]

"""``up replay BAG``'s plan.

``up replay BAG``'s plan: which nodes the bag needs, what replay plays and remaps, /clock and
use_sim_time, the recorded world's map files for a collect bag (``replay_setup``).
"""
import dataclasses
import os

from monet_ros.bringup.inputs import (bag_frame_bytes, bag_inputs, CAMERA_COMPRESSED, camera_plan,
                                      choose_odometry, overlay_choices, pose_inputs_plan,
                                      user_value)
from monet_ros.bringup.maps import export_world, recorded_world, ROBOT_MAPS
from monet_ros.bringup.namespaces import in_namespace, ros_namespace
from monet_ros.bringup.params import effective_parameters
from monet_ros.bringup.stack import CAMERA, GOAL, INITIAL_POSE, LATENT, MAP, MODES, POSE, SCAN
from monet_ros.bringup.transport import large_frame_transport


@dataclasses.dataclass
class ReplaySetup:
    """How ``up replay`` runs one bag: which nodes, their parameters, and what it told the user.

    The stack's inputs that the bag holds are played (camera, scan, initial pose, goal); a node
    whose input the bag lacks is left out and its recorded output played instead (no /scan: the
    recorded pose, or the recorded topology map). Bag time drives every node: the replay
    publishes /clock and the nodes run on use_sim_time, so their age checks compare bag stamps
    with bag time, whether the bag's clock started at 0 (the simulator) or hours ago (the car).
    """

    nodes: tuple
    params: dict               # node -> {parameter: value}
    notes: list                # lines for the user, 'warning: ...' for what is missing
    env: dict = dataclasses.field(default_factory=dict)   # for every node's environment


def replay_setup(bag_path, *, goal=None, params=None, overlay=None, cfg_dir=None,
                 map_dir=None, namespace=None, camera_topic=None, scan_topic=None,
                 odom_topic=None):
    """Plan the replay of ``bag_path``; ``params`` are the user's overrides (they win).

    The bag's names are absolute (as recorded in the root namespace); with a ``namespace``
    the replay node publishes them in it (nodes/replay.py, ``published_name``) and waits for
    the stack's topics there.

    Topics are found by type, whatever their names (``bag_inputs``): the camera (its one
    sensor_msgs/Image or CompressedImage stream) is remapped onto the stack's
    /camera/image_raw, or /camera/image_raw/compressed with monet's and the interpreter's
    image_transport 'compressed', and its CameraInfo (image_transport's name beside it) onto
    /camera/camera_info; the LaserScan onto /scan. Where pose runs, /tf_static and /tf play
    (the LiDAR mount) without the car's map -> odom and odom -> base_link, which pose
    publishes itself (``drop_transforms``), and a nav_msgs/Odometry topic plays as
    pose.odom_topic. ``camera_topic``, ``scan_topic`` and ``odom_topic`` (``--camera-topic``,
    ..., or the overlay's ``up`` section) choose where a bag has several; a
    ``replay.remap`` pair onto /camera/image_raw or /scan chooses alike, and any other pair
    plays its topic under the new name.

    pose needs a map (pose.map_file) and topology_map a road graph (topology_map.graph_file),
    from ``params``, ``overlay`` or config/. Where one is missing and the bag's collect.yaml
    (``monet-ros collect``) names its world, that world is exported into ``map_dir``
    (``export_world``); else a node without its file is left out when the bag holds what it
    would compute (/localization/pose, /topology_map), which is then played.
    Raises ValueError (one line) for a bag that cannot be opened, holds no camera frames or
    several streams of a kind with none chosen, or needs a map file that neither the user nor
    the bag gives.
    """
    from monet_ros.bags import messages as bagmsg
    from monet_ros.bags.reader import BagError, open_bag
    from monet_ros.bags.replay import parse_remaps
    from monet_ros.sim.collect import RECORDING_FILE
    params = {node: dict(values) for node, values in (params or {}).items()}
    chosen = overlay_choices(overlay, camera_topic=camera_topic, scan_topic=scan_topic,
                             odom_topic=odom_topic)
    given_remap = user_value('replay', 'remap', params, overlay)
    try:
        user_remap = parse_remaps(s.strip() for s in str(given_remap or '').split(',')
                                  if s.strip())
    except ValueError as exc:
        raise ValueError(f'--param replay.remap: {exc}') from None
    odom_choice, odom_option = choose_odometry(chosen, params, overlay)
    # A --param replay.remap pair onto the stack's camera or scan topic chooses as the option
    # does, over the overlay's up section.
    for key, option, targets in (('camera_topic', camera_topic, (CAMERA, CAMERA_COMPRESSED)),
                                 ('scan_topic', scan_topic, (SCAN,))):
        if option is None and any(new in targets for new in user_remap.values()):
            chosen[key] = None
    try:
        with open_bag(bag_path) as bag:
            topics = dict(bag.topics)
            inputs = bag_inputs(bag_path, topics, camera_topic=chosen['camera_topic'],
                                scan_topic=chosen['scan_topic'], odom_topic=odom_choice,
                                odom_option=odom_option, remap=user_remap)
            first_pose = _first(bag, POSE, topics, bagmsg.msg_to_pose)
            clock_gap = _stamp_gap(bag, topics, inputs.camera)
            frame_bytes = bag_frame_bytes(bag, topics, inputs.camera)
    except BagError as exc:
        raise ValueError(str(exc)) from None
    notes = []
    namespace = ros_namespace(namespace)
    has = {name for name, info in topics.items() if info.count}
    scan = inputs.scan
    # pose localises the scans; topology_map renders from pose's or the recorded poses.
    wants_pose, wants_graph = scan is not None, scan is not None or POSE in has
    files = {key: bool(str(effective_parameters(node, params, overlay, cfg_dir).get(key)
                           or '').strip())
             for node, key, _ in ROBOT_MAPS}
    needed = {'map_file': wants_pose and not files['map_file'],
              'graph_file': wants_graph and not files['graph_file']}
    if any(needed.values()):
        notes += _recorded_world_maps(bag_path, params, files, needed, map_dir)
    nodes = list(MODES['replay'])
    play, remap = [], {}
    notes += camera_plan(inputs, params, overlay, cfg_dir, play, remap)
    waits = [LATENT]
    run_graph = wants_graph and files['graph_file']
    missing = [(f'{node}.{key}', what) for node, key, what in ROBOT_MAPS
               if not files[key] and (wants_pose if node == 'pose' else wants_graph)]
    no_files = (f'no {" or ".join(name for name, _ in missing)} and the bag names no '
                f'simulator world (no {RECORDING_FILE})')
    drop = ''
    if run_graph and wants_pose and files['map_file']:
        play.append(scan)
        if scan != SCAN:
            remap[scan] = SCAN
        waits += [POSE, MAP]
        notes += pose_inputs_plan(inputs, params, overlay, play, namespace)
        pose = effective_parameters('pose', params, overlay, cfg_dir)
        if inputs.tf and pose.get('publish_tf', True):
            # pose publishes map -> odom -> base_link itself (REP-105): the car's localiser's
            # map -> odom would fight its estimate in every tf2 listener (RViz, Foxglove), and
            # the wheel driver's odom -> base_link is what pose publishes from the same odometry
            # (nodes/pose.py), so neither plays; every other transform does (the LiDAR mount).
            odom, base = (str(pose.get(key) or default).lstrip('/') for key, default in
                          (('odom_frame_id', 'odom'), ('base_frame_id', 'base_link')))
            drop = f'*->{odom},{odom}->{base}'
        if INITIAL_POSE in has:
            play.append(INITIAL_POSE)
        elif first_pose is not None and 'use_initial_pose' not in params.get('pose', {}):
            x, y, yaw, _ = first_pose
            params.setdefault('pose', {}).update(
                {'use_initial_pose': True, 'initial_x': x, 'initial_y': y, 'initial_yaw': yaw})
            notes.append(f'pose starts at the first recorded {POSE} ({x:.2f}, {y:.2f}, '
                         f'{yaw:.2f} rad)')
        elif not pose.get('use_initial_pose'):
            start = ('--param pose.use_initial_pose=true and pose.initial_x, initial_y, '
                     'initial_yaw')
            if pose.get('global_localisation'):
                # nodes/pose.py: no pose (and so no decision) until the search has converged.
                notes.append(f'warning: no {INITIAL_POSE} or {POSE} in the bag: pose searches '
                             'the whole map for the car (global localisation) and publishes '
                             f'nothing until it has found it; {start} start it at once')
            else:
                notes.append(f'warning: no {INITIAL_POSE} or {POSE} in the bag: pose waits '
                             f'for {INITIAL_POSE} (or give {start})')
    elif run_graph and POSE in has:
        nodes.remove('pose')
        play.append(POSE)
        waits.append(MAP)
        if wants_pose:
            notes.append(f'warning: {no_files}: playing the recorded {POSE} instead of '
                         f'localising {scan} (--param pose.map_file=MAP.yaml localises)')
        else:
            notes.append(f'warning: no {SCAN} in the bag: playing the recorded {POSE} instead '
                         'of localising')
    elif MAP in has:
        nodes.remove('pose')
        nodes.remove('topology_map')
        play.append(MAP)
        why = no_files if wants_graph else f'no {SCAN} or {POSE} in the bag'
        notes.append(f'warning: {why}: playing the recorded {MAP}')
    elif wants_graph:
        give = ' and '.join(f'--param {name}=... ({what})' for name, what in missing)
        raise ValueError(
            f'{bag_path}: {no_files}, and no recorded {POSE if run_graph else MAP} to play '
            f'instead: give {give}; `monet-ros export-map WORLD --out DIR` writes a simulator '
            'world as both')
    else:
        nodes.remove('pose')
        nodes.remove('topology_map')
        notes.append(f'warning: no {SCAN}, {POSE} or {MAP} in the bag: monet gets no topology '
                     'map and publishes no decision')
    if 'topology_map' in nodes:
        if goal is not None:
            params.setdefault('topology_map', {}).update(
                {'use_goal': True, 'goal_x': goal[0], 'goal_y': goal[1]})
            notes.append(f'goal ({goal[0]:g}, {goal[1]:g}) from --goal')
        elif GOAL in has:
            play.append(GOAL)
        else:
            notes.append(f'warning: no {GOAL} in the bag and no --goal X,Y: the topology map '
                         'shows the roads and no route')
    if clock_gap is not None and abs(clock_gap) > 1.0:
        notes.append(f'warning: {inputs.camera} header stamps are {clock_gap:+.1f} s from the '
                     'bag receive times (recorded without --use-sim-time?): the nodes will '
                     'judge the frames too old or too new')
    for old, new in inputs.extra_remap.items():
        if old not in play:
            play.append(old)
        remap[old] = new
    replay = params.setdefault('replay', {})
    replay['bag'] = os.path.abspath(bag_path)
    # The user's replay.remap was read into ``inputs`` (its camera or scan choice, its other
    # pairs): the node gets the whole plan's.
    replay['remap'] = ','.join(f'{old}:={new}' for old, new in remap.items())
    waits = [in_namespace(topic, namespace) for topic in waits]
    for key, value in (('topics', ','.join(play)), ('publish_clock', True),
                       ('wait_for_subscribers', 1), ('wait_for_topics', ','.join(waits)),
                       # Model loading can take a minute on a busy machine. Once every node is
                       # seen, give the pairs among them (and a listener started beside the
                       # stack) time to finish matching before the first frame.
                       ('wait_timeout_s', 120.0), ('delay_s', 2.0), ('drop_transforms', drop),
                       # The nodes run their /diagnostics timers on bag time: /clock runs on
                       # past the end until each has reported the last second (up's summary).
                       ('clock_tail_s', 1.5)):
        replay.setdefault(key, value)
    if not replay['remap']:
        del replay['remap']
    if not replay['drop_transforms']:
        del replay['drop_transforms']
    for node in nodes[1:]:
        params.setdefault(node, {}).setdefault('use_sim_time', True)
    unknown = sorted(set(params) - set(nodes))
    if unknown:
        raise ValueError(f'--param names node(s) {unknown} that this replay does not run '
                         f'({", ".join(nodes)})')
    shown = ', '.join(f'{old} as {remap[old]}' if old in remap else old
                      for old in replay['topics'].split(','))
    notes.insert(0, f'replaying {shown} of {bag_path} on bag time (/clock)')
    env, line = large_frame_transport(frame_bytes, cfg_dir)
    if line:
        notes.append(line)
    return ReplaySetup(tuple(nodes), params, notes, env)


def _recorded_world_maps(bag_path, params, files, needed, map_dir):
    """Export the world a collect bag names for the ``needed`` map files the user did not give.

    Sets ``params`` and ``files`` for them; returns the notes for the user ([] and nothing set
    when the bag names no world).
    """
    recorded = recorded_world(bag_path)
    if recorded is None:
        return []
    if map_dir is None:
        raise ValueError(f'{bag_path}: replaying on its recorded world needs a folder for the '
                         'map files (map_dir)')
    try:
        maps = export_world(recorded.world, map_dir, seed=recorded.seed)
    except ValueError as exc:
        raise ValueError(f'{bag_path}: recorded {exc}') from None
    notes = list(recorded.notes)
    if recorded.boxes is not None and len(maps.world.boxes) != recorded.boxes:
        notes.append(f'warning: world {recorded.world} seed {recorded.seed} has '
                     f'{len(maps.world.boxes)} boxes, the recording {recorded.boxes}: the map '
                     'differs from the world the bag was driven in')
    given = [f'{node}.{key}' for node, key, _ in ROBOT_MAPS if files[key]]
    exported = []
    for node, key, value in (('pose', 'map_file', maps.map_file),
                             ('topology_map', 'graph_file', maps.graph_file)):
        if needed[key]:
            params.setdefault(node, {})[key] = str(value)
            files[key] = True
            exported.append(node)
    notes.append(f'{" and ".join(exported)} on the recorded world {maps.world.name} seed '
                 f'{recorded.seed} ({recorded.path})'
                 + (f'; {" and ".join(given)} as given' if given else ''))
    return notes


def _first(bag, topic, topics, convert):
    if not topics.get(topic) or not topics[topic].count:
        return None
    return convert(next(bag.messages([topic])).decode())


def _stamp_gap(bag, topics, camera=CAMERA):
    """Seconds between the first camera frame's header stamp and its bag (receive) time."""
    from monet_ros.bags import messages as bagmsg
    if not topics.get(camera) or not topics[camera].count:
        return None
    msg = next(bag.messages([camera]))
    try:
        header = msg.decode().header
    except Exception:  # noqa: BLE001 - a frame that does not decode is the nodes' to report
        return None
    return (bagmsg.time_to_ns(header.stamp) - msg.stamp_ns) / 1e9

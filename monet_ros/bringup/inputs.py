"""Which topics feed the stack: found in a bag, or named for the car's drivers.

Which topics feed the stack: the one camera stream, CameraInfo, LaserScan and wheel odometry
found in a bag's metadata (``bag_inputs``), or named for the car's drivers by options or an
overlay's ``up`` section (``robot_setup``), and the remaps and parameters that put them onto
the stack's topics.
"""
import dataclasses

from monet_ros import topics as stack_topics
from monet_ros.bringup.namespaces import in_namespace, ros_namespace
from monet_ros.bringup.params import (effective_parameters, overlays, read_overlay, TOPIC_OPTIONS,
                                      up_settings)
from monet_ros.bringup.stack import CAMERA, MODES, SCAN


def bag_frame_bytes(bag, topics, camera):
    """Bytes of the camera's first recorded frame (its CDR)."""
    if not topics.get(camera) or not topics[camera].count:
        return 0
    return len(next(bag.messages([camera])).data)


# The stack's camera inputs as a bag recorded in the root namespace names them (absolute); the
# monet node subscribes camera/image_raw or, with image_transport 'compressed',
# camera/image_raw/compressed, and camera/camera_info (nodes/camera_feed.py).
CAMERA_COMPRESSED = stack_topics.absolute(stack_topics.CAMERA_COMPRESSED)
CAMERA_INFO = stack_topics.absolute(stack_topics.CAMERA_INFO)
TF, TF_STATIC = stack_topics.TF, stack_topics.TF_STATIC
# The bag's message types up replay looks for, as rosbag2 stores them.
IMAGE_TYPE, COMPRESSED_TYPE = 'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO_TYPE, SCAN_TYPE = 'sensor_msgs/msg/CameraInfo', 'sensor_msgs/msg/LaserScan'
ODOMETRY_TYPE, TF_TYPE = 'nav_msgs/msg/Odometry', 'tf2_msgs/msg/TFMessage'
# Image and Odometry topics the stack publishes itself, which a recording of a running stack
# holds beside its inputs (in any namespace): never the camera or the wheel odometry.
STACK_IMAGES = (stack_topics.MAP, stack_topics.SALIENCY, stack_topics.LIVE_VIEW)
STACK_ODOMETRY = (stack_topics.ODOMETRY,)


# --odom-topic NONE: play no wheel odometry (pose predicts without it).
NO_TOPIC = ('', 'none')


@dataclasses.dataclass
class BagInputs:
    """The stack's inputs found in one bag (``bag_inputs``); recorded names, None: absent."""

    camera: str                # the camera stream's topic
    transport: str             # 'raw' (sensor_msgs/Image) or 'compressed' (CompressedImage)
    camera_info: object        # its sensor_msgs/CameraInfo topic, or None
    scan: object               # the sensor_msgs/LaserScan topic, or None
    odom: object               # the nav_msgs/Odometry topic, or None
    tf: tuple                  # /tf_static and /tf where the bag holds them
    extra_remap: dict          # the user's replay.remap pairs that choose no input


def _msg_type(msgtype):
    """Return ``msgtype`` as rosbag2 names it, 'pkg/msg/Name' (old bags may say 'pkg/Name')."""
    parts = str(msgtype).strip().split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else str(msgtype).strip()


def _is_stack_output(name, outputs):
    return any(name == f'/{out}' or name.endswith(f'/{out}') for out in outputs)


def _is_depth(name):
    # realsense-ros's depth, aligned_depth_to_color and image_transport's compressedDepth:
    # distances, not the grey view the model was trained on.
    return any('depth' in token.lower() for token in name.split('/'))


def camera_streams(topics):
    """Return the bag's camera streams, [(topic, 'raw' | 'compressed')], one per stream.

    A stream is a sensor_msgs/Image or CompressedImage topic with messages that is not one of
    the stack's own outputs (STACK_IMAGES) or a depth stream; image_transport's
    ``<base>/compressed`` beside a raw ``<base>`` is the same stream, played raw.
    """
    streams = {}
    for name, info in sorted(topics.items()):
        kind = _msg_type(info.msgtype)
        if (not info.count or kind not in (IMAGE_TYPE, COMPRESSED_TYPE)
                or _is_stack_output(name, STACK_IMAGES) or _is_depth(name)):
            continue
        transport = 'raw' if kind == IMAGE_TYPE else 'compressed'
        base = name
        if transport == 'compressed' and name.endswith('/compressed'):
            base = name[:-len('/compressed')]
        if base not in streams or transport == 'raw':
            streams[base] = (name, transport)
    return sorted(streams.values())


def _of_type(topics, msgtype, exclude=()):
    return sorted(name for name, info in topics.items()
                  if info.count and _msg_type(info.msgtype) == msgtype
                  and not _is_stack_output(name, exclude))


def _pick(bag_path, what, option, found, wanted, valid):
    """Return the one of ``found`` (or ``wanted``, checked in ``valid``); else refuse, one line."""
    if wanted is not None:
        if wanted in valid:
            return wanted
        raise ValueError(f'{option} {wanted}: {bag_path} has no {what} of that name; it has '
                         + (', '.join(found) if found else 'none'))
    if len(found) > 1:
        raise ValueError(f'{bag_path}: {len(found)} {what}s in this bag ({", ".join(found)}): '
                         f'choose one with {option} TOPIC')
    return found[0] if found else None


def bag_inputs(bag_path, topics, *, camera_topic=None, scan_topic=None, odom_topic=None,
               odom_option='--odom-topic', remap=None):
    """Find the stack's inputs in a bag's ``topics`` ({name: reader TopicInfo}); a BagInputs.

    ``camera_topic``, ``scan_topic`` and ``odom_topic`` choose (odom_topic '' or 'none':
    none; ``odom_option`` names where it came from); ``remap`` ({old: new}, the user's
    replay.remap) chooses a camera or scan by its pair onto /camera/image_raw (or
    .../compressed) or /scan. Without a camera stream, with several of a kind and none chosen,
    or with a choice the bag lacks: ValueError, one line, naming the candidates and the option
    that chooses.
    """
    from monet_ros.bags.replay import command_topic_reason
    from monet_ros.sensors.camera_input import camera_info_topic
    extra = dict(remap or {})
    for old, new in list(extra.items()):
        key = ('camera_topic' if new in (CAMERA, CAMERA_COMPRESSED)
               else 'scan_topic' if new == SCAN else None)
        if key is None:
            if old not in topics:
                raise ValueError(f'--param replay.remap {old}:={new}: {bag_path} has no {old}; '
                                 f'it has {", ".join(sorted(topics))}')
            why = command_topic_reason(new, topics[old].msgtype)
            if why is not None:
                # The replay node would refuse it at start-up (bags/replay.py): say so now.
                raise ValueError(f'--param replay.remap {old}:={new}: {new} is {why}: up replay '
                                 'never drives a car')
            continue
        given = camera_topic if key == 'camera_topic' else scan_topic
        if given is not None and given != old:
            raise ValueError(f'--param replay.remap {old}:={new} and {TOPIC_OPTIONS[key]} '
                             f'{given} choose two different topics: give one')
        if key == 'camera_topic':
            camera_topic = old
        else:
            scan_topic = old
        del extra[old]
    streams = camera_streams(topics)
    names = [name for name, _ in streams]
    images = {name: ('raw' if _msg_type(info.msgtype) == IMAGE_TYPE else 'compressed')
              for name, info in topics.items()
              if info.count and _msg_type(info.msgtype) in (IMAGE_TYPE, COMPRESSED_TYPE)}
    if camera_topic is not None and camera_topic not in images \
            and camera_topic + '/compressed' in images:
        camera_topic += '/compressed'       # the stream by its base name: its one transport
    if camera_topic is None and not streams:
        raise ValueError(f'{bag_path}: no camera frames in this bag (no sensor_msgs/Image or '
                         f"CompressedImage topic with messages for the stack's {CAMERA}), "
                         f'nothing to decide on; it has {sorted(topics)}')
    camera = _pick(bag_path, 'camera stream', '--camera-topic', names, camera_topic, images)
    info = camera_info_topic(camera)
    info = info if info in _of_type(topics, CAMERA_INFO_TYPE) else None
    scans = _of_type(topics, SCAN_TYPE)
    scan = _pick(bag_path, 'LaserScan topic', '--scan-topic', scans, scan_topic, scans)
    odoms = _of_type(topics, ODOMETRY_TYPE, STACK_ODOMETRY)
    if odom_topic is not None and str(odom_topic).strip().lower() in NO_TOPIC:
        odom = None
    else:
        try:
            odom = _pick(bag_path, 'nav_msgs/Odometry topic', odom_option, odoms,
                         odom_topic, _of_type(topics, ODOMETRY_TYPE))
        except ValueError as exc:
            raise ValueError(f'{exc} (--odom-topic none: no wheel odometry)') from None
    tf = tuple(name for name in (TF_STATIC, TF) if name in _of_type(topics, TF_TYPE))
    return BagInputs(camera, images[camera], info, scan, odom, tf, extra)


def overlay_choices(overlay, **given):
    """Return ``up``'s topic choices: its options (``given``) over the overlays' ``up`` section."""
    chosen = dict(up_settings(overlay))
    chosen.update({key: value for key, value in given.items() if value is not None})
    for key in TOPIC_OPTIONS:
        chosen.setdefault(key, None)
    return chosen


def choose_odometry(chosen, params, overlay):
    """Return (topic, where it was given): --odom-topic, else a pose.odom_topic the user set.

    (--param, --overlay; '' is none, a relative name the bag's absolute one); else (None,
    '--odom-topic').
    """
    if chosen['odom_topic'] is not None:
        return chosen['odom_topic'], '--odom-topic'
    mine = user_value('pose', 'odom_topic', params, overlay)
    if mine is None:
        return None, '--odom-topic'
    mine = str(mine).strip()
    return ('/' + mine.lstrip('/') if mine else ''), 'pose.odom_topic'


def camera_plan(inputs, params, overlay, cfg_dir, play, remap):
    """Play the camera (and its CameraInfo) onto the stack's topics; return notes."""
    notes = []
    target = CAMERA_COMPRESSED if inputs.transport == 'compressed' else CAMERA
    play.append(inputs.camera)
    if inputs.camera != target:
        remap[inputs.camera] = target
    for node in ('monet', 'interpreter'):
        # Both subscribe the camera by image_transport's rule (nodes/camera_feed.py): the
        # bag's type decides, and a setting against it would subscribe a topic nothing plays.
        given = user_value(node, 'image_transport', params, overlay)
        if given is not None and str(given) != inputs.transport:
            kind = IMAGE_TYPE if inputs.transport == 'raw' else COMPRESSED_TYPE
            raise ValueError(f'{node}.image_transport {given!r}: {inputs.camera} is a {kind} '
                             f'topic, which needs {inputs.transport!r} (up replay sets it from '
                             'the bag: leave it out)')
        if inputs.transport != 'raw':
            params.setdefault(node, {})['image_transport'] = inputs.transport
    monet = effective_parameters('monet', params, overlay, cfg_dir)
    info_target = str(monet.get('camera_info_topic') or '').strip()
    uses_info = info_target and not float(monet.get('camera_hfov_deg') or 0.0) > 0
    if inputs.camera_info is not None and uses_info:
        play.append(inputs.camera_info)
        info_target = '/' + info_target.lstrip('/')
        if inputs.camera_info != info_target:
            remap[inputs.camera_info] = info_target
    elif uses_info and inputs.camera not in (CAMERA, CAMERA_COMPRESSED):
        notes.append(f'no CameraInfo beside {inputs.camera} in the bag: monet takes the '
                     "camera's field of view from the frame size (640x480: the training "
                     "camera; a D435i stream's size: that stream's), or from --param "
                     'monet.camera_hfov_deg=DEG')
    return notes


def pose_inputs_plan(inputs, params, overlay, play, namespace):
    """Play /tf_static, /tf and the wheel odometry for pose; return notes."""
    notes = []
    play.extend(inputs.tf)
    if inputs.odom is not None:
        play.append(inputs.odom)
        if user_value('pose', 'odom_topic', params, overlay) is None:
            # Where the replay publishes it (nodes/replay.py, published_name).
            params.setdefault('pose', {})['odom_topic'] = in_namespace(inputs.odom, namespace)
            notes.append(f'pose takes {inputs.odom} (nav_msgs/Odometry) as its motion prior')
    return notes


def user_value(node, key, params, overlay):
    """``node.key`` where the user set it (--param over --overlay), else None."""
    if key in (params.get(node) or {}):
        return params[node][key]
    return _overlay_value(node, key, overlay) if overlay is not None else None


def _overlay_value(node, key, overlay):
    found = None
    for path in overlays(overlay):
        sections = read_overlay(path)
        for section in ('/**', node):
            if key in sections.get(section, {}):
                found = sections[section][key]
    return found


@dataclasses.dataclass
class RobotSetup:
    """How ``up robot`` runs on the car's drivers: which nodes, parameters, remap rules."""

    nodes: object              # the node names (None: the mode's own, camera node included)
    params: dict               # node -> {parameter: value}
    remaps: list               # 'from:=to' rules for every node's command line
    notes: list                # lines for the user


def robot_setup(params=None, overlay=None, *, camera_topic=None, scan_topic=None,
                odom_topic=None, namespace=None):
    """Plan ``up robot`` on the drivers' own topics; ``params`` are the user's (they win).

    ``camera_topic`` (``--camera-topic``, or the overlay's ``up`` section, e.g. realsense-ros's
    /camera/camera/infra1/image_rect_raw in config/realsense_d435i.yaml): the driver publishes
    the camera, so the camera node is not started, and every node's camera/image_raw (or, for a
    ``.../compressed`` topic, camera/image_raw/compressed with monet's and the interpreter's
    image_transport 'compressed') and camera/camera_info are remapped onto the topic and the
    CameraInfo beside it (image_transport's name). ``scan_topic``: scan is remapped onto it
    (urg_node publishes /scan, the stack's own name). ``odom_topic``: pose.odom_topic. In a
    namespace the drivers' topics are taken in it (relative), as the stack's own.
    """
    from monet_ros.sensors.camera_input import camera_info_topic
    params = {node: dict(values) for node, values in (params or {}).items()}
    chosen = overlay_choices(overlay, camera_topic=camera_topic, scan_topic=scan_topic,
                             odom_topic=odom_topic)
    namespace = ros_namespace(namespace)
    nodes, remaps, notes = None, [], []

    def name(topic):
        return in_namespace('/' + str(topic).strip().lstrip('/'), namespace)
    camera = chosen['camera_topic']
    if camera:
        transport = 'compressed' if camera.rstrip('/').endswith('/compressed') else 'raw'
        info = camera_info_topic('/' + camera.lstrip('/'))
        stack = CAMERA_COMPRESSED if transport == 'compressed' else CAMERA
        remaps += [f'{stack.lstrip("/")}:={name(camera)}',
                   f'{CAMERA_INFO.lstrip("/")}:={name(info)}']
        for node in ('monet', 'interpreter'):
            given = user_value(node, 'image_transport', params, overlay)
            if given is not None and str(given) != transport:
                raise ValueError(f'{node}.image_transport {given!r}: the camera topic {camera} '
                                 f'is image_transport {transport!r} (a name ending in '
                                 '/compressed is a CompressedImage): leave it out')
            if transport != 'raw':
                params.setdefault(node, {})['image_transport'] = transport
        nodes = tuple(n for n in MODES['robot'] if n != 'camera')
        notes.append(f'camera from the driver: {name(camera)} (image_transport {transport}) '
                     f'and {name(info)}; the camera node is not started')
    scan = chosen['scan_topic']
    if scan and '/' + scan.lstrip('/') != SCAN:
        remaps.append(f'{SCAN.lstrip("/")}:={name(scan)}')
        notes.append(f'scans from {name(scan)}')
    odom = chosen['odom_topic']
    if odom and odom.lower() not in NO_TOPIC and \
            user_value('pose', 'odom_topic', params, overlay) is None:
        params.setdefault('pose', {})['odom_topic'] = name(odom)
    return RobotSetup(nodes, params, remaps, notes)

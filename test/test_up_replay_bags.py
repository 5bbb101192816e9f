"""Bags of a car with a RealSense D435i and a Hokuyo UST-20LX, as their drivers record them.

Written with rosbags (an independent writer, not the project's) in the drivers' own names,
encodings, sizes, frame names and QoS, so that ``monet-ros up replay`` is tried on what a real
car leaves on disk (issue 21). The other test/test_up_replay_*.py files import the writers here;
the tests in this file check the bags themselves and ``up replay --print``'s plan for them
(fast: no node starts).

- realsense-ros 4.5x (``ros2 launch realsense2_camera rs_launch.py``, camera_namespace and
  camera_name ``camera``): infra1 ``/camera/camera/infra1/image_rect_raw`` mono8 848x480 in
  ``camera_infra1_optical_frame``; colour ``/camera/camera/color/image_raw`` rgb8 1280x720 in
  ``camera_color_optical_frame``; each with its ``.../camera_info`` (plumb_bob, the pinhole of
  the stream's field of view: 87 deg infrared, 69 deg colour, the D435i datasheet's), offered
  reliable and volatile (the driver's SYSTEM_DEFAULT QoS); image_transport's compressed
  publisher ``<base>/compressed`` (sensor_msgs/CompressedImage, format
  ``rgb8; jpeg compressed bgr8`` as compressed_image_transport writes it).
- urg_node on a UST-20LX: ``/scan`` in frame ``laser``, 1081 beams over 270 deg at 40 Hz,
  range_min 0.02 m, range_max 60 m, no echo as inf.
- robot_state_publisher: ``/tf_static`` once at the start (reliable, transient local) with the
  LiDAR at x 0.2 m, z 0.1 m and yaw +90 deg on base_link.
- a wheel-odometry driver: ``/odom`` (nav_msgs/Odometry, odom -> base_link, 50 Hz) and the same
  transform on ``/tf``; the car's own localiser's map -> odom on ``/tf`` too, at a place
  (MAP_ODOM_XY) the stack never puts it, so a test sees whether ``up replay`` let it through.

The frames are the simulator's camera (sim/camera.py) rendered at each stream's size and field
of view along the drive, the scans env1's walls seen from the mount: the stack localises them
on env1's map (``monet-ros export-map env1``).
"""
import functools
import math
import pathlib
import subprocess
import sys
import tempfile

import cv2
import numpy as np
import pytest
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from test_pose_tf_bags import T, write_bag  # the one rosbags bag writer, and its typestore
import yaml

from monet_ros import bringup
from monet_ros.bags.reader import open_bag
from monet_ros.sim.camera import Camera, CameraConfig
from monet_ros.sim.world import load_world

T0 = 1_700_000_000_000_000_000          # a car's clock: bag time hours ago, not the sim's 0
NS = 10**9

RS = '/camera/camera'
INFRA1, INFRA1_INFO = f'{RS}/infra1/image_rect_raw', f'{RS}/infra1/camera_info'
INFRA2 = f'{RS}/infra2/image_rect_raw'
COLOR, COLOR_INFO = f'{RS}/color/image_raw', f'{RS}/color/camera_info'
DEPTH = f'{RS}/depth/image_rect_raw'
SCAN, TF, TF_STATIC, ODOM = '/scan', '/tf', '/tf_static', '/odom'
# The stack's camera topic, where the record node (and a user's remap) puts a camera.
STACK_CAMERA = '/camera/image_raw'

IMAGE, COMPRESSED = 'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO, LASER_SCAN = 'sensor_msgs/msg/CameraInfo', 'sensor_msgs/msg/LaserScan'
TF_MESSAGE, ODOMETRY = 'tf2_msgs/msg/TFMessage', 'nav_msgs/msg/Odometry'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'

# (encoding, width, height, horizontal field of view in degrees, optical frame) per stream.
STREAMS = {
    'infra1': ('mono8', 848, 480, 87.0, 'camera_infra1_optical_frame'),
    'infra2': ('mono8', 848, 480, 87.0, 'camera_infra2_optical_frame'),
    'color': ('rgb8', 1280, 720, 69.0, 'camera_color_optical_frame'),
}
TOPICS = {'infra1': (INFRA1, INFRA1_INFO), 'infra2': (INFRA2, f'{RS}/infra2/camera_info'),
          'color': (COLOR, COLOR_INFO)}
# The UST-20LX on urg_node, mounted at yaw +90 deg.
UST_BEAMS, UST_INCREMENT, UST_ANGLE_MIN = 1081, math.radians(0.25), math.radians(-135.0)
LIDAR_MOUNT = (0.2, 0.0, 0.1, math.pi / 2)      # x, y, z, yaw on base_link
SCAN_HZ, ODOM_HZ = 40, 50
# Where the car's own localiser (AMCL, say) put map -> odom: far from anything in env1.
MAP_ODOM_XY = (123.0, 456.0)
_INFINITE = QosTime(9223372036, 854775807)


def bag_qos(*, reliable=True, latched=False, depth=10):
    """One offered QoS profile as ``ros2 bag record`` stores it."""
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


CAMERA_QOS = bag_qos(depth=10)            # realsense-ros SYSTEM_DEFAULT: reliable, volatile
SCAN_QOS = bag_qos(depth=20)              # urg_node2 QoS(20)
TF_STATIC_QOS = bag_qos(latched=True, depth=1)
TF_QOS = bag_qos(depth=100)
ODOM_QOS = bag_qos(depth=10)


def header(stamp_ns, frame):
    """A std_msgs/Header."""
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=stamp_ns // NS, nanosec=stamp_ns % NS),
        frame_id=frame)


def _quaternion(yaw):
    return T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                             w=math.cos(yaw / 2))


def transform(stamp_ns, parent, child, x, y, z, yaw):
    """A geometry_msgs/TransformStamped in the plane (plus a height)."""
    return T['geometry_msgs/msg/TransformStamped'](
        header=header(stamp_ns, parent), child_frame_id=child,
        transform=T['geometry_msgs/msg/Transform'](
            translation=T['geometry_msgs/msg/Vector3'](x=x, y=y, z=z),
            rotation=_quaternion(yaw)))


def camera_info(stamp_ns, stream):
    """The stream's CameraInfo as realsense-ros fills it (plumb_bob, no distortion)."""
    _, width, height, hfov, frame = STREAMS[stream]
    f = 0.5 * width / math.tan(math.radians(0.5 * hfov))
    cx, cy = 0.5 * width, 0.5 * height
    return T['sensor_msgs/msg/CameraInfo'](
        header=header(stamp_ns, frame), height=height, width=width,
        distortion_model='plumb_bob', d=np.zeros(5),
        k=np.array([f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]),
        r=np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        p=np.array([f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0, binning_y=0,
        roi=T['sensor_msgs/msg/RegionOfInterest'](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def image(stamp_ns, stream, grey):
    """A raw sensor_msgs/Image of ``grey`` (H, W) in the stream's encoding."""
    encoding, width, height, _, frame = STREAMS[stream]
    pixels = grey if encoding == 'mono8' else np.repeat(grey[:, :, None], 3, axis=2)
    channels = 1 if encoding == 'mono8' else 3
    return T['sensor_msgs/msg/Image'](
        header=header(stamp_ns, frame), height=height, width=width, encoding=encoding,
        is_bigendian=0, step=width * channels,
        data=np.ascontiguousarray(pixels, dtype=np.uint8).reshape(-1))


def compressed(stamp_ns, stream, grey, frame=None):
    """A jpeg sensor_msgs/CompressedImage of ``grey`` as compressed_image_transport writes it."""
    encoding, _, _, _, optical = STREAMS[stream]
    pixels = grey if encoding == 'mono8' else cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    ok, jpeg = cv2.imencode('.jpg', pixels, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return T['sensor_msgs/msg/CompressedImage'](
        header=header(stamp_ns, frame or optical),
        format=f'{encoding}; jpeg compressed ' + ('mono8' if encoding == 'mono8' else 'bgr8'),
        data=np.frombuffer(jpeg.tobytes(), dtype=np.uint8))


def laser_scan(stamp_ns, ranges):
    """A UST-20LX LaserScan as urg_node fills it."""
    n = len(ranges)
    return T['sensor_msgs/msg/LaserScan'](
        header=header(stamp_ns, 'laser'), angle_min=UST_ANGLE_MIN,
        angle_max=UST_ANGLE_MIN + UST_INCREMENT * (n - 1), angle_increment=UST_INCREMENT,
        time_increment=0.025 / 1440, scan_time=0.025, range_min=0.02, range_max=60.0,
        ranges=np.asarray(ranges, dtype=np.float32), intensities=np.zeros(0, np.float32))


def odometry(stamp_ns, x, y, yaw, vx, wz):
    """A nav_msgs/Odometry of the wheel driver (odom -> base_link)."""
    cov = np.zeros(36)
    cov[[0, 7, 35]] = 1e-3
    return T['nav_msgs/msg/Odometry'](
        header=header(stamp_ns, 'odom'), child_frame_id='base_link',
        pose=T['geometry_msgs/msg/PoseWithCovariance'](
            pose=T['geometry_msgs/msg/Pose'](
                position=T['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
                orientation=_quaternion(yaw)), covariance=cov),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](
            twist=T['geometry_msgs/msg/Twist'](
                linear=T['geometry_msgs/msg/Vector3'](x=vx, y=0.0, z=0.0),
                angular=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=wz)),
            covariance=cov))


@functools.lru_cache(maxsize=1)
def start_pose():
    """env1's 'start' spawn, where every drive here starts (the world loaded once: a bag's
    odometry asked for it once a message, 1,500 world loads, 138 of the 141 s a bag took)."""
    return tuple(float(v) for v in load_world('env1', seed=0).spawn_pose('start'))


def drive(seconds, hz, speed=0.6, turn_rate=0.05):
    """{t_ns: (x, y, yaw)} of the car every 1/hz s along a gentle arc from env1's start."""
    x0, y0, yaw0 = start_pose()
    out = {}
    for k in range(int(round(seconds * hz))):
        t = k / hz
        yaw = yaw0 + turn_rate * t
        # The arc of constant speed and turn rate, exactly (no Euler drift between rates).
        if turn_rate:
            x = x0 + speed / turn_rate * (math.sin(yaw) - math.sin(yaw0))
            y = y0 - speed / turn_rate * (math.cos(yaw) - math.cos(yaw0))
        else:
            x, y = x0 + speed * t * math.cos(yaw0), y0 + speed * t * math.sin(yaw0)
        out[T0 + int(round(t * NS))] = (x, y, yaw)
    return out


def _in_odom(pose):
    """``pose`` (map) in the wheel odometry's frame, whose origin is the start pose."""
    x0, y0, yaw0 = start_pose()
    dx, dy = pose[0] - x0, pose[1] - y0
    c, s = math.cos(-yaw0), math.sin(-yaw0)
    return c * dx - s * dy, s * dx + c * dy, pose[2] - yaw0


def _renderer(world, stream):
    _, width, height, hfov, _ = STREAMS[stream]
    return Camera(world, CameraConfig(width=width, height=height, hfov_deg=hfov,
                                      horizon_row=0.5 * height))


def car_bag(path, *, cameras=('infra1',), seconds=3.0, camera_hz=15, lidar=True, tf=True,
            odom=True, info=True, turn_rate=0.05):
    """A drive from env1's start as the car records it; returns the bag's path.

    ``cameras`` names the streams and how each is recorded: 'infra1', 'color' (raw, under
    realsense-ros's names), 'color/compressed' (image_transport's ``<base>/compressed``
    only), 'infra1/compressed', or 'as_stack_raw' (jpeg CompressedImage frames under the
    stack's /camera/image_raw, the issue's silent case, with no CameraInfo). ``info``: each
    stream's camera_info beside it; ``lidar``, ``tf``, ``odom``: /scan, /tf_static and /tf,
    /odom; ``turn_rate``: of the drive's arc, rad/s (0: straight ahead).
    """
    world = load_world('env1', seed=0)
    topics = {}
    frames_at = drive(seconds, camera_hz, turn_rate=turn_rate)
    for entry in cameras:
        stream, _, how = entry.partition('/')
        if stream == 'as_stack_raw':
            render = Camera(world, CameraConfig())
            msgs = [(t, compressed(t, 'infra1', render.render(p), frame='camera'))
                    for t, p in frames_at.items()]
            topics[STACK_CAMERA] = (COMPRESSED, CAMERA_QOS, msgs)
            continue
        render = _renderer(world, stream)
        image_topic, info_topic = TOPICS[stream]
        if how == 'compressed':
            msgs = [(t, compressed(t, stream, render.render(p))) for t, p in frames_at.items()]
            topics[image_topic + '/compressed'] = (COMPRESSED, CAMERA_QOS, msgs)
        else:
            msgs = [(t, image(t, stream, render.render(p))) for t, p in frames_at.items()]
            topics[image_topic] = (IMAGE, CAMERA_QOS, msgs)
        if info:
            topics[info_topic] = (CAMERA_INFO, CAMERA_QOS,
                                  [(t, camera_info(t, stream)) for t in frames_at])
    if lidar:
        truth = drive(seconds, SCAN_HZ, turn_rate=turn_rate)
        mx, my, _, myaw = LIDAR_MOUNT
        angles = UST_ANGLE_MIN + UST_INCREMENT * np.arange(UST_BEAMS)
        msgs = []
        for t, (x, y, yaw) in truth.items():
            c, s = math.cos(yaw), math.sin(yaw)
            origin = (x + c * mx - s * my, y + s * mx + c * my)
            world_angles = yaw + myaw + angles
            dirs = np.stack([np.cos(world_angles), np.sin(world_angles)], axis=1)
            ranges = world.cast_rays(origin, dirs, max_range=60.0).distance
            ranges = np.where(ranges > 20.0, np.inf, ranges)    # the UST-20LX's reach
            msgs.append((t, laser_scan(t, ranges)))
        topics[SCAN] = (LASER_SCAN, SCAN_QOS, msgs)
    if tf:
        mx, my, mz, myaw = LIDAR_MOUNT
        static = T['tf2_msgs/msg/TFMessage'](transforms=[
            transform(T0, 'base_link', 'laser', mx, my, mz, myaw),
            transform(T0, 'base_link', 'camera_link', 0.25, 0.0, 0.2, 0.0)])
        topics[TF_STATIC] = (TF_MESSAGE, TF_STATIC_QOS, [(T0 - 10**6, static)])
    if odom:
        path_odom = drive(seconds, ODOM_HZ, turn_rate=turn_rate)
        odoms, tfs = [], []
        for t, pose in path_odom.items():
            ox, oy, oyaw = _in_odom(pose)
            odoms.append((t, odometry(t, ox, oy, oyaw, 0.6, turn_rate)))
            if tf:
                tfs.append((t, T['tf2_msgs/msg/TFMessage'](transforms=[
                    transform(t, 'odom', 'base_link', ox, oy, 0.0, oyaw)])))
                if len(tfs) % 5 == 1:      # the localiser's map -> odom, at 10 Hz
                    tfs.append((t + 1000, T['tf2_msgs/msg/TFMessage'](transforms=[
                        transform(t, 'map', 'odom', *MAP_ODOM_XY, 0.0, 0.0)])))
        topics[ODOM] = (ODOMETRY, ODOM_QOS, odoms)
        if tf:
            topics[TF] = (TF_MESSAGE, TF_QOS, tfs)
    return write_bag(path, topics)


def start_params():
    """--param arguments that start pose at the drive's start (no global localisation here)."""
    x, y, yaw = start_pose()
    return ['--param', 'pose.use_initial_pose=true', '--param', f'pose.initial_x={x}',
            '--param', f'pose.initial_y={y}', '--param', f'pose.initial_yaw={yaw}']


def monet_ros():
    """The installed ``monet-ros`` command beside this interpreter (as the README runs it)."""
    exe = pathlib.Path(sys.executable).parent / 'monet-ros'
    return [str(exe)] if exe.exists() else [sys.executable, '-c',
                                            'import sys; from monet_ros.cli import main; '
                                            'sys.exit(main())']


def export_env1(out):
    """--param arguments for env1's map and graph, written by ``monet-ros export-map``."""
    subprocess.run([*monet_ros(), 'export-map', 'env1', '--out', str(out)], check=True,
                   stdout=subprocess.DEVNULL)
    return ['--param', f'pose.map_file={out / "env1.yaml"}',
            '--param', f'topology_map.graph_file={out / "env1_graph.geojson"}']


def printed(capsys, *argv):
    """`up replay ARGV --print`: (exit code, {node: its command line}, stdout, stderr)."""
    from monet_ros import cli
    with tempfile.TemporaryDirectory() as scratch:
        code = cli.main(['up', 'replay', *map(str, argv), '--print', '--map-dir', scratch])
    out = capsys.readouterr()
    lines = {ln.split(':', 1)[0]: ln for ln in out.out.splitlines() if ': ' in ln}
    return code, lines, out.out, out.err


def ros_args(line):
    """The -p values and -r remaps of one printed command line: ({key: value}, {from: to})."""
    words = line.split()
    params = {key: yaml.safe_load(value) if value.startswith("'") else value
              for key, value in (words[k + 1].split(':=', 1) for k in range(len(words) - 1)
                                 if words[k] == '-p')}
    remaps = dict(words[k + 1].split(':=', 1) for k in range(len(words) - 1)
                  if words[k] == '-r')
    return params, remaps


# Fake map files: `up replay --print` names them and never opens them.
CAR_MAPS = ('--param', 'pose.map_file=/maps/track.yaml',
            '--param', 'topology_map.graph_file=/maps/track_graph.geojson')


@pytest.fixture(scope='module')
def small_bags(tmp_path_factory):
    """Short bags (1 s, 5 frames) of each layout, for the plan: {name: path}."""
    root = tmp_path_factory.mktemp('up_replay_plan')
    layouts = {'infra1': ('infra1',), 'color': ('color',), 'compressed': ('color/compressed',),
               'as_stack_raw': ('as_stack_raw',), 'two': ('infra1', 'color'),
               'raw_and_compressed': ('color', 'color/compressed')}
    return {name: car_bag(root / name, cameras=cams, seconds=1.0, camera_hz=5)
            for name, cams in layouts.items()}


@pytest.mark.slow
def test_the_bags_hold_the_drivers_names_types_and_sizes(small_bags):
    """What the other tests replay is what realsense-ros, urg_node and the car record."""
    with open_bag(small_bags['infra1']) as bag:
        assert {n: i.msgtype for n, i in bag.topics.items()} == {
            INFRA1: IMAGE, INFRA1_INFO: CAMERA_INFO, SCAN: LASER_SCAN, TF_STATIC: TF_MESSAGE,
            TF: TF_MESSAGE, ODOM: ODOMETRY}
        frame = next(bag.messages([INFRA1])).decode()
        assert (frame.encoding, frame.width, frame.height) == ('mono8', 848, 480)
        assert frame.header.frame_id == 'camera_infra1_optical_frame'
        assert next(bag.messages([SCAN])).decode().header.frame_id == 'laser'
        static = next(bag.messages([TF_STATIC])).decode()
        mount = next(t for t in static.transforms if t.child_frame_id == 'laser')
        assert abs(2 * math.atan2(mount.transform.rotation.z, mount.transform.rotation.w)
                   - math.pi / 2) < 1e-9
    with open_bag(small_bags['color']) as bag:
        frame = next(bag.messages([COLOR])).decode()
        assert (frame.encoding, frame.width, frame.height) == ('rgb8', 1280, 720)
    with open_bag(small_bags['compressed']) as bag:
        assert bag.topics[COLOR + '/compressed'].msgtype == COMPRESSED
        assert 'jpeg' in next(bag.messages([COLOR + '/compressed'])).decode().format
    with open_bag(small_bags['as_stack_raw']) as bag:
        assert bag.topics[STACK_CAMERA].msgtype == COMPRESSED


@pytest.mark.parametrize('layout,camera,transport', [
    ('infra1', INFRA1, 'raw'), ('color', COLOR, 'raw'),
    ('compressed', COLOR + '/compressed', 'compressed'),
    ('as_stack_raw', STACK_CAMERA, 'compressed'),
    ('raw_and_compressed', COLOR, 'raw')])
def test_up_replay_finds_the_camera_scan_tf_and_odometry(capsys, small_bags, layout, camera,
                                                         transport):
    """Each camera form is found, by its type, and remapped onto the stack's camera topic.

    Before issue 21 every one of these was refused ("no /camera/image_raw messages in this
    bag"), or (as_stack_raw) planned as a raw Image the monet node never matched.
    """
    code, lines, out, err = printed(capsys, small_bags[layout], *CAR_MAPS)
    assert code == 0, err
    replay, _ = ros_args(lines['replay'])
    played = replay['topics'].split(',')
    remaps = dict(pair.split(':=') for pair in replay['remap'].split(',') if pair)
    target = STACK_CAMERA + ('/compressed' if transport == 'compressed' else '')
    assert camera in played and remaps.get(camera, camera) == target, replay
    monet, _ = ros_args(lines['monet'])
    assert monet.get('image_transport', 'raw') == transport, lines['monet']
    if layout != 'as_stack_raw':
        info = COLOR_INFO if 'color' in camera else INFRA1_INFO
        assert info in played and remaps[info] == '/camera/camera_info', replay
    # The LiDAR as recorded, the mount from /tf_static, the wheel odometry as pose's prior.
    for topic in (SCAN, TF_STATIC, TF, ODOM):
        assert topic in played, (topic, replay)
    pose, _ = ros_args(lines['pose'])
    assert pose['odom_topic'] == ODOM, lines['pose']
    # The car's map -> odom and odom -> base_link are the stack's pose node's own.
    assert replay['drop_transforms'] == '*->odom,odom->base_link', replay
    assert 'wait_for_topics' in replay and 'wait_timeout_s' in replay


def tiny_bag(path, topics, n=2):
    """A bag of ``topics`` ({name: msgtype}), ``n`` small messages each, for the plan only."""
    makers = {
        IMAGE: lambda t: T['sensor_msgs/msg/Image'](
            header=header(t, 'cam'), height=2, width=2, encoding='mono8', is_bigendian=0,
            step=2, data=np.zeros(4, np.uint8)),
        COMPRESSED: lambda t: compressed(t, 'infra1', np.zeros((8, 8), np.uint8)),
        CAMERA_INFO: lambda t: camera_info(t, 'infra1'),
        LASER_SCAN: lambda t: laser_scan(t, np.ones(UST_BEAMS)),
        ODOMETRY: lambda t: odometry(t, 0.0, 0.0, 0.0, 0.0, 0.0),
        TF_MESSAGE: lambda t: T['tf2_msgs/msg/TFMessage'](transforms=[
            transform(t, 'base_link', 'laser', *LIDAR_MOUNT)]),
        POSE_STAMPED: lambda t: T['geometry_msgs/msg/PoseStamped'](
            header=header(t, 'map'), pose=T['geometry_msgs/msg/Pose'](
                position=T['geometry_msgs/msg/Point'](x=40.0, y=10.0, z=0.0),
                orientation=_quaternion(0.0))),
    }
    return write_bag(path, {name: (msgtype, CAMERA_QOS, [(T0 + k * NS // 10, makers[msgtype](
        T0 + k * NS // 10)) for k in range(n)]) for name, msgtype in topics.items()})


def _one_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.slow
def test_several_camera_streams_are_refused_in_one_line_and_an_option_picks_it(
        capsys, small_bags):
    """infra1 and colour in one bag: which is the camera is the user's call, in one line.

    Before issue 21 the refusal was "no /camera/image_raw messages in this bag" whatever the
    bag held; now it lists the streams and names --camera-topic, which picks one (also by a
    replay.remap pair onto /camera/image_raw, as ros2 bag play users write it).
    """
    bag = small_bags['two']
    code, _, _, err = printed(capsys, bag, *CAR_MAPS)
    line = _one_line(err)
    assert code == 2 and '2 camera streams' in line and '--camera-topic' in line, err
    assert INFRA1 in line and COLOR in line and str(bag) in line, err
    for how in (('--camera-topic', COLOR), ('--param', f'replay.remap={COLOR}:={STACK_CAMERA}')):
        code, lines, _, err = printed(capsys, bag, *how, *CAR_MAPS)
        assert code == 0, err
        replay, _ = ros_args(lines['replay'])
        assert f'{COLOR}:={STACK_CAMERA}' in replay['remap'] and INFRA1 not in replay['topics']
        assert f'{COLOR_INFO}:=/camera/camera_info' in replay['remap'], replay
    # A choice the bag lacks, or two choices that disagree: one line each.
    code, _, _, err = printed(capsys, bag, '--camera-topic', '/camera/left/image', *CAR_MAPS)
    line = _one_line(err)
    assert code == 2 and '/camera/left/image' in line and INFRA1 in line and COLOR in line
    code, _, _, err = printed(capsys, bag, '--camera-topic', INFRA1, '--param',
                              f'replay.remap={COLOR}:={STACK_CAMERA}', *CAR_MAPS)
    assert code == 2 and 'two different topics' in _one_line(err)
    # The compressed-only stream by its base name.
    code, lines, _, err = printed(capsys, small_bags['compressed'], '--camera-topic', COLOR,
                                  *CAR_MAPS)
    assert code == 0 and f'{COLOR}/compressed:={STACK_CAMERA}/compressed' in lines['replay']


def test_depth_and_the_stacks_own_images_are_not_camera_streams(capsys, tmp_path):
    """A realsense bag with depth (and a recorded stack's /topology_map) has one camera."""
    bag = tiny_bag(tmp_path / 'bag', {INFRA1: IMAGE, DEPTH: IMAGE,
                                      f'{RS}/depth/image_rect_raw/compressedDepth': COMPRESSED,
                                      '/topology_map': IMAGE, '/monet/saliency': IMAGE,
                                      SCAN: LASER_SCAN})
    code, lines, _, err = printed(capsys, bag, *CAR_MAPS)
    assert code == 0, err
    assert ros_args(lines['replay'])[0]['topics'].split(',')[0] == INFRA1


@pytest.mark.slow
def test_several_scans_or_odometries_are_refused_in_one_line_and_options_pick(capsys, tmp_path):
    """/scan and /scan_raw, /odom and /wheel/odometry: --scan-topic and --odom-topic choose.

    The stack's own /localization/odometry (a recording of a running stack) is not wheel
    odometry; --odom-topic none plays none.
    """
    bag = tiny_bag(tmp_path / 'bag', {INFRA1: IMAGE, SCAN: LASER_SCAN, '/scan_raw': LASER_SCAN,
                                      ODOM: ODOMETRY, '/wheel/odometry': ODOMETRY,
                                      '/localization/odometry': ODOMETRY})
    code, _, _, err = printed(capsys, bag, *CAR_MAPS)
    line = _one_line(err)
    assert code == 2 and '--scan-topic' in line and '/scan_raw' in line and SCAN in line
    code, _, _, err = printed(capsys, bag, '--scan-topic', '/scan_raw', *CAR_MAPS)
    line = _one_line(err)
    assert code == 2 and '--odom-topic' in line and '/wheel/odometry' in line, err
    assert '/localization/odometry' not in line
    code, lines, _, err = printed(capsys, bag, '--scan-topic', '/scan_raw', '--odom-topic',
                                  '/wheel/odometry', *CAR_MAPS)
    assert code == 0, err
    replay, _ = ros_args(lines['replay'])
    assert '/scan_raw:=/scan' in replay['remap'] and '/wheel/odometry' in replay['topics']
    assert ros_args(lines['pose'])[0]['odom_topic'] == '/wheel/odometry'
    code, lines, _, err = printed(capsys, bag, '--scan-topic', '/scan_raw', '--odom-topic',
                                  'none', *CAR_MAPS)
    assert code == 0 and 'odom_topic' not in lines['pose'], err
    assert ODOM not in ros_args(lines['replay'])[0]['topics'].split(',')


@pytest.mark.slow
def test_a_user_remap_of_another_topic_plays_it_and_bad_remaps_are_one_line(capsys, tmp_path):
    """--param replay.remap=... works (before issue 21 it was refused with the camera)."""
    bag = tiny_bag(tmp_path / 'bag', {INFRA1: IMAGE, SCAN: LASER_SCAN, '/lidar/scan': LASER_SCAN,
                                      '/goal_pose': POSE_STAMPED})
    code, lines, _, err = printed(capsys, bag, '--param', 'replay.remap=/lidar/scan:=/scan',
                                  *CAR_MAPS)
    assert code == 0, err
    replay, _ = ros_args(lines['replay'])
    assert '/lidar/scan:=/scan' in replay['remap'] and SCAN not in replay['topics'].split(',')
    # Another pair plays its topic under the new name (a goal recorded as rviz's /goal_pose).
    code, lines, _, err = printed(capsys, bag, '--scan-topic', SCAN, '--param',
                                  'replay.remap=/goal_pose:=/route/goal', *CAR_MAPS)
    assert code == 0, err
    replay, _ = ros_args(lines['replay'])
    assert '/goal_pose:=/route/goal' in replay['remap'] and '/goal_pose' in replay['topics']
    code, _, _, err = printed(capsys, bag, '--param', 'replay.remap=/scan=/x', *CAR_MAPS)
    assert code == 2 and 'replay.remap' in _one_line(err) and '/old/topic:=/new/topic' in err
    code, _, _, err = printed(capsys, bag, '--param', 'replay.remap=/nothing:=/x', *CAR_MAPS)
    assert code == 2 and '/nothing' in _one_line(err)
    code, _, _, err = printed(capsys, bag, '--scan-topic', SCAN, '--param',
                              'replay.remap=/goal_pose:=/cmd_vel', *CAR_MAPS)
    assert code == 2 and 'never drives' in _one_line(err)


def test_the_image_transport_follows_the_bag_and_a_contrary_setting_is_one_line(
        capsys, small_bags):
    """A CompressedImage stream sets monet's and the interpreter's image_transport itself."""
    code, lines, _, err = printed(capsys, small_bags['compressed'], *CAR_MAPS)
    assert code == 0, err
    for node in ('monet', 'interpreter'):
        assert ros_args(lines[node])[0]['image_transport'] == 'compressed', lines[node]
    code, _, _, err = printed(capsys, small_bags['compressed'], '--param',
                              'monet.image_transport=raw', *CAR_MAPS)
    line = _one_line(err)
    assert code == 2 and 'monet.image_transport' in line and COMPRESSED in line, err


def test_large_colour_frames_get_the_shared_memory_transport(capsys, small_bags, monkeypatch):
    """1280x720 rgb8 (2.6 MiB) passes Fast DDS's 512 KiB segment: up says what it sets."""
    for var in bringup.DDS_PROFILE_VARS + ('RMW_IMPLEMENTATION',):
        monkeypatch.delenv(var, raising=False)
    code, _, out, err = printed(capsys, small_bags['color'], *CAR_MAPS)
    assert code == 0 and 'FASTRTPS_DEFAULT_PROFILES_FILE=' in out and 'fastdds_shm.xml' in out
    code, _, out, err = printed(capsys, small_bags['infra1'], *CAR_MAPS)
    assert code == 0 and 'fastdds_shm.xml' not in out + err
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/my/profile.xml')
    code, _, out, err = printed(capsys, small_bags['color'], *CAR_MAPS)
    assert code == 0 and 'warning' in err and 'FASTRTPS_DEFAULT_PROFILES_FILE is set' in err


def test_odometry_and_the_drivers_names_are_not_command_topics():
    """The replay's never-drive rule: /odom plays, /cmd_vel and Twist never do."""
    from monet_ros.bags.replay import command_topic_reason
    for name, msgtype in ((ODOM, ODOMETRY), ('/wheel/odometry', ODOMETRY),
                          ('/odometry/filtered', ODOMETRY), (INFRA1, IMAGE),
                          (COLOR + '/compressed', COMPRESSED), (SCAN, LASER_SCAN),
                          (TF, TF_MESSAGE)):
        assert command_topic_reason(name, msgtype) is None, name
    assert command_topic_reason('/cmd_vel', 'geometry_msgs/msg/Twist') is not None
    assert command_topic_reason('/odom', 'geometry_msgs/msg/TwistStamped') is not None


def test_the_transform_filter_leaves_out_the_chosen_edges_only():
    """map -> odom and odom -> base_link go; the mount stays; a message left empty is None."""
    from monet_ros.bags import messages as bagmsg
    from monet_ros.bags.replay import parse_drop_transforms, TransformFilter
    keep = TransformFilter(parse_drop_transforms(['*->odom', 'odom->base_link']))

    def raw(*edges):
        return bagmsg.serialize(T['tf2_msgs/msg/TFMessage'](transforms=[
            transform(T0, parent, child, 1.0, 2.0, 0.0, 0.5) for parent, child in edges]),
            TF_MESSAGE)
    mount = raw(('base_link', 'laser'))
    assert keep.apply(mount) is mount
    assert keep.apply(raw(('map', 'odom'))) is None
    assert keep.apply(raw(('/odom', 'base_link'))) is None
    mixed = bagmsg.deserialize(keep.apply(raw(('odom', 'base_link'), ('base_link', 'laser'),
                                              ('world', 'odom'))), TF_MESSAGE)
    assert [(t.header.frame_id, t.child_frame_id) for t in mixed.transforms] == [
        ('base_link', 'laser')]
    assert keep.dropped == 4
    assert keep.apply(b'anything', 'sensor_msgs/msg/Image') == b'anything'
    for bad in ('odom', '->odom', 'a->b->c'):
        with pytest.raises(ValueError):
            parse_drop_transforms([bad])


def test_up_robot_runs_on_the_drivers_topics_through_the_shipped_overlays(capsys):
    """config/realsense_d435i.yaml (+ hokuyo_ust20lx.yaml) passes up's checks, LOCKED included.

    The driver publishes the camera: no camera node; every node's camera topics are remapped
    onto realsense-ros's infra1 stream and its CameraInfo.
    """
    from monet_ros import cli
    root = pathlib.Path(bringup.__file__).resolve().parents[2] / 'config'
    overlays = ['--overlay', str(root / 'realsense_d435i.yaml'),
                '--overlay', str(root / 'hokuyo_ust20lx.yaml')]
    with tempfile.TemporaryDirectory() as scratch:
        code = cli.main(['up', 'robot', *overlays, *CAR_MAPS, '--print', '--map-dir', scratch])
    out = capsys.readouterr()
    assert code == 0, out.err
    lines = {ln.split(':', 1)[0]: ln for ln in out.out.splitlines() if ': ' in ln}
    assert 'camera' not in lines and 'serial_bridge' in lines, out.out
    _, remaps = ros_args(lines['monet'])
    assert remaps == {'camera/image_raw': INFRA1, 'camera/camera_info': INFRA1_INFO}
    assert 'image_transport' not in ros_args(lines['monet'])[0]
    # The compressed colour stream instead, in a namespace: relative names, jpeg transport.
    with tempfile.TemporaryDirectory() as scratch:
        code = cli.main(['up', 'robot', *overlays, *CAR_MAPS, '--camera-topic',
                         COLOR + '/compressed', '--namespace', 'car1', '--print',
                         '--map-dir', scratch])
    out = capsys.readouterr()
    assert code == 0, out.err
    lines = {ln.split(':', 1)[0]: ln for ln in out.out.splitlines() if ': ' in ln}
    params, remaps = ros_args(lines['monet'])
    assert remaps['camera/image_raw/compressed'] == COLOR.lstrip('/') + '/compressed'
    assert params['image_transport'] == 'compressed'
    # up sim runs its own camera: the overlay's up section there is one line.
    with tempfile.TemporaryDirectory() as scratch:
        code = cli.main(['up', 'sim', '--overlay', str(root / 'realsense_d435i.yaml'),
                         '--print', '--map-dir', scratch])
    out = capsys.readouterr()
    assert code == 2 and 'up.camera_topic' in _one_line(out.err)


def test_the_overlays_up_section_is_checked(capsys, tmp_path):
    """A misspelt key in the overlay's up section is one line, as a node's parameter is."""
    from monet_ros import cli
    overlay = tmp_path / 'car.yaml'
    overlay.write_text('up:\n  ros__parameters:\n    camera_topc: /cam/image\n')
    code = cli.main(['up', 'robot', '--overlay', str(overlay), *CAR_MAPS, '--print'])
    line = _one_line(capsys.readouterr().err)
    assert code == 2 and "'camera_topc'" in line and "did you mean 'camera_topic'" in line


def test_a_string_rcl_would_misread_is_quoted_on_the_command_line():
    """'*->odom' is a YAML alias to rcl, 'true' a bool: both must stay the strings given."""
    assert bringup.param_text('*->odom,odom->base_link') == "'*->odom,odom->base_link'"
    assert bringup.param_text('true') == "'true'" and bringup.param_text("it's") == "it's"
    assert bringup.param_text('/maps/track.yaml') == '/maps/track.yaml'
    assert bringup.param_text(True) == 'true' and bringup.param_text(2) == '2'


def _record(commands=0, level=0, below_error=True, statuses=3, **values):
    values = dict({'commands': str(commands)}, **{k: str(v) for k, v in values.items()})
    return {'statuses': statuses, 'ever_below_error': below_error, 'level': level,
            'message': 'ok' if level == 0 else 'camera/image_raw: no messages for 5 s',
            'values': values}


def test_the_summary_names_in_out_and_refusals_and_what_failed():
    """The per-node line, and the failures that make up's exit status 3 (issue 21)."""
    monet = _record(commands=0, level=1, camera_in=45, topology_map_in=0, camera_state='ok',
                    topology_map_state='absent', camera_refused=45,
                    camera_refused_no_map=45, no_map=45)
    line = bringup.node_summary('monet', monet)
    assert line.startswith('monet: WARN; in camera_in 45, topology_map_in 0; out commands 0; '
                           'refused camera no_map 45; WARN: '), line
    assert bringup.node_summary('pose', None) == 'pose: no /diagnostics heard'
    names = ('replay', 'monet', 'interpreter')
    statuses = {'replay': _record(messages=90), 'monet': monet,
                'interpreter': _record(decisions=0)}
    failures = bringup.summary_failures('replay', names, statuses)
    assert failures == ['the replay made no decision: monet published no command (refused '
                        'camera no_map 45)']
    statuses['monet'] = _record(commands=40, frames_in=45, no_map=5)
    assert bringup.summary_failures('replay', names, statuses) == []
    assert 'refused no_map 5' in bringup.node_summary('monet', statuses['monet'])
    statuses['interpreter'] = _record(level=2, below_error=False)
    failures = bringup.summary_failures('sim', names, statuses)
    assert len(failures) == 1 and failures[0].startswith('interpreter reported ERROR all along')
    assert 'ERROR all along' in bringup.node_summary('interpreter', statuses['interpreter'])
    assert bringup.summary_failures('replay', names, {}) == [
        'the replay made no decision: no /diagnostics heard from monet']

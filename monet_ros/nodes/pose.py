"""Pose node: /scan matched against a known occupancy map -> the car's pose, odometry and TF.

The map is a map file, ``map_file``: a nav2 map_server YAML or the project's grid YAML
(monet_ros/navigation/map_files.py). The node knows no simulator: ``monet-ros export-map WORLD
--out DIR`` writes a simulator world as such a file, and ``monet-ros up sim`` does so for the
world the sim node runs. The matcher is navigation.localisation.ScanLocaliser, run in one worker
thread on the newest scan. The initial pose comes from parameters (use_initial_pose, initial_x,
initial_y, initial_yaw) or /initialpose, else from global localisation.

Global localisation (``global_localisation``, on by default; the ``global_*`` parameters are
navigation.global_localisation.GlobalLocalisationConfig). With no initial pose the worker runs
GlobalLocaliser on each scan, with the motion hint since the previous scan it processed (the
wheel odometry, else the commands, else none), over the map's known free cells
(``known_free_cells``: unknown space is not searched) and through the node's own ScanLocaliser,
so the LiDAR mount from TF applies (a mount change restarts the search). Until it converges
nothing is published: no pose, odometry or /tf; /diagnostics is WARN with ``localisation``
global_search, ``state`` waiting for /initialpose, and the search's ``global_phase``,
``global_hypotheses``, ``global_quality`` (the leader's evidence), ``global_margin``,
``global_cpu_ms`` (the last scan's CPU) and ``global_scan_time_s``. On convergence one INFO line
gives the pose, the scan time and the CPU it took (``global_converged_s``,
``global_converged_cpu_s``); the scan matcher tracks from that pose (``localisation``
tracking) and the jump goes into map -> odom. Each tracked scan's match quality feeds a
LostDetector (``global_lost_quality``, ``global_lost_scans``; scans too sparse to match count
neither way): when the match stayed poor that long (a kidnapped car, a wrong /initialpose) the
node logs one WARN, counts ``lost``, stops publishing and searches the whole map again
(``localisation`` lost) until it converges. An /initialpose ends the search at any time. The
search costs about 6-10 ms of the worker's CPU per 40 Hz scan, bounded per scan; a slower LiDAR
gets the work of the 40 Hz scans its period stands for. With ``global_localisation`` false the
node waits for /initialpose and never leaves the scan matcher (the old behaviour).

Motion hint. With ``odom_topic`` set (nav_msgs/Odometry, e.g. /odom of a car with wheel
encoders) each scan is predicted by the odometry's own pose change between the previous scan's
stamp and this one's, both interpolated from the odometry poses around them (navigation.
localisation.OdometryBuffer; at most odom_timeout_s extrapolated past the newest). A scan the
odometry does not cover (a gap, a dead driver: ``odom_gaps``, WARN), or whose odometry step is
faster than the car can drive (a driver restarting from zero: ``odom_resets``), falls back to
the command hint, then to constant velocity. A car without encoders (``odom_topic`` empty, the
default) has no wheel odometry. Without a motion hint the matcher predicts each scan at constant
velocity, and along a corridor with no feature in range nothing corrects that velocity. With
``motion_command_topic`` set (monet/command, the topic the serial bridge drives; hybrid/command
behind the arbiter) the prediction is dead reckoning from the commands the car is driven with
(navigation.localisation.CommandMotion: the commanded speed through the drive's lag, on the
commanded steering's arc; a command older than command_timeout_s counts as neutral, as the
bridge drives it). Commands are timed by their arrival on the node clock. While the serial
bridge's /vehicle/mode says the commands do not drive the car, they are not used: disarmed or
failsafe means neutral (the car coasts to a stop), rc_override, dry_run (replay), disconnected
or unknown means the motion is not known and the prediction is at constant velocity. Before
any mode arrives (up sim without the bridge) the commands drive.

Each localised scan gives, all with the scan's stamp:

- /localization/pose (PoseStamped, frame map);
- /localization/odometry (nav_msgs/Odometry, frame map, child base_link): the same pose with
  the matcher's covariance (x, y, yaw; z, roll and pitch are not estimated, so their rows are
  0, as AMCL publishes them) and the twist in base_link from the last two poses (no covariance:
  zeros);
- /tf: map -> odom -> base_link (REP-105). Without wheel odometry odom -> base_link carries the
  localised motion scan by scan and stays continuous; a jump of the estimate (the first pose,
  an /initialpose, a correlative search, or a step over odom_jump_m / odom_jump_rad) goes into
  map -> odom instead, which is otherwise constant. At start odom is the first localised pose
  (map -> odom = that pose, odom -> base_link = identity). With ``odom_topic`` odom ->
  base_link is the wheel odometry's pose at the scan stamp (what its driver may publish on /tf
  itself: the two agree) and map -> odom takes the correction, as REP-105 has it.

A scan with no valid beam (every range NaN, infinite, or outside [range_min, range_max] and
below the matcher's min_range_m; a blinded or broken LiDAR) gives nothing: no pose, odometry or
/tf for it, from the first such scan on, since a prediction published as the pose would look
like a measurement to every node downstream (topology_map renders no map for it, monet decides
nothing, the bridge goes neutral). Such scans are counted (``empty_scans``) and /diagnostics is
ERROR, naming how many came in a row, until a scan with beams is localised; the estimate is
not advanced meanwhile. A scan with some beams but fewer than min_beams is still published,
uncorrected, as a degenerate match (open space, not a failure).

When the node clock jumps back (/clock of a looped or restarted replay, nodes/clock_jump.py)
the drive starts again: pose forgets its velocity, the command hint and the last pose of the
odometry twist, restarts at the initial pose where use_initial_pose gives one (else global
localisation searches the whole map again, publishing nothing until it converges; without
global_localisation the next scan searches around the last estimate), and logs one WARN line.

The LiDAR mount. Scans are taken from base_frame_id -> the scan's frame_id as the car's TF tree
has it: /tf_static (robot_state_publisher, a bag's recording) and /tf, heard as tf2 listens
(reliable, /tf_static transient local, depth 100), composed along the tree (base_link ->
base_scan, base_link -> lidar_mount -> laser, or a LiDAR on base_footprint beside base_link;
navigation.localisation.FrameTree). Only x, y and yaw matter; a LiDAR mounted upside down
(roll pi) has its beams mirrored; a scan plane tilted more than laser_max_tilt_rad from level is
refused: its scans are not localised (``tilted_scans``, ERROR). Until the tree holds that chain
the scans wait, at most laser_tf_wait_s of wall time after the first one (DDS delivers a latched
/tf_static within moments of discovery, on bag time or not); then the mount is the parameters'
(lidar_x_m, lidar_y_m, lidar_yaw_rad, and laser_z_m, laser_roll_rad, laser_pitch_rad), with one
WARN naming the frame. A chain that appears later wins: the estimate is carried over to it (the
LiDAR's pose in the map is what the scans pinned down) and searched around once.

/tf_static (reliable, transient local, as tf2's static broadcaster) holds base_link -> camera
(optical: z forward, x right, y down, REP-103, unless camera_optical is false) and, only while
the mount comes from the parameters, base_link -> the scan's frame from them, so RViz can draw
the scans. pose never takes its own transforms back as the car's (it knows what it published),
so that fallback cannot pass for a TF mount; it is withdrawn (the message is published again
without it) once another node provides the chain, and never published for a frame that already
hangs elsewhere in the tree (it would re-parent that frame in every listener).
"""
from dataclasses import dataclass, field
import math
import pathlib
import sys
import threading
import time

from geometry_msgs.msg import (PoseStamped, PoseWithCovarianceStamped, TransformStamped,
                               TwistStamped)
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
import yaml

from monet_ros import topics
from monet_ros.handoff import LatestWorker
from monet_ros.navigation.global_localisation import (GlobalLocalisationConfig, GlobalLocaliser,
                                                      known_free_mask, LostDetector)
from monet_ros.navigation.localisation import (between, CommandMotion, CommandMotionConfig,
                                               compose, FrameTree, lidar_mount,
                                               LocalisationConfig, MountError, OdometryBuffer,
                                               rpy_matrix, ScanLocaliser)
from monet_ros.navigation.map_files import (load_map_server_map, load_occupancy_map,
                                            MapFileError)
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.diagnostics import Diagnostics, ERROR
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

NODE_NAME = 'pose'
SCAN_TOPIC = topics.SCAN
POSE_TOPIC = topics.POSE
INITIAL_POSE_TOPIC = topics.INITIAL_POSE
ODOMETRY_TOPIC = topics.ODOMETRY
TF_TOPIC = topics.TF
VEHICLE_MODE_TOPIC = topics.VEHICLE_MODE
# /vehicle/mode values (serial_bridge): the board outputs neutral, or someone else drives.
NEUTRAL_MODES = ('disarmed', 'failsafe')
# The serial bridge drives the car from monet/command (the arbiter's hybrid/command is remapped
# onto the bridge's input): the same commands give the motion hint.
MOTION_COMMAND_TOPIC = topics.COMMAND
TF_STATIC_TOPIC = topics.TF_STATIC
# What tf2's TransformListener subscribes with: every static broadcaster's latched message.
TF_STATIC_LISTEN_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                  history=HistoryPolicy.KEEP_LAST)
# Best effort matches reliable and best-effort odometry publishers alike; deep enough for a
# 100 Hz driver while the executor is busy.
ODOM_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
# Odometry poses kept: scans older than this are dropped anyway (max_scan_age_s).
ODOM_HORIZON_S = 5.0
# Beyond the car's top speed, an odometry step between two scans is no motion (a restart).
ODOM_SLACK_M, ODOM_SLACK_RAD = 0.5, 0.5
# Rotation from a camera body frame (x forward, z up) to its optical frame (z forward, x right,
# y down): roll -pi/2, yaw -pi/2.
OPTICAL_RPY = (-math.pi / 2.0, 0.0, -math.pi / 2.0)


@dataclass
class PoseParams:
    """Where the map and the initial pose come from (LocalisationConfig tunes the matcher)."""

    map_file: str = field(default='', metadata=param(
        'Map YAML, required: nav2 map_server (image, e.g. from slam_toolbox or map_saver_cli) '
        "or the project's (grid .npy); monet-ros export-map writes a simulator world's"))
    use_initial_pose: bool = field(default=False, metadata=param(
        'Start at initial_x, initial_y, initial_yaw (else global localisation or /initialpose)'))
    global_localisation: bool = field(default=True, metadata=param(
        'Without an initial pose, and when the match stays poor (a kidnapped car), find the car '
        'on the whole map (global_* parameters), publishing no pose until it is found; false: '
        'wait for /initialpose'))
    initial_x: float = field(default=0.0, metadata=param('Initial x in the map frame, m'))
    initial_y: float = field(default=0.0, metadata=param('Initial y in the map frame, m'))
    initial_yaw: float = field(default=0.0, metadata=param('Initial yaw, rad (CCW from x)'))
    frame_id: str = field(default='map', metadata=param(
        'frame_id of the published pose and odometry; parent of odom in /tf'))
    odom_frame_id: str = field(default='odom', metadata=param(
        'REP-105 odom frame: child of frame_id and parent of base_frame_id in /tf'))
    base_frame_id: str = field(default='base_link', metadata=param(
        "The car's base frame (rear axle centre on the floor): odometry child, /tf leaf"))
    publish_tf: bool = field(default=True, metadata=param(
        'Publish map -> odom -> base_link on /tf (off when another node owns these frames)'))
    odom_jump_m: float = field(default=0.5, metadata=param(
        'A step longer than this between two poses is a jump: map -> odom takes it',
        range=(0.001, 100.0)))
    odom_jump_rad: float = field(default=0.5, metadata=param(
        'A turn larger than this between two poses is a jump: map -> odom takes it',
        range=(0.001, math.pi)))
    laser_frame_id: str = field(default='laser', metadata=param(
        'Frame of a scan whose header names none (the sim and the collect bags use laser)'))
    laser_z_m: float = field(default=0.1, metadata=param(
        'LiDAR height above base_link, m, where TF has no mount (x, y, yaw: lidar_x_m, '
        'lidar_y_m, lidar_yaw_rad)', range=(-10.0, 10.0)))
    laser_roll_rad: float = field(default=0.0, metadata=param(
        'LiDAR roll in base_link, rad, where TF has no mount (pi: upside down, the scan is '
        'mirrored)', range=(-math.pi, math.pi)))
    laser_pitch_rad: float = field(default=0.0, metadata=param(
        'LiDAR pitch in base_link, rad, where TF has no mount',
        range=(-math.pi / 2.0, math.pi / 2.0)))
    laser_tf_wait_s: float = field(default=1.0, metadata=param(
        'After the first scan, wait this long (wall time) for base_link -> its frame on '
        '/tf_static or /tf before the parameters give the mount; scans meanwhile are not '
        'localised', range=(0.0, 60.0)))
    laser_max_tilt_rad: float = field(default=0.1, metadata=param(
        'A LiDAR whose scan plane is tilted more than this from level (upright or upside down) '
        'is refused: its scans are not localised', range=(0.0, math.pi / 2.0)))
    camera_frame_id: str = field(default='camera', metadata=param(
        'frame_id of /camera/image_raw (the camera and sim nodes use camera); /tf_static child'))
    camera_x_m: float = field(default=0.25, metadata=param(
        'Camera x in base_link, m (the sim mounts it 0.25 m ahead)', range=(-10.0, 10.0)))
    camera_y_m: float = field(default=0.0, metadata=param(
        'Camera y in base_link, m', range=(-10.0, 10.0)))
    camera_z_m: float = field(default=0.2, metadata=param(
        'Camera height above base_link, m (the sim mounts it 0.2 m high)', range=(-10.0, 10.0)))
    camera_roll_rad: float = field(default=0.0, metadata=param(
        'Camera body roll in base_link, rad', range=(-math.pi, math.pi)))
    camera_pitch_rad: float = field(default=0.0, metadata=param(
        'Camera body pitch in base_link, rad (+ looks down)',
        range=(-math.pi / 2.0, math.pi / 2.0)))
    camera_yaw_rad: float = field(default=0.0, metadata=param(
        'Camera body yaw in base_link, rad', range=(-math.pi, math.pi)))
    camera_optical: bool = field(default=True, metadata=param(
        'camera_frame_id is an optical frame (z forward, x right, y down): the mount is followed '
        'by the optical rotation'))
    max_scan_age_s: float = field(default=1.0, metadata=param(
        'Scans whose stamp is further than this from the node clock are dropped (0: no check)',
        range=(0.0, 3600.0)))
    motion_command_topic: str = field(default=MOTION_COMMAND_TOPIC, metadata=param(
        'Commands (TwistStamped, as /monet/command) that drive the car: the motion hint is '
        "dead reckoning from them (command_* parameters); '' predicts at constant velocity"))
    odom_topic: str = field(default='', metadata=param(
        'Wheel odometry (nav_msgs/Odometry, e.g. /odom): its pose change between scans is the '
        'motion hint (before the commands) and odom -> base_link on /tf; empty (a car without '
        'encoders): none'))
    odom_timeout_s: float = field(default=0.25, metadata=param(
        'A scan stamped later than the newest odometry by more than this gets no odometry '
        'hint (odom_gaps)', range=(0.0, 10.0)))


PARAMS = (PoseParams, LocalisationConfig, CommandMotionConfig, GlobalLocalisationConfig)
# /diagnostics 'localisation': what pose does with the scans.
GLOBAL_SEARCH, TRACKING, LOST, WAITING = 'global_search', 'tracking', 'lost', 'waiting'


def quaternion_from_rpy(roll, pitch, yaw):
    """Return the (x, y, z, w) quaternion of fixed-axis roll, then pitch, then yaw (REP-103)."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quaternion_multiply(a, b):
    """Return the (x, y, z, w) quaternion of rotation ``a`` followed by ``b`` (a * b)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def transform_msg(parent, child, stamp_ns, xyz, quat):
    """Build a TransformStamped ``parent`` -> ``child`` from a translation and a quaternion."""
    t = TransformStamped()
    t.header.stamp = conv.ns_to_stamp(stamp_ns)
    t.header.frame_id = parent
    t.child_frame_id = child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (
        float(v) for v in xyz)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in quat)
    return t


def yaw_of(q):
    """Return the yaw (rad) of a geometry_msgs/Quaternion (tilt ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _edge_values(t):
    """Return (parent, x, y, z, qx, qy, qz, qw) of a TransformStamped, to compare edges."""
    tr, r = t.transform.translation, t.transform.rotation
    return (t.header.frame_id, float(tr.x), float(tr.y), float(tr.z),
            float(r.x), float(r.y), float(r.z), float(r.w))


def known_free_cells(map_file):
    """Return where the car may stand on a map file: its known free cells, a bool grid.

    load_occupancy_map keeps only the walls (unknown is "not a wall" to the scan matcher);
    global localisation must not search the unknown space around a SLAM map, so the mask comes
    from the grid as map_server publishes it (navigation.global_localisation.known_free_mask:
    0..49; unknown -1 and walls are not free). A map_server image whose unknown grey loads as
    free (map_saver's 205 under free_thresh 0.25) is searched there too, as nav2's AMCL
    samples its global initialisation from that same grid. The file was already read once by
    load_occupancy_map, which checked it.
    """
    path = pathlib.Path(map_file)
    data = yaml.safe_load(path.read_text())
    if 'image' in data:
        return known_free_mask(load_map_server_map(path).data)
    # The project's own map: a .npy grid beside the YAML (bool, 0/1 or nav_msgs -1..100).
    return known_free_mask(np.load(path.parent / str(data['grid']), allow_pickle=False))


def planar_transform_msg(parent, child, stamp_ns, pose):
    """Build a TransformStamped from a planar (x, y, yaw) pose of ``child`` in ``parent``."""
    x, y, yaw = (float(v) for v in pose)
    return transform_msg(parent, child, stamp_ns, (x, y, 0.0), quaternion_from_rpy(0, 0, yaw))


class Rep105Frames:
    """Split localised poses into map -> odom and odom -> base_link (REP-105).

    Without wheel odometry, odom -> base_link follows the localised motion step by step, so it
    is continuous; a jump (the first pose, a reset, or a step over ``jump_m`` / ``jump_rad``)
    leaves it where it was and moves map -> odom instead, which is constant between jumps.
    With the wheel odometry's pose at the scan (``odom_pose``), odom -> base_link is that pose
    and map -> odom corrects its drift. Poses are (x, y, yaw).
    """

    def __init__(self, jump_m, jump_rad):
        self.jump_m, self.jump_rad = float(jump_m), float(jump_rad)
        self.map_to_odom = None
        self.odom_to_base = np.zeros(3)
        self._last = None

    def update(self, pose, *, reset=False, odom_pose=None):
        """Take the newest map -> base_link pose; return whether it was a jump."""
        pose = np.asarray(pose, dtype=np.float64)
        if self.map_to_odom is None:
            jump = True
        else:
            step = between(self._last, pose)
            jump = (reset or math.hypot(step[0], step[1]) > self.jump_m
                    or abs(step[2]) > self.jump_rad)
        if odom_pose is not None:
            self.odom_to_base = np.asarray(odom_pose, dtype=np.float64)
            self.map_to_odom = compose(pose, between(self.odom_to_base, np.zeros(3)))
            self._last = pose
            return jump
        if jump:
            # map -> odom = pose * inverse(odom -> base_link): odom -> base_link stays put.
            self.map_to_odom = compose(pose, between(self.odom_to_base, np.zeros(3)))
        self.odom_to_base = between(self.map_to_odom, pose)
        self._last = pose
        return jump


class PoseNode(Node):
    """Localises each scan in the worker and publishes the pose with the scan's stamp."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, PoseParams)
            loc_cfg = declare_params(self, LocalisationConfig)
            motion_cfg = declare_params(self, CommandMotionConfig)
            global_cfg = declare_params(self, GlobalLocalisationConfig)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'pose: parameter: {exc}') from None
        occupancy, free, initial, source = self._load_map(p)
        self._localiser = ScanLocaliser(occupancy, config=loc_cfg)
        # Global localisation scores scans through the node's own matcher, so the LiDAR mount
        # it is given (TF or the parameters, set_mount) applies to the search as well.
        self._global = None
        if p.global_localisation:
            try:
                self._global = GlobalLocaliser(occupancy, global_cfg, free_mask=free,
                                               matcher=self._localiser)
            except ValueError as exc:
                raise StartupError(f'pose: global localisation: {exc}') from None
        self._lost = LostDetector.from_config(global_cfg)
        # What the scans are for (worker only): TRACKING publishes, GLOBAL_SEARCH and LOST run
        # the global search and publish nothing, WAITING waits for /initialpose.
        self._mode = (TRACKING if initial is not None
                      else GLOBAL_SEARCH if self._global is not None else WAITING)
        self._global_scans = 0        # scans and CPU of the global search since its start
        self._global_cpu_s = 0.0
        self._fallback_cfg = loc_cfg    # the mount parameters, whatever TF says later
        self._lock = threading.Lock()
        self._pending_pose = None
        self._initial = initial
        self._clock_jumped = False     # set by the jump callback, taken by the worker: _lock
        self._empty_run = 0            # scans without a valid beam in a row (worker only)
        # Written by the command callback, read by the worker: under _lock.
        self._command_motion = (CommandMotion(motion_cfg) if p.motion_command_topic.strip()
                                else None)
        # Wheel odometry by time (odometry callback writes, the worker reads: under _lock).
        self._odometry = (OdometryBuffer(horizon_s=ODOM_HORIZON_S,
                                         max_extrapolation_s=p.odom_timeout_s)
                          if p.odom_topic.strip() else None)
        self._odom_frames_checked = False
        self._last_scan_s = None     # stamp of the scan the estimate was last advanced to
        # The car's TF tree (TF callbacks write, the worker reads: under _lock), without what
        # this node publishes itself: {child: (parent, values)} of its own /tf_static edges.
        self._tree = FrameTree()
        self._own_static = {}
        self._first_scan_wall = None  # monotonic time of the first scan (the TF wait)
        self._mount_source = {}       # scan frame -> 'tf' / 'parameters' / 'refused' (worker)
        self._fallback_frames = []    # scan frames published with the parameters' mount
        self._estimate_mount = None   # (mount, source) the estimate was last matched with
        self._frame = p.laser_frame_id  # the frame of the scan in hand (worker)
        if initial is not None:
            try:
                self._localiser.set_pose(initial)
            except ValueError as exc:
                raise StartupError(f'pose: initial pose: {exc}') from None
        self._diag = Diagnostics(self)
        self._diag.set('map', source)
        self._diag.count('empty_scans', 0)
        # As resolved in this node's namespace (and remapped): the name messages give it.
        self._initial_topic = self.resolve_topic_name(INITIAL_POSE_TOPIC)
        self._diag.set('localisation', self._mode)
        if self._global is not None:
            grids = self._global.grids
            self._diag.set('global_search_positions', grids.free_positions)
            self._diag.set('global_build_s', f'{self._global.build_s:.2f}')
            self._diag.count('lost', 0)
            if self._mode == GLOBAL_SEARCH:
                self._diag.set('state', f'waiting for {self._initial_topic}')
                self._diag.problem(self._global_text(GLOBAL_SEARCH), log=False)
        self._pub = self.create_publisher(PoseStamped, POSE_TOPIC, qos.SENSOR)
        self._odom_pub = self.create_publisher(Odometry, ODOMETRY_TOPIC, qos.SENSOR)
        self._frames = Rep105Frames(p.odom_jump_m, p.odom_jump_rad)
        self._reset_frames = False
        self._last_pose = None  # (stamp_ns, pose) for the odometry twist
        self._tf_pub = self.create_publisher(TFMessage, TF_TOPIC, qos.TF) if p.publish_tf else None
        self._tf_static_pub = self.create_publisher(TFMessage, TF_STATIC_TOPIC, qos.TF_STATIC)
        self._publish_static()
        self.create_subscription(TFMessage, TF_STATIC_TOPIC,
                                 lambda msg: self._on_tf(msg, static=True), TF_STATIC_LISTEN_QOS)
        self.create_subscription(TFMessage, TF_TOPIC, lambda msg: self._on_tf(msg, static=False),
                                 qos.TF)
        self._diag.set('lidar_mount', 'waiting for the first scan')
        self._worker = LatestWorker(self._localise, name='localise',
                                    on_error=self._on_worker_error).start()
        self._clock_jumps = ClockJumpWatch(self, self._on_clock_jump, diagnostics=self._diag)
        # The scan and the odometry are watched (nodes/input_watch.py): absent, of another type
        # or refused for 5 s is one line and an ERROR, not a pose node that quietly waits.
        self._inputs = InputWatch(self, self._diag)
        self._inputs.subscribe('scan', LaserScan, SCAN_TOPIC, self._on_scan, qos.SENSOR)
        self._vehicle_mode = None   # None: no serial bridge reports one (the commands drive)
        motion = []
        if self._odometry is not None:
            self._odom_topic = self.resolve_topic_name(p.odom_topic.strip())
            self._inputs.subscribe('odometry', Odometry, p.odom_topic.strip(), self._on_odometry,
                                   ODOM_QOS)
            motion.append(f'odometry on {self._odom_topic}')
        if self._command_motion is not None:
            self.create_subscription(TwistStamped, p.motion_command_topic.strip(),
                                     self._on_command, qos.COMMAND)
            self.create_subscription(String, VEHICLE_MODE_TOPIC, self._on_vehicle_mode,
                                     qos.LATCHED)
            motion.append('commands on ' + self.resolve_topic_name(p.motion_command_topic.strip()))
        motion.append('constant velocity')
        # The first hint that has something for a scan predicts it.
        self._diag.set('motion', motion[0] if len(motion) == 1 else
                       ', else '.join(motion[:-1]))
        # RViz's "2D Pose Estimate" publishes reliable and volatile: a latched subscriber
        # would not match it. Only the newest estimate matters, as for commands.
        self.create_subscription(PoseWithCovarianceStamped, INITIAL_POSE_TOPIC,
                                 self._on_initial_pose, qos.COMMAND)
        state = ('at the initial pose' if initial is not None
                 else f'waiting for {self._initial_topic}' if self._global is None
                 else (f'no initial pose: finding the car on the whole map (global '
                       f'localisation, {self._global.grids.free_positions} search positions, '
                       f'built in {self._global.build_s:.2f} s; {self._initial_topic} ends it)'))
        self.get_logger().info(f'localising on {source}, {state}')

    @staticmethod
    def _load_map(p):
        if not p.map_file.strip():
            raise StartupError(
                'pose: map_file is empty: give the map YAML (nav2 map_server or the '
                "project's), e.g. -p map_file:=$HOME/maps/track.yaml; `monet-ros export-map "
                'WORLD --out DIR` writes a simulator world as both files (DIR/WORLD.yaml for '
                'map_file, DIR/WORLD_graph.geojson for graph_file)')
        try:
            occupancy = load_occupancy_map(p.map_file)
            free = known_free_cells(p.map_file) if p.global_localisation else None
        except MapFileError as exc:
            raise StartupError(f'pose: {exc}') from None
        initial = (p.initial_x, p.initial_y, p.initial_yaw) if p.use_initial_pose else None
        return occupancy, free, initial, f'map file {p.map_file}'

    def _fallback_transform(self):
        """Return the parameters' LiDAR mount: (translation, quaternion)."""
        p, cfg = self.params, self._fallback_cfg
        return ((cfg.lidar_x_m, cfg.lidar_y_m, p.laser_z_m),
                quaternion_from_rpy(p.laser_roll_rad, p.laser_pitch_rad, cfg.lidar_yaw_rad))

    def _static_transforms(self):
        """Return base_link -> camera, and -> each fallback scan frame, as one message."""
        p = self.params
        stamp = self._now_ns()
        rotation = quaternion_from_rpy(p.camera_roll_rad, p.camera_pitch_rad, p.camera_yaw_rad)
        if p.camera_optical:
            rotation = quaternion_multiply(rotation, quaternion_from_rpy(*OPTICAL_RPY))
        out = [transform_msg(p.base_frame_id, p.camera_frame_id, stamp,
                             (p.camera_x_m, p.camera_y_m, p.camera_z_m), rotation)]
        xyz, quat = self._fallback_transform()
        out += [transform_msg(p.base_frame_id, frame, stamp, xyz, quat)
                for frame in self._fallback_frames]
        return TFMessage(transforms=out)

    def _publish_static(self):
        """Publish this node's /tf_static message, remembering it so as not to take it back."""
        msg = self._static_transforms()
        with self._lock:
            self._own_static = {t.child_frame_id: _edge_values(t) for t in msg.transforms}
        self._tf_static_pub.publish(msg)

    def _on_tf(self, msg, *, static):
        p = self.params
        with self._lock:
            for t in msg.transforms:
                values = _edge_values(t)
                if static and self._own_static.get(t.child_frame_id) == values:
                    continue      # this node's own message, heard back
                child = t.child_frame_id.lstrip('/')
                if not static and (child == p.odom_frame_id or (
                        child == p.base_frame_id
                        and t.header.frame_id.lstrip('/') == p.odom_frame_id)):
                    continue      # map -> odom -> base_link: the pose, never a mount
                try:
                    self._tree.set(values[0], t.child_frame_id, values[1:4], values[4:])
                except ValueError as exc:
                    self._diag.count('bad_transforms')
                    self._diag.problem(f'{TF_STATIC_TOPIC if static else TF_TOPIC}: {exc}; '
                                       'ignored')

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _on_scan(self, msg):
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
        age = abs(self._now_ns() - stamp_ns) / 1e9
        if self.params.max_scan_age_s > 0 and age > self.params.max_scan_age_s:
            self._diag.count('stale_scans')
            self._diag.problem(f'scan stamp is {age:.2f} s from the node clock '
                               f'(limit {self.params.max_scan_age_s:g} s); dropped')
            return
        if self._worker.submit(msg):
            self._diag.count('dropped_scans')

    def _on_command(self, msg):
        steering, throttle, _ = conv.msg_to_command(msg)
        if not conv.command_is_valid(steering, throttle):
            self._diag.count('bad_commands')
            self._diag.problem(f'{self.params.motion_command_topic}: command ({steering}, '
                               f'{throttle}) is not finite in [-1, 1]; not a motion hint')
            return
        with self._lock:
            if self._vehicle_mode in NEUTRAL_MODES:
                steering, throttle = 0.0, 0.0
            self._command_motion.command(self._now_ns() / 1e9, steering, throttle)
        self._diag.count('motion_commands')

    def _on_odometry(self, msg):
        stamp_s = conv.stamp_to_ns(msg.header.stamp) / 1e9
        pose = msg.pose.pose
        yaw = yaw_of(pose.orientation)
        p = self.params
        if not self._odom_frames_checked:
            self._odom_frames_checked = True
            frame, child = msg.header.frame_id.lstrip('/'), msg.child_frame_id.lstrip('/')
            if child not in ('', p.base_frame_id) or frame not in ('', p.odom_frame_id):
                # base_footprint under base_link moves alike in the plane; say it once.
                self.get_logger().warning(
                    f'{self._odom_topic}: odometry of {child!r} in {frame!r}, taken as '
                    f'{p.base_frame_id!r} in {p.odom_frame_id!r} (base_frame_id, odom_frame_id)')
        try:
            with self._lock:
                self._odometry.add(stamp_s, (pose.position.x, pose.position.y, yaw))
        except ValueError as exc:
            self._diag.count('bad_odometry')
            self._diag.problem(f'{self._odom_topic}: {exc}; ignored')
            return
        self._diag.count('odometry')

    def _on_vehicle_mode(self, msg):
        with self._lock:
            self._vehicle_mode = msg.data.strip()
            if self._vehicle_mode in NEUTRAL_MODES:
                self._command_motion.command(self._now_ns() / 1e9, 0.0, 0.0)
        self._diag.set('vehicle_mode', msg.data.strip())

    def _on_initial_pose(self, msg):
        frame = msg.header.frame_id
        x, y = msg.pose.pose.position.x, msg.pose.pose.position.y
        yaw = yaw_of(msg.pose.pose.orientation)
        if frame not in ('', self.params.frame_id):
            self._diag.problem(f'{self._initial_topic} in frame {frame!r}, expected '
                               f'{self.params.frame_id!r}; ignored')
            return
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            self._diag.problem(f'{self._initial_topic} is not finite; ignored')
            return
        with self._lock:
            self._pending_pose = (x, y, yaw)
        self._diag.count('initial_poses')
        self.get_logger().info(f'initial pose ({x:.2f}, {y:.2f}, {yaw:.2f} rad)')

    def _on_clock_jump(self):
        with self._lock:
            self._clock_jumped = True
            if self._command_motion is not None:
                self._command_motion.reset()
            if self._odometry is not None:
                self._odometry.clear()
            if self._initial is not None:
                self._pending_pose = self._initial
        if self._initial is not None:
            x, y, yaw = self._initial
            return (f'restarting at the initial pose ({x:.2f}, {y:.2f}, {yaw:.2f} rad), without '
                    'velocity or commands')
        if self._global is not None:
            return ('forgot the velocity and the commands; no pose is published until global '
                    f'localisation finds the car again (or {self._initial_topic})')
        return 'forgot the velocity and the commands; the next scan searches around the estimate'

    def _localise(self, msg):
        with self._lock:
            pending, self._pending_pose = self._pending_pose, None
            jumped, self._clock_jumped = self._clock_jumped, False
        if jumped:
            self._last_pose = None       # no twist across the jump
            self._last_scan_s = None     # no odometry step across it either
            self._reset_frames = True
            if pending is None and self._global is not None:
                # A new timeline: where the car was on the old one says nothing.
                self._start_global(GLOBAL_SEARCH)
            elif pending is None and self._localiser.pose is not None:
                self._localiser.set_pose(self._localiser.pose, search=True)
        if pending is not None:
            try:
                self._localiser.set_pose(pending)
                self._reset_frames = True
                self._estimate_mount = None   # a base pose given: no mount to carry over
                if self._mode in (GLOBAL_SEARCH, LOST):
                    self.get_logger().info(f'{self._initial_topic} given: global localisation '
                                           'ends, tracking from it')
                    self._global.reset()
                self._mode = TRACKING
                self._lost.reset()
            except ValueError as exc:
                self._diag.problem(f'{self._initial_topic} refused: {exc}')
        ranges, geom, stamp_ns = conv.msg_to_scan(msg)
        if not (math.isfinite(geom['angle_min']) and math.isfinite(geom['angle_increment'])
                and geom['angle_increment'] != 0.0 and ranges.size > 0):
            self._diag.problem(f'malformed scan: {ranges.size} ranges, angle_min '
                               f'{geom["angle_min"]}, angle_increment {geom["angle_increment"]}')
            self._diag.count('bad_scans')
            return
        if not self._take_mount(msg.header.frame_id.strip().lstrip('/')
                                or self.params.laser_frame_id):
            return
        if self._mode == WAITING:
            self._diag.set('state', f'waiting for {self._initial_topic}')
            self._diag.count('scans_without_pose')
            return
        range_max = geom['range_max'] if math.isfinite(geom['range_max']) else math.inf
        if not self._localiser.scan_points(ranges, geom['angle_min'], geom['angle_increment'],
                                           geom['range_min'], range_max).shape[0]:
            # Nothing to localise on: the prediction is not published as if it were a pose.
            self._empty_run += 1
            self._diag.count('empty_scans')
            self._diag.set('state', 'no valid beams')
            self._diag.problem(f'scan without a valid beam (all {ranges.size} NaN, infinite or '
                               f'out of range; {self._empty_run} in a row): no pose published',
                               ERROR)
            return
        self._empty_run = 0
        motion = None
        if self._command_motion is not None:
            with self._lock:
                motion = self._command_motion.advance(stamp_ns / 1e9)
                if self._vehicle_mode not in (None, 'armed', *NEUTRAL_MODES):
                    motion = None   # an RC override, a replay, no board: motion unknown
        warning = None
        odom_pose = None
        if self._odometry is not None:
            odom_pose, odom_motion, warning = self._odometry_hint(stamp_ns / 1e9)
            if odom_motion is not None:
                motion = odom_motion
        if self._mode in (GLOBAL_SEARCH, LOST):
            self._last_scan_s = stamp_ns / 1e9
            if not self._global_step(ranges, geom, range_max, motion, stamp_ns, warning):
                return
            motion = None      # the pose found is this scan's: matched again, not moved
        result = self._localiser.update(ranges, geom['angle_min'], geom['angle_increment'],
                                        range_min=geom['range_min'], range_max=range_max,
                                        motion=motion, stamp=stamp_ns / 1e9)
        self._last_scan_s = stamp_ns / 1e9
        # A scan with too few beams to be matched (open space) is no evidence either way.
        if (self._global is not None
                and result.num_beams >= self._localiser.config.min_beams
                and self._lost.update(result.quality)):
            self._lost_now(result)
            return
        self._estimate_mount = (self._localiser.mount, self._mount_source.get(self._frame))
        x, y, yaw = (float(v) for v in result.pose)
        self._pub.publish(conv.pose_to_msg(x, y, yaw, stamp_ns=stamp_ns,
                                           frame_id=self.params.frame_id))
        jump = self._frames.update((x, y, yaw), reset=self._reset_frames or result.searched,
                                   odom_pose=odom_pose)
        self._reset_frames = False
        self._publish_odometry((x, y, yaw), result.covariance, stamp_ns, jump)
        if self._tf_pub is not None:
            self._publish_tf(stamp_ns)
        d = self._diag
        if jump:
            d.count('odom_jumps')
        d.count('poses')
        d.set('state', 'localising')
        d.set('localisation', TRACKING)
        d.set('poor_scans_in_a_row', self._lost.run)
        d.set('quality', f'{result.quality:.3f}')
        d.set('constraint', f'{result.constraint:.3f}')
        d.set('degenerate', result.degenerate)
        d.set('beams', result.num_beams)
        d.set('latency_ms', f'{1000.0 * self._worker.last_duration_s:.1f}')
        if result.searched:
            d.count('searches')
        if result.degenerate:
            d.count('degenerate_scans')
        if result.quality < self._localiser.config.recovery_quality:
            d.problem(f'poor scan match (quality {result.quality:.2f}); searching next scan')
        elif warning is not None:
            d.problem(warning)
        else:
            d.clear()

    def _global_text(self, mode):
        """Return the /diagnostics message while global localisation runs in ``mode``."""
        why = ('no initial pose' if mode == GLOBAL_SEARCH
               else 'lost (the match stayed poor)')
        return (f'{why}: finding the car on the whole map (global localisation); no pose is '
                f'published until it is found or {self._initial_topic} gives one')

    def _start_global(self, mode):
        """Stop publishing and search the whole map from the next scan (GLOBAL_SEARCH, LOST)."""
        self._global.reset()
        self._lost.reset()
        self._mode = mode
        self._global_scans, self._global_cpu_s = 0, 0.0
        self._last_pose = None         # no twist across the search
        self._reset_frames = True      # the pose found is a jump: map -> odom takes it
        self._estimate_mount = None    # no estimate to carry onto a new mount
        d = self._diag
        d.set('localisation', mode)
        d.set('state', f'waiting for {self._initial_topic}')
        d.problem(self._global_text(mode), log=False)

    def _lost_now(self, result):
        """Say once that the match stayed poor (LostDetector), and search the whole map."""
        cfg = self._global.config
        x, y, yaw = (float(v) for v in self._localiser.pose)
        self.get_logger().warning(
            f'lost: the scan match stayed below quality {cfg.global_lost_quality:.2f} for '
            f'{self._lost.run} scans in a row (last {result.quality:.2f}, at ({x:.2f}, '
            f'{y:.2f}, {math.degrees(yaw):.1f} deg); a kidnapped car?): no pose is published '
            'until global localisation finds the car again')
        self._diag.count('lost')
        self._start_global(LOST)

    def _global_step(self, ranges, geom, range_max, motion, stamp_ns, warning):
        """Run global localisation on one scan; True once it found the car (tracking from it)."""
        res = self._global.update(ranges, geom['angle_min'], geom['angle_increment'],
                                  geom['range_min'], range_max, motion=motion,
                                  stamp=stamp_ns / 1e9)
        self._global_scans += 1
        self._global_cpu_s += res.cpu_s
        d = self._diag
        d.count('global_scans')
        d.set('localisation', self._mode)
        d.set('state', f'waiting for {self._initial_topic}')
        d.set('global_phase', res.phase)
        d.set('global_hypotheses', res.hypotheses)
        d.set('global_quality', f'{res.quality:.3f}')
        d.set('global_margin', f'{res.margin:.3f}')
        d.set('global_cpu_ms', f'{1000.0 * res.cpu_s:.1f}')
        d.set('global_scan_time_s', f'{res.scan_time_s:.2f}')
        d.set('global', res.message)
        d.set('latency_ms', f'{1000.0 * self._worker.last_duration_s:.1f}')
        if warning is not None:
            d.problem(warning)
        if not res.converged:
            return False
        try:
            self._localiser.set_pose(res.pose, search=False)
        except ValueError as exc:      # off the map: cannot be, the search keeps to it
            d.problem(f'global localisation: {exc}; searching again')
            self._global.reset()
            return False
        x, y, yaw = (float(v) for v in res.pose)
        self.get_logger().info(
            f'global localisation found the car at ({x:.2f}, {y:.2f}, '
            f'{math.degrees(yaw):.1f} deg) after {res.scan_time_s:.2f} s of scans '
            f'({self._global_scans} scans, {self._global_cpu_s:.2f} s CPU; evidence '
            f'{res.quality:.2f}, margin {res.margin:.2f}): publishing')
        d.count('global_convergences')
        d.set('global_converged_s', f'{res.scan_time_s:.2f}')
        d.set('global_converged_cpu_s', f'{self._global_cpu_s:.2f}')
        self._mode = TRACKING
        self._lost.reset()
        self._global.reset()
        self._reset_frames = True
        self._last_pose = None
        return True

    def _odometry_hint(self, stamp_s):
        """Return (odometry pose at the scan, motion since the last scan, warning or None)."""
        with self._lock:
            odom_pose = self._odometry.pose_at(stamp_s)
            newest = self._odometry.newest_time
            motion = (self._odometry.motion(self._last_scan_s, stamp_s)
                      if odom_pose is not None and self._last_scan_s is not None else None)
        if odom_pose is None:
            self._diag.count('odom_gaps')
            late = 'no odometry yet' if newest is None else (
                f'the newest odometry is {stamp_s - newest:+.2f} s from it')
            return None, None, (f'{self._odom_topic} does not cover the scan stamp ({late}): '
                                'predicted without odometry')
        if motion is not None:
            cfg = self._localiser.config
            dt = max(stamp_s - self._last_scan_s, 0.0)
            if (math.hypot(motion[0], motion[1]) > cfg.max_speed_mps * dt + ODOM_SLACK_M
                    or abs(motion[2]) > cfg.max_yaw_rate_rps * dt + ODOM_SLACK_RAD):
                self._diag.count('odom_resets')
                return odom_pose, None, (
                    f'{self._odom_topic} moved {math.hypot(motion[0], motion[1]):.2f} m, '
                    f'{math.degrees(motion[2]):.0f} deg in {dt:.2f} s (a restart?): predicted '
                    'without it')
            self._diag.count('odom_hints')
        return odom_pose, motion, None

    def _take_mount(self, frame):
        """Put the mount of scans in ``frame`` into the matcher; False: do not localise the scan.

        TF first, then (after laser_tf_wait_s) the parameters; see the module docstring.
        """
        p = self.params
        self._frame = frame
        now = time.monotonic()
        if self._first_scan_wall is None:
            self._first_scan_wall = now
        with self._lock:
            found = self._tree.lookup(p.base_frame_id, frame)
            parent = self._tree.parent(frame)
            frames = None if found is not None else ', '.join(self._tree.frames()) or 'none'
        where = f'{p.base_frame_id} -> {frame}'
        if found is not None:
            source, translation, rotation = 'tf', *found
        elif now - self._first_scan_wall < p.laser_tf_wait_s:
            self._diag.set('state', f'waiting for {where} on {TF_STATIC_TOPIC}')
            self._diag.count('scans_waiting_for_tf')
            return False
        else:
            source = 'parameters'
            xyz, quat = self._fallback_transform()
            translation, rotation = np.array(xyz), rpy_matrix(
                p.laser_roll_rad, p.laser_pitch_rad, self._fallback_cfg.lidar_yaw_rad)
        try:
            mount = lidar_mount(translation, rotation, p.laser_max_tilt_rad)
        except MountError as exc:
            text = (f'LiDAR frame {frame!r} ({where} from '
                    f'{"TF" if source == "tf" else "the parameters"}): {exc}; its scans are not '
                    'localised')
            if self._mount_source.get(frame) != 'refused':
                self.get_logger().error(text)
            self._mount_source[frame] = 'refused'
            self._diag.set('lidar_mount', f'{frame}: refused (tilted)')
            self._diag.count('tilted_scans')
            self._diag.problem(text, ERROR, log=False)
            return False
        before = self._mount_source.get(frame)
        self._mount_source[frame] = source
        if source == 'tf':
            if before != 'tf':
                self.get_logger().info(f'LiDAR mount {where} from TF: {mount.describe()}')
        elif before != 'parameters':
            if parent is None:
                self.get_logger().warning(
                    f'no transform {where} on {TF_STATIC_TOPIC} or {TF_TOPIC} within '
                    f'{p.laser_tf_wait_s:g} s of the first scan (frames seen: {frames}): the '
                    f'LiDAR mount comes from the parameters ({mount.describe()}: lidar_x_m, '
                    f'lidar_y_m, lidar_yaw_rad, laser_roll_rad), published on {TF_STATIC_TOPIC}')
            else:
                self.get_logger().warning(
                    f'{frame!r} hangs under {parent!r} in TF, which does not reach '
                    f'{p.base_frame_id!r} (frames seen: {frames}): the LiDAR mount comes from the '
                    f'parameters ({mount.describe()}); set base_frame_id')
        self._diag.set('lidar_mount', f'{where} from '
                       f'{"TF" if source == "tf" else "the parameters"}: {mount.describe()}')
        fallback = source == 'parameters' and parent is None
        if fallback != (frame in self._fallback_frames):
            # Publish the parameters' mount only while nobody else places the frame.
            self._fallback_frames = ([f for f in self._fallback_frames if f != frame]
                                     + ([frame] if fallback else []))
            self._publish_static()
        self._carry_estimate(mount, source)
        if mount != self._localiser.mount:
            self._localiser.set_mount(mount)
            if self._mode in (GLOBAL_SEARCH, LOST):
                # Its candidates were placed from scans taken from the old mount.
                self._global.reset()
        return True

    def _carry_estimate(self, mount, source):
        """Move the estimate onto a TF mount that replaces the parameters' one, and search."""
        last = self._estimate_mount
        pose = self._localiser.pose
        if last is None or pose is None or last[1] != 'parameters' or source != 'tf':
            return
        old = last[0]
        if old == mount:
            return
        if old.upside_down == mount.upside_down:
            # The scans pinned the LiDAR's pose in the map down: keep it, under the new mount.
            sensor = compose(pose, old.pose)
            pose = compose(sensor, between(mount.pose, np.zeros(3)))
        try:
            self._localiser.set_pose(pose, search=True)
        except ValueError:
            self._localiser.set_pose(self._localiser.pose, search=True)
        self._reset_frames = True
        self._estimate_mount = None
        self.get_logger().warning(
            f'the LiDAR mount now comes from TF ({mount.describe()}; from the parameters it '
            f'was {old.describe()}): estimate moved to ({pose[0]:.2f}, {pose[1]:.2f}, '
            f'{math.degrees(pose[2]):.1f} deg), searching around it')

    def _publish_odometry(self, pose, covariance, stamp_ns, jump):
        p = self.params
        msg = Odometry()
        msg.header.stamp = conv.ns_to_stamp(stamp_ns)
        msg.header.frame_id = p.frame_id
        msg.child_frame_id = p.base_frame_id
        msg.pose.pose = conv.pose_to_msg(*pose, stamp_ns=stamp_ns).pose
        cov = np.zeros((6, 6))
        c = np.asarray(covariance, dtype=np.float64)
        if c.shape == (3, 3) and np.all(np.isfinite(c)):
            idx = [0, 1, 5]  # x, y, yaw among x, y, z, roll, pitch, yaw
            cov[np.ix_(idx, idx)] = c
        msg.pose.covariance = cov.ravel().tolist()
        last, self._last_pose = self._last_pose, (stamp_ns, pose)
        if last is not None and not jump and stamp_ns > last[0]:
            dt = (stamp_ns - last[0]) / 1e9
            vx, vy, wz = between(last[1], pose) / dt
            msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(vx), float(vy)
            msg.twist.twist.angular.z = float(wz)
        self._odom_pub.publish(msg)

    def _publish_tf(self, stamp_ns):
        p = self.params
        self._tf_pub.publish(TFMessage(transforms=[
            planar_transform_msg(p.frame_id, p.odom_frame_id, stamp_ns, self._frames.map_to_odom),
            planar_transform_msg(p.odom_frame_id, p.base_frame_id, stamp_ns,
                                 self._frames.odom_to_base)]))

    def _on_worker_error(self, exc, msg):
        self._diag.problem(f'localisation failed on a scan: {exc}')

    def destroy_node(self):
        """Stop the worker, report the last counts, then the node."""
        self._worker.stop()
        # The poses localised after the last tick of a timer on bag time are counted too
        # (up's summary reads the last status: nodes/diagnostics.py, publish_last).
        self._diag.publish_last()
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros pose`` / ``python -m monet_ros.nodes.pose``."""
    sys.exit(spin_node(PoseNode, args))


if __name__ == '__main__':
    main()

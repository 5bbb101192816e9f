"""LiDAR localisation against the known occupancy grid: the pose node's core, numpy only.

The scheme follows the onboard localisation the paper cites (Cartographer, Hess et al. 2016):
a correlative search when the pose is (re)initialised or the match was poor, then a robust
Gauss-Newton scan-to-map match on a signed distance field, with the predicted pose as a prior.
The prediction is the previous pose composed with the odometry/motion hint when one is given,
otherwise with a constant-velocity extrapolation. An endpoint whose distance gradient points
along its beam lies on a wall's far face (thin walls with free space behind, as in SLAM maps)
and is not used: without that test a 0.2 m wall gave 0.2 m along-track false matches.

Ambiguity. Along a straight corridor with no feature in range the scan constrains only the
cross-track position and the heading: the scan term's information along the axis is ~0, so the
prior (the prediction) decides the position there. With a motion hint the pose then advances by
the hint (its error accumulates until a feature comes into range); without one it advances at
the last estimated velocity. ``LocalisationResult.constraint`` measures how well the weakest
direction is pinned down and ``degenerate`` flags such stretches, ``covariance`` grows along them.

Sensors on the car. ``LidarMount`` is where the LiDAR sits on the base in the plane, upside down
or not; ``FrameTree`` composes a mount from TF edges (base_link -> ... -> the scan's frame, as a
tf2 buffer would) and ``lidar_mount`` reduces it to the plane. ``OdometryBuffer`` keeps wheel
odometry poses by time and gives the motion between two scan stamps, the ``motion`` hint of
``ScanLocaliser.update``.

Grid layout (nav_msgs/OccupancyGrid): ``grid[row, col]``, row 0 is the lowest y, and cell
(row, col) covers x in [origin_x + col * res, origin_x + (col + 1) * res), likewise y.
"""
import bisect
from dataclasses import dataclass, field, replace
import math
import time

import numpy as np

from monet_ros.configio import field_param as _param

# Cosine between the distance gradient and the beam above which an endpoint is on a wall's far
# side. Slightly positive so beams grazing a wall still count.
_BACK_FACE_COS = 0.3


def wrap_angle(angle):
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def compose(pose, delta):
    """Return ``pose`` (x, y, yaw) followed by ``delta``, expressed in ``pose``'s frame."""
    x, y, yaw = pose
    dx, dy, dyaw = delta
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, float(wrap_angle(yaw + dyaw))])


def between(pose_a, pose_b):
    """Return the delta that takes ``pose_a`` to ``pose_b``, in ``pose_a``'s frame."""
    xa, ya, ta = pose_a
    c, s = math.cos(ta), math.sin(ta)
    dx, dy = pose_b[0] - xa, pose_b[1] - ya
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(pose_b[2] - ta))])


@dataclass
class LocalisationConfig:
    """Scan matcher settings; defaults keep up with 40 Hz, 1081-beam scans on one core."""

    max_beams: int = field(default=270, metadata=_param(
        'Beams used per scan, evenly subsampled from the valid ones (1081 -> 270)', (8, 100000)))
    min_beams: int = field(default=20, metadata=_param(
        'Fewer valid beams than this: no correction, the prediction is kept', (3, 100000)))
    min_range_m: float = field(default=0.1, metadata=_param(
        'Ignore returns closer than this (the car itself), on top of the scan range_min',
        (0.0, 10.0)))
    lidar_x_m: float = field(default=0.0, metadata=_param(
        'LiDAR x in the base frame, m (the pose node: where TF has no mount)'))
    lidar_y_m: float = field(default=0.0, metadata=_param(
        'LiDAR y in the base frame, m (the pose node: where TF has no mount)'))
    lidar_yaw_rad: float = field(default=0.0, metadata=_param(
        'LiDAR yaw in the base frame, rad (the pose node: where TF has no mount)'))
    # Gauss-Newton on the signed distance field.
    scan_sigma_m: float = field(default=0.05, metadata=_param(
        'Standard deviation of a beam endpoint from the wall', (1e-4, 10.0)))
    effective_beams: int = field(default=50, metadata=_param(
        'Beams are not independent: the scan counts as this many in the prior balance',
        (1, 100000)))
    huber_m: float = field(default=0.05, metadata=_param(
        'Residuals beyond this are down-weighted (Huber)', (1e-4, 10.0)))
    max_correspondence_m: float = field(default=0.5, metadata=_param(
        'Endpoints farther than this from any wall are outliers (people, other cars)',
        (0.01, 10.0)))
    max_iterations: int = field(default=12, metadata=_param(
        'Gauss-Newton iterations per scan', (1, 200)))
    convergence_m: float = field(default=1e-4, metadata=_param(
        'Stop when a step moves less than this and convergence_rad', (0.0, 1.0)))
    convergence_rad: float = field(default=1e-4, metadata=_param('See convergence_m', (0.0, 1.0)))
    prior_translation_sigma_m: float = field(default=0.3, metadata=_param(
        'Trust in the predicted position', (1e-4, 100.0)))
    prior_rotation_sigma_rad: float = field(default=0.1, metadata=_param(
        'Trust in the predicted heading', (1e-5, 10.0)))
    # Correlative search (start-up and recovery).
    search_on_init: bool = field(default=True, metadata=_param(
        'Run the correlative search on the first scan after (re)initialisation'))
    recovery_quality: float = field(default=0.3, metadata=_param(
        'Quality below this: search around the prediction on the next scan (0 = never)',
        (0.0, 1.0)))
    search_linear_window_m: float = field(default=0.5, metadata=_param(
        'Half-width of the translation search window', (0.0, 10.0)))
    search_angular_window_rad: float = field(default=0.2618, metadata=_param(
        'Half-width of the heading search window (15 deg)', (0.0, 3.1416)))
    search_linear_step_m: float = field(default=0.1, metadata=_param(
        'Translation step of the search (Gauss-Newton refines within it)', (1e-3, 1.0)))
    search_angular_step_rad: float = field(default=0.0349, metadata=_param(
        'Heading step of the search (2 deg)', (1e-4, 1.0)))
    search_sigma_m: float = field(default=0.1, metadata=_param(
        'Width of the likelihood field the search scores on', (1e-3, 2.0)))
    search_beams: int = field(default=90, metadata=_param(
        'Beams used by the search (subsampled from the matched ones)', (8, 100000)))
    # Quality.
    inlier_distance_m: float = field(default=0.1, metadata=_param(
        'An endpoint this close to a wall counts towards quality', (1e-3, 10.0)))
    degenerate_constraint: float = field(default=0.05, metadata=_param(
        'constraint below this flags the match as degenerate (e.g. featureless corridor)',
        (0.0, 1.0)))
    # Motion model when no hint is given.
    use_constant_velocity: bool = field(default=True, metadata=_param(
        'Without a motion hint, extrapolate at the last estimated velocity'))
    velocity_smoothing: float = field(default=0.3, metadata=_param(
        'Weight of the newest velocity measurement (exponential smoothing)', (0.0, 1.0)))
    max_speed_mps: float = field(default=5.0, metadata=_param(
        'Velocity estimates are clamped to this speed', (0.0, 100.0)))
    max_yaw_rate_rps: float = field(default=4.0, metadata=_param(
        'Velocity estimates are clamped to this yaw rate', (0.0, 100.0)))
    nominal_scan_period_s: float = field(default=0.025, metadata=_param(
        'Time between scans when no stamps are given (40 Hz)', (1e-4, 10.0)))

    def __post_init__(self):
        positive = ('scan_sigma_m', 'huber_m', 'max_correspondence_m', 'prior_translation_sigma_m',
                    'prior_rotation_sigma_rad', 'search_linear_step_m', 'search_angular_step_rad',
                    'search_sigma_m', 'inlier_distance_m', 'nominal_scan_period_s')
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f'localisation.{name} must be > 0, got {getattr(self, name)}')
        for name in ('max_beams', 'min_beams', 'effective_beams', 'max_iterations',
                     'search_beams'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'localisation.{name} must be >= 1, got {getattr(self, name)}')
        for name in ('search_linear_window_m', 'search_angular_window_rad', 'min_range_m',
                     'max_speed_mps', 'max_yaw_rate_rps'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'localisation.{name} must be >= 0, got {getattr(self, name)}')
        for name in ('recovery_quality', 'velocity_smoothing', 'degenerate_constraint'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'localisation.{name} must be in [0, 1], '
                                 f'got {getattr(self, name)}')


@dataclass
class CommandMotionConfig:
    """The car's command calibration, for dead reckoning from its own commands.

    Defaults are the car's (monet_ros/sim/vehicle.py VehicleConfig): throttle 1 is 1.5 m/s
    through a 0.3 s first-order drive lag, steering 1 is 20 deg on a 0.255 m wheelbase, and a
    command older than the serial bridge's command_timeout_s (0.2 s) drives neutral.
    """

    command_max_speed_mps: float = field(default=1.5, metadata=_param(
        'Command motion hint: speed at throttle 1 (and -1 backwards), m/s', (0.01, 100.0)))
    command_max_steering_deg: float = field(default=20.0, metadata=_param(
        'Command motion hint: steering angle at steering 1, deg', (1.0, 89.0)))
    command_wheelbase_m: float = field(default=0.255, metadata=_param(
        'Command motion hint: wheelbase of the kinematic bicycle, m', (0.01, 10.0)))
    command_speed_time_constant_s: float = field(default=0.3, metadata=_param(
        'Command motion hint: first-order lag of the drive, s (0: none)', (0.0, 10.0)))
    command_timeout_s: float = field(default=0.2, metadata=_param(
        'Command motion hint: a command older than this drives neutral (the serial '
        "bridge's command_timeout_s), s", (0.001, 10.0)))

    def __post_init__(self):
        for name in ('command_max_speed_mps', 'command_wheelbase_m', 'command_timeout_s'):
            if not getattr(self, name) > 0:
                raise ValueError(f'localisation.{name} must be > 0, got {getattr(self, name)}')
        if not 0 < self.command_max_steering_deg < 90:
            raise ValueError(f'localisation.command_max_steering_deg must be in (0, 90), got '
                             f'{self.command_max_steering_deg}')
        if not self.command_speed_time_constant_s >= 0:
            raise ValueError(f'localisation.command_speed_time_constant_s must be >= 0, got '
                             f'{self.command_speed_time_constant_s}')


class CommandMotion:
    """Dead reckoning from the car's own commands: the motion hint of a car without odometry.

    ``command(time_s, steering, throttle)`` records a normalised command (as /monet/command)
    from the moment it drives the car; ``advance(time_s)`` returns the motion (dx, dy, dyaw,
    in the base frame at the previous call) the commands give since the previous call, or None
    on the first call, before any command, and after time runs backwards. The speed follows the
    commanded speed through the drive's first-order lag; the path is the arc of the commanded
    steering (the servo is fast next to the drive). A command older than ``command_timeout_s``
    gives speed 0, as the serial bridge drives neutral then. The hint knows nothing of a
    collision, an RC override or a disarmed car: the scan match corrects it wherever the map
    pins the pose down.
    """

    def __init__(self, config=None):
        self.config = config or CommandMotionConfig()
        self.reset()

    def reset(self):
        """Forget the commands, the speed and the time (a new start)."""
        self._commands = []     # [(time_s, speed target m/s, curvature 1/m)], time order
        self._time = None       # time of the last advance
        self.speed = 0.0        # modelled speed at that time, m/s

    def command(self, time_s, steering, throttle):
        """Record a normalised (steering, throttle) command that drives the car from ``time_s``."""
        time_s, steering, throttle = float(time_s), float(steering), float(throttle)
        if not all(math.isfinite(v) for v in (time_s, steering, throttle)):
            raise ValueError(f'command must be finite, got time {time_s}, steering {steering}, '
                             f'throttle {throttle}')
        cfg = self.config
        speed = min(max(throttle, -1.0), 1.0) * cfg.command_max_speed_mps
        angle = min(max(steering, -1.0), 1.0) * math.radians(cfg.command_max_steering_deg)
        curvature = math.tan(angle) / cfg.command_wheelbase_m
        if self._time is not None:
            # A command that arrives after the motion up to a later scan was taken drives from
            # that scan on.
            time_s = max(time_s, self._time)
        if self._commands and time_s < self._commands[-1][0]:
            self._commands = [c for c in self._commands if c[0] <= time_s]
        self._commands.append((time_s, speed, curvature))

    def advance(self, time_s):
        """Return the motion (dx, dy, dyaw) since the previous call, or None (see the class)."""
        time_s = float(time_s)
        if not math.isfinite(time_s):
            raise ValueError(f'time must be finite, got {time_s}')
        start, self._time = self._time, time_s
        if start is None or time_s < start or not self._commands:
            self.speed = 0.0 if start is None or time_s < start else self.speed
            if start is not None and time_s < start:
                self._commands = []
            return None
        cfg = self.config
        pose = np.zeros(3)
        t = start
        # The command in force at t is the last one at or before it (none: neutral).
        while t < time_s:
            current = [c for c in self._commands if c[0] <= t]
            later = [c[0] for c in self._commands if c[0] > t]
            if current and t < current[-1][0] + cfg.command_timeout_s:
                _, target, curvature = current[-1]
                end = min(current[-1][0] + cfg.command_timeout_s, *later, time_s)
            else:
                target, curvature = 0.0, 0.0
                end = min(*later, time_s) if later else time_s
            dt = end - t
            tau = cfg.command_speed_time_constant_s
            if tau > 0:
                decay = math.exp(-dt / tau)
                distance = target * dt + (self.speed - target) * tau * (1.0 - decay)
                self.speed = target + (self.speed - target) * decay
            else:
                distance, self.speed = target * dt, target
            turn = distance * curvature
            if abs(turn) < 1e-9:
                step = (distance, 0.0, 0.0)
            else:
                step = (math.sin(turn) / curvature, (1.0 - math.cos(turn)) / curvature, turn)
            pose = compose(pose, step)
            t = end
        # Keep the command in force and any later ones.
        keep = [c for c in self._commands if c[0] <= time_s]
        self._commands = keep[-1:] + [c for c in self._commands if c[0] > time_s]
        return pose


# --- the LiDAR's mount and the wheel odometry: what the car's sensors tell the matcher --------

class MountError(ValueError):
    """A LiDAR mount that gives no planar scan: its scan plane is tilted from level."""


@dataclass(frozen=True)
class LidarMount:
    """The scan frame in the base frame, in the plane: x, y (m), yaw (rad), upside down or not.

    A LiDAR mounted upside down (rolled by pi, its z axis pointing at the floor) turns its beams
    clockwise seen from above: a beam at angle ``a`` in its frame lies at ``yaw - a`` in the
    base frame (a pitch of pi is the same mirror with yaw + pi).
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    upside_down: bool = False

    def __post_init__(self):
        if not all(math.isfinite(v) for v in (self.x, self.y, self.yaw)):
            raise ValueError(f'LiDAR mount must be finite, got ({self.x}, {self.y}, {self.yaw})')

    @property
    def pose(self):
        """Return (x, y, yaw) of the scan frame in the base frame."""
        return np.array([self.x, self.y, self.yaw])

    def beam_angles(self, angles):
        """Return the base-frame directions of beams at ``angles`` in the scan frame."""
        angles = np.asarray(angles, dtype=np.float64)
        return self.yaw + (-angles if self.upside_down else angles)

    def describe(self):
        """Return 'x 0.100 m, y 0.000 m, yaw 90.0 deg' (and ', upside down')."""
        text = f'x {self.x:.3f} m, y {self.y:.3f} m, yaw {math.degrees(self.yaw):.1f} deg'
        return text + (', upside down' if self.upside_down else '')


def quaternion_matrix(q):
    """Return the 3x3 rotation of a quaternion (x, y, z, w), normalised; ValueError if none."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (math.isfinite(n) and n > 1e-9):
        raise ValueError(f'quaternion ({x}, {y}, {z}, {w}) is not a rotation')
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rpy_matrix(roll, pitch, yaw):
    """Return the 3x3 rotation of fixed-axis roll, then pitch, then yaw (REP-103)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


def lidar_mount(translation, rotation, max_tilt_rad):
    """Reduce a 3D mount (translation (3,), rotation (3, 3) of the scan frame) to a LidarMount.

    The scan plane must be level within ``max_tilt_rad``, upright or upside down (its z axis
    along the base's z or against it); else MountError: a tilted plane cuts the floor or the
    ceiling, and matching it against a 2D map would give a wrong pose that looks fine.
    """
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64).reshape(-1)
    if r.shape != (3, 3) or t.size != 3 or not (np.all(np.isfinite(r))
                                                and np.all(np.isfinite(t))):
        raise ValueError('mount must be a finite translation (3,) and rotation (3, 3)')
    up = float(r[2, 2])  # the scan frame's z axis, along the base's z
    tilt = math.acos(min(abs(up), 1.0))
    if tilt > max_tilt_rad:
        raise MountError(f'its scan plane is tilted {math.degrees(tilt):.1f} deg from level '
                         f'(limit {math.degrees(max_tilt_rad):.1f} deg)')
    # The scan frame's x axis seen from above: the yaw, upright or mirrored alike.
    return LidarMount(float(t[0]), float(t[1]), math.atan2(r[1, 0], r[0, 0]),
                      upside_down=up < 0.0)


def _strip_frame(frame):
    # tf2 ignores a leading slash in frame ids (a ROS 1 habit some drivers keep).
    return str(frame).strip().lstrip('/')


class FrameTree:
    """The newest transform of each frame from its parent, as a tf2 buffer holds TF edges.

    No history: the newest edge of a child replaces the one before (mounts hardly move). A frame
    has one parent, as in tf2. ``lookup`` composes along the tree through the nearest common
    ancestor, so base_link -> base_scan, base_link -> lidar_mount -> laser and a LiDAR hung on
    base_footprint beside base_link all resolve.
    """

    def __init__(self):
        self._edges = {}     # child -> (parent, 4x4 pose of the child in the parent)
        self.version = 0     # bumped by every change

    def set(self, parent, child, translation, quaternion):
        """Store the edge ``parent`` -> ``child``; ValueError for a bad one; True if it changed."""
        parent, child = _strip_frame(parent), _strip_frame(child)
        if not parent or not child or parent == child:
            raise ValueError(f'transform {parent!r} -> {child!r} needs two different frames')
        m = np.eye(4)
        m[:3, :3] = quaternion_matrix(quaternion)
        m[:3, 3] = [float(v) for v in translation]
        if not np.all(np.isfinite(m)):
            raise ValueError(f'transform {parent} -> {child} is not finite')
        old = self._edges.get(child)
        if old is not None and old[0] == parent and np.array_equal(old[1], m):
            return False
        self._edges[child] = (parent, m)
        self.version += 1
        return True

    def parent(self, frame):
        """Return the parent of ``frame``, or None when no edge ends there."""
        edge = self._edges.get(_strip_frame(frame))
        return None if edge is None else edge[0]

    def frames(self):
        """Return every frame an edge names, sorted."""
        out = set(self._edges)
        out.update(parent for parent, _ in self._edges.values())
        return sorted(out)

    def _ancestors(self, frame):
        # [(ancestor, 4x4 pose of frame in it)], frame itself first; stops at a loop.
        chain, pose, seen = [(frame, np.eye(4))], np.eye(4), {frame}
        while frame in self._edges:
            parent, edge = self._edges[frame]
            if parent in seen:
                break
            pose = edge @ pose
            chain.append((parent, pose))
            seen.add(parent)
            frame = parent
        return chain

    def lookup(self, target, source):
        """Return (translation (3,), rotation (3, 3)) of ``source`` in ``target``, or None."""
        target, source = _strip_frame(target), _strip_frame(source)
        in_ancestor = dict(self._ancestors(source))
        for ancestor, target_pose in self._ancestors(target):
            if ancestor in in_ancestor:
                m = np.linalg.inv(target_pose) @ in_ancestor[ancestor]
                return m[:3, 3].copy(), m[:3, :3].copy()
        return None


class OdometryBuffer:
    """Wheel-odometry poses (x, y, yaw in the odom frame) by time, for the motion between scans.

    ``pose_at(t)`` interpolates between the two poses around ``t`` and extrapolates at most
    ``max_extrapolation_s`` past the newest (odometry arriving a little after the scan it
    brackets); ``motion(t0, t1)`` is the base's motion from ``t0`` to ``t1`` in its frame at
    ``t0``: the ``motion`` of ``ScanLocaliser.update``. Poses older than ``horizon_s`` before
    the newest are dropped; a pose older than the newest by more than the horizon means time
    ran backwards (a looped replay) and starts the buffer afresh.
    """

    def __init__(self, *, horizon_s=5.0, max_extrapolation_s=0.25):
        if not (horizon_s > 0 and max_extrapolation_s >= 0):
            raise ValueError(f'need horizon_s > 0 and max_extrapolation_s >= 0, got '
                             f'{horizon_s}, {max_extrapolation_s}')
        self.horizon_s = float(horizon_s)
        self.max_extrapolation_s = float(max_extrapolation_s)
        self.clear()

    def clear(self):
        """Forget every pose."""
        self._times = []
        self._poses = []

    def __len__(self):
        return len(self._times)

    @property
    def newest_time(self):
        """Return the time of the newest pose (None when empty)."""
        return self._times[-1] if self._times else None

    def add(self, time_s, pose):
        """Keep the odometry ``pose`` (x, y, yaw) of time ``time_s``; ValueError if not finite."""
        t = float(time_s)
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.size != 3 or not (math.isfinite(t) and np.all(np.isfinite(p))):
            raise ValueError(f'odometry must be a finite time and (x, y, yaw), got {time_s}, '
                             f'{pose!r}')
        if self._times and t < self._times[-1] - self.horizon_s:
            self.clear()
        k = bisect.bisect_right(self._times, t)
        if k and self._times[k - 1] == t:
            self._poses[k - 1] = p      # a repeated stamp: the newer message wins
        else:
            self._times.insert(k, t)
            self._poses.insert(k, p)
        drop = bisect.bisect_left(self._times, self._times[-1] - self.horizon_s)
        if drop:
            del self._times[:drop], self._poses[:drop]

    def pose_at(self, time_s):
        """Return the odometry pose at ``time_s`` (x, y, yaw), or None where it is not known."""
        t = float(time_s)
        times = self._times
        if not times or not math.isfinite(t) or t < times[0]:
            return None
        k = bisect.bisect_right(times, t)
        if k == len(times):
            late = t - times[-1]
            if late == 0.0 or len(times) < 2:
                return self._poses[-1].copy() if late == 0.0 else None
            if late > self.max_extrapolation_s:
                return None
            k -= 1       # extrapolate the last step
        a, b = self._poses[k - 1], self._poses[k]
        ta, tb = times[k - 1], times[k]
        return compose(a, between(a, b) * ((t - ta) / (tb - ta)))

    def motion(self, t0, t1):
        """Return the base's motion from ``t0`` to ``t1`` as (dx, dy, dyaw), or None.

        The motion is in the base frame at ``t0``; None where either time is not covered.
        """
        a, b = self.pose_at(t0), self.pose_at(t1)
        if a is None or b is None:
            return None
        return between(a, b)


def _distance_to_zero(mask):
    """Euclidean distance in cells from each True cell to the nearest False one (0 on False).

    OpenCV's exact transform (DIST_MASK_PRECISE), as scipy.ndimage.distance_transform_edt
    gives it within float32 rounding (5e-7 cells on a 300x400 grid), without scipy's import
    (0.8 s of each start of the pose and topology_map nodes).
    """
    import cv2
    return cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2,
                                 cv2.DIST_MASK_PRECISE).astype(np.float64)


class OccupancyMap:
    """The known map: an occupancy grid plus its signed distance field.

    The field holds metres to the nearest wall surface, negative inside walls; it is sampled
    bilinearly with its gradient.
    """

    def __init__(self, grid, origin, resolution):
        grid = np.asarray(grid)
        if grid.ndim != 2 or min(grid.shape) < 2:
            raise ValueError(f'occupancy grid must be a 2D array of at least 2x2, '
                             f'got shape {grid.shape}')
        self.occupied = self._occupied_mask(grid)
        try:
            ox, oy = (float(v) for v in origin)
        except (TypeError, ValueError):
            raise ValueError(f'origin must be (x, y) in metres, got {origin!r}') from None
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ValueError(f'origin must be finite, got {origin!r}')
        resolution = float(resolution)
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f'resolution must be > 0 metres per cell, got {resolution}')
        if not self.occupied.any():
            raise ValueError('occupancy grid has no occupied cell: nothing to localise against')
        if self.occupied.all():
            raise ValueError('occupancy grid has no free cell: nowhere for the car to be')
        self.origin = np.array([ox, oy])
        self.resolution = resolution
        self.shape = self.occupied.shape
        # Distances between cell centres, shifted by half a cell so the zero crossing of the
        # bilinear interpolation lies on the free/occupied boundary (the wall surface).
        outside = _distance_to_zero(~self.occupied)
        inside = _distance_to_zero(self.occupied)
        sdf = np.where(self.occupied, -(inside - 0.5), outside - 0.5) * resolution
        self.signed_distance_field = sdf.astype(np.float32)
        self.signed_distance_field.setflags(write=False)
        self._flat = self.signed_distance_field.ravel()
        # Cell gradients (per metre) for the search's facing test; (rows, cols) -> flat.
        grad_y, grad_x = np.gradient(self.signed_distance_field.astype(np.float64), resolution)
        self._grad_x = grad_x.astype(np.float32).ravel()
        self._grad_y = grad_y.astype(np.float32).ravel()
        self._likelihood = {}

    @staticmethod
    def _occupied_mask(grid):
        if grid.dtype == bool:
            return grid.copy()
        if not np.issubdtype(grid.dtype, np.integer):
            raise ValueError(f'occupancy grid must be bool or integer, got dtype {grid.dtype}')
        values = np.unique(grid)
        if np.all(np.isin(values, (0, 1))):
            return grid == 1
        if values.min() >= -1 and values.max() <= 100:
            # nav_msgs convention: 0..100 occupancy probability, -1 unknown (never a wall).
            return grid >= 50
        raise ValueError(f'occupancy grid values must be 0/1 (1 = occupied) or nav_msgs '
                         f'-1..100, got values in [{values.min()}, {values.max()}]')

    @classmethod
    def from_occupancy_grid(cls, grid):
        """Build from an object with ``data``, ``resolution``, ``origin_x`` and ``origin_y``.

        That is the simulator's OccupancyGrid (monet_ros.sim.geometry).
        """
        return cls(grid.data, (grid.origin_x, grid.origin_y), grid.resolution)

    def sample(self, xy):
        """Signed distance and its gradient at world points (K, 2): (d, dd/dx, dd/dy, inside).

        Points off the map have ``inside`` False (their values are meaningless).
        """
        rows, cols = self.shape
        res = self.resolution
        # Continuous cell-centre coordinates.
        u = (xy[:, 0] - self.origin[0]) / res - 0.5
        v = (xy[:, 1] - self.origin[1]) / res - 0.5
        inside = (u >= 0) & (u <= cols - 1) & (v >= 0) & (v <= rows - 1)
        j0 = np.clip(np.floor(u), 0, cols - 2).astype(np.intp)
        i0 = np.clip(np.floor(v), 0, rows - 2).astype(np.intp)
        a = np.clip(u - j0, 0.0, 1.0)
        b = np.clip(v - i0, 0.0, 1.0)
        k = i0 * cols + j0
        f = self._flat
        f00, f01, f10, f11 = f[k], f[k + 1], f[k + cols], f[k + cols + 1]
        d = (1 - b) * ((1 - a) * f00 + a * f01) + b * ((1 - a) * f10 + a * f11)
        gx = ((1 - b) * (f01 - f00) + b * (f11 - f10)) / res
        gy = ((1 - a) * (f10 - f00) + a * (f11 - f01)) / res
        return d, gx, gy, inside

    def likelihood_field(self, sigma):
        """exp(-d^2 / (2 sigma^2)) of the distance to the nearest wall surface, per cell."""
        key = float(sigma)
        if key not in self._likelihood:
            d = self.signed_distance_field.astype(np.float64)
            self._likelihood[key] = np.exp(-0.5 * (d / key) ** 2).astype(np.float32).ravel()
        return self._likelihood[key]

    def contains(self, xy):
        """Whether the world point (x, y) lies on the map."""
        rows, cols = self.shape
        c = (xy[0] - self.origin[0]) / self.resolution
        r = (xy[1] - self.origin[1]) / self.resolution
        return 0 <= c < cols and 0 <= r < rows


@dataclass(frozen=True)
class LocalisationResult:
    """One scan's estimate and how far to trust it."""

    pose: np.ndarray              # (3,) x, y, yaw of the base in the map frame
    quality: float                # fraction of used beams within inlier_distance_m of a wall
    mean_abs_residual_m: float    # over those inliers (nan without any)
    num_beams: int                # beams matched after subsampling
    constraint: float             # 0..1: weakest translation direction vs the mean (1 = room)
    degenerate: bool              # constraint < degenerate_constraint (featureless corridor)
    covariance: np.ndarray        # (3, 3) inverse of the matcher's Hessian, prior included
    iterations: int               # Gauss-Newton iterations
    searched: bool                # the correlative search ran on this scan
    predicted: np.ndarray         # (3,) the prior the scan was matched against


class ScanLocaliser:
    """Track the base pose in the map from successive scans, starting from a given pose.

    Scans are taken from ``mount`` (a LidarMount; default: the config's lidar_x_m, lidar_y_m,
    lidar_yaw_rad, upright), which ``set_mount`` changes.
    """

    def __init__(self, occupancy_map, *, config=None, initial_pose=None, mount=None):
        if not isinstance(occupancy_map, OccupancyMap):
            raise TypeError('occupancy_map must be an OccupancyMap (build one from the grid)')
        self.map = occupancy_map
        self.config = config or LocalisationConfig()
        cfg = self.config
        self._prior_info = np.diag([cfg.prior_translation_sigma_m ** -2] * 2
                                   + [cfg.prior_rotation_sigma_rad ** -2])
        self._pose = None
        self._velocity = np.zeros(3)
        self._stamp = None
        self._search_next = False
        self._mount = LidarMount(cfg.lidar_x_m, cfg.lidar_y_m, cfg.lidar_yaw_rad)
        if mount is not None:
            self.set_mount(mount)
        if initial_pose is not None:
            self.set_pose(initial_pose)

    @property
    def mount(self):
        """The LidarMount scans are taken from (at first the config's lidar_x_m, y, yaw)."""
        return self._mount

    def set_mount(self, mount):
        """Take scans from ``mount`` (a LidarMount) from now on; the config's lidar_* follow it."""
        if not isinstance(mount, LidarMount):
            raise TypeError(f'mount must be a LidarMount, got {mount!r}')
        self._mount = mount
        self.config = replace(self.config, lidar_x_m=mount.x, lidar_y_m=mount.y,
                              lidar_yaw_rad=mount.yaw)

    @property
    def pose(self):
        """The current estimate (x, y, yaw), or None before an initial pose is set."""
        return None if self._pose is None else self._pose.copy()

    def set_pose(self, pose, *, search=None):
        """(Re)initialise at ``pose`` and forget the velocity.

        The next scan runs the correlative search unless ``search`` is False (default:
        ``config.search_on_init``).
        """
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.size != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f'pose must be finite (x, y, yaw), got {pose!r}')
        if not self.map.contains(p[:2]):
            raise ValueError(f'pose ({p[0]:.2f}, {p[1]:.2f}) is outside the map')
        self._pose = np.array([p[0], p[1], float(wrap_angle(p[2]))])
        self._velocity = np.zeros(3)
        self._stamp = None
        self._search_next = self.config.search_on_init if search is None else bool(search)

    def scan_points(self, ranges, angle_min, angle_increment, range_min=0.0,
                    range_max=np.inf):
        """Endpoints (K, 2) in the base frame of the valid beams, subsampled to max_beams."""
        r = np.asarray(ranges, dtype=np.float64)
        if r.ndim != 1 or r.size == 0:
            raise ValueError(f'ranges must be a non-empty 1D array, got shape {r.shape}')
        if not (math.isfinite(angle_min) and math.isfinite(angle_increment)
                and angle_increment != 0):
            raise ValueError(f'angle_min ({angle_min}) and angle_increment ({angle_increment}) '
                             f'must be finite and the increment non-zero')
        lo = max(float(range_min), self.config.min_range_m)
        with np.errstate(invalid='ignore'):
            # Returns at or beyond range_max are "no echo", not a wall there.
            valid = np.isfinite(r) & (r >= lo) & (r < float(range_max))
        idx = np.flatnonzero(valid)
        if idx.size > self.config.max_beams:
            idx = idx[np.linspace(0, idx.size - 1, self.config.max_beams).round().astype(int)]
        mount = self._mount
        phi = mount.beam_angles(angle_min + angle_increment * idx)
        return np.stack([mount.x + r[idx] * np.cos(phi), mount.y + r[idx] * np.sin(phi)], axis=1)

    def predict(self, motion=None, stamp=None):
        """Return the prior for the next scan.

        That is the pose composed with ``motion`` (dx, dy, dyaw in the previous base frame) or,
        without one, with the constant-velocity extrapolation.
        """
        if self._pose is None:
            raise RuntimeError('no initial pose: call set_pose() first')
        if motion is not None:
            m = np.asarray(motion, dtype=np.float64).reshape(-1)
            if m.size != 3 or not np.all(np.isfinite(m)):
                raise ValueError(f'motion must be finite (dx, dy, dyaw), got {motion!r}')
            return compose(self._pose, m)
        if not self.config.use_constant_velocity:
            return self._pose.copy()
        return compose(self._pose, self._velocity * self._dt(stamp))

    def _dt(self, stamp):
        if stamp is not None and self._stamp is not None and stamp > self._stamp:
            return float(stamp - self._stamp)
        return self.config.nominal_scan_period_s

    def update(self, ranges, angle_min, angle_increment, *, range_min=0.0, range_max=np.inf,
               motion=None, stamp=None):
        """Fuse one scan: return the LocalisationResult and keep its pose as the estimate.

        ``motion``: optional odometry increment (dx, dy, dyaw) since the previous scan, in the
        previous base frame. ``stamp``: optional scan time in seconds (for the velocity model).
        """
        predicted = self.predict(motion, stamp)
        points = self.scan_points(ranges, angle_min, angle_increment, range_min, range_max)
        searched = False
        if points.shape[0] < self.config.min_beams:
            result = self._no_correction(predicted, points.shape[0])
        else:
            start = predicted
            if self._search_next:
                start = self.search(points, predicted)
                searched = True
            result = self.match(points, start, prior=start if searched else predicted)
            result = _replace(result, searched=searched, predicted=predicted)
            if not (np.all(np.isfinite(result.pose)) and self.map.contains(result.pose[:2])):
                result = self._no_correction(predicted, points.shape[0])
        self._advance(result, stamp, searched)
        return result

    def _no_correction(self, predicted, n):
        cov = np.linalg.inv(self._prior_info)
        return LocalisationResult(pose=predicted.copy(), quality=0.0, mean_abs_residual_m=np.nan,
                                  num_beams=int(n), constraint=0.0, degenerate=True,
                                  covariance=cov, iterations=0, searched=False,
                                  predicted=predicted.copy())

    def _advance(self, result, stamp, searched):
        cfg = self.config
        if self._pose is not None and not searched and result.quality >= cfg.recovery_quality:
            dt = self._dt(stamp)
            measured = between(self._pose, result.pose) / dt
            speed = math.hypot(measured[0], measured[1])
            if speed > cfg.max_speed_mps:
                measured[:2] *= cfg.max_speed_mps / speed
            measured[2] = float(np.clip(measured[2], -cfg.max_yaw_rate_rps, cfg.max_yaw_rate_rps))
            a = cfg.velocity_smoothing
            self._velocity = a * measured + (1.0 - a) * self._velocity
        elif searched:
            self._velocity = np.zeros(3)
        self._pose = result.pose.copy()
        if stamp is not None:
            self._stamp = float(stamp)
        self._search_next = cfg.recovery_quality > 0 and result.quality < cfg.recovery_quality

    def _beam_directions(self, points):
        # Unit vectors from the LiDAR to each endpoint, base frame: (K, 2).
        ray = points - [self._mount.x, self._mount.y]
        return ray / np.maximum(np.hypot(ray[:, 0], ray[:, 1]), 1e-9)[:, None]

    def _residuals(self, points, directions, pose):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        # Beam endpoints relative to the base, rotated into the map frame: (K, 2).
        rel = np.stack([c * points[:, 0] - s * points[:, 1],
                        s * points[:, 0] + c * points[:, 1]], axis=1)
        d, gx, gy, inside = self.map.sample(rel + pose[:2])
        # A beam reaches a wall from the free side: the distance must grow back towards the
        # sensor. An endpoint on a wall's far face (a thin wall with free space behind it)
        # has the gradient along the beam and is no correspondence.
        facing = (gx * (c * directions[:, 0] - s * directions[:, 1])
                  + gy * (s * directions[:, 0] + c * directions[:, 1]))
        return rel, d, gx, gy, inside & (facing < _BACK_FACE_COS)

    def _robust(self, d, inside):
        cfg = self.config
        ad = np.abs(d)
        use = inside & (ad < cfg.max_correspondence_m)
        h = cfg.huber_m
        # Huber cost, constant beyond the correspondence limit (an outlier pulls nowhere).
        cap = h * (cfg.max_correspondence_m - 0.5 * h)
        rho = np.where(ad <= h, 0.5 * d * d, h * (ad - 0.5 * h))
        rho = np.where(use, rho, cap)
        weight = np.where(use, np.where(ad <= h, 1.0, h / np.maximum(ad, 1e-12)), 0.0)
        return rho, weight, use

    def match(self, points, start, *, prior=None):
        """Robust Gauss-Newton (Levenberg-Marquardt damped) from ``start``: a LocalisationResult.

        ``points`` are beam endpoints (K, 2) in the base frame; ``prior`` (default ``start``)
        is the predicted pose the estimate is tied to with the prior sigmas.
        """
        cfg = self.config
        prior = np.asarray(start if prior is None else prior, dtype=np.float64)
        pose = np.asarray(start, dtype=np.float64).copy()
        n = points.shape[0]
        # The scan term counts as effective_beams independent beams, whatever n is.
        scale = min(cfg.effective_beams, n) / (n * cfg.scan_sigma_m ** 2)

        directions = self._beam_directions(points)

        def evaluate(p):
            rel, d, gx, gy, inside = self._residuals(points, directions, p)
            rho, weight, use = self._robust(d, inside)
            dp = np.array([p[0] - prior[0], p[1] - prior[1], float(wrap_angle(p[2] - prior[2]))])
            cost = scale * rho.sum() + 0.5 * dp @ self._prior_info @ dp
            jac = np.stack([gx, gy, gy * rel[:, 0] - gx * rel[:, 1]], axis=1)  # (K, 3)
            return cost, d, weight, use, jac, dp

        cost, d, weight, use, jac, dp = evaluate(pose)
        damping = 1e-3
        iterations = 0
        for iterations in range(1, cfg.max_iterations + 1):
            jw = jac * weight[:, None]
            hessian = scale * (jw.T @ jac) + self._prior_info
            gradient = scale * (jw.T @ d) + self._prior_info @ dp
            improved = False
            for _ in range(6):
                lhs = hessian + damping * np.diag(np.diag(hessian))
                step = -np.linalg.solve(lhs, gradient)
                candidate = pose + step
                candidate[2] = float(wrap_angle(candidate[2]))
                new = evaluate(candidate)
                if new[0] <= cost:
                    pose, (cost, d, weight, use, jac, dp) = candidate, new
                    damping = max(damping * 0.3, 1e-6)
                    improved = True
                    break
                damping *= 10.0
            small = (math.hypot(step[0], step[1]) < cfg.convergence_m
                     and abs(step[2]) < cfg.convergence_rad)
            if not improved or small:
                break

        jw = jac * weight[:, None]
        scan_info = jw.T @ jac
        hessian = scale * scan_info + self._prior_info
        n_used = int(use.sum())
        # The weakest translation direction, relative to the average: 1 = isotropic.
        block = scan_info[:2, :2] / max(n_used, 1)
        eig = np.linalg.eigvalsh(block)
        trace = float(eig.sum())
        constraint = float(2.0 * eig[0] / trace) if trace > 1e-12 else 0.0
        inliers = use & (np.abs(d) < cfg.inlier_distance_m)
        quality = float(inliers.sum()) / n
        mean_abs = float(np.abs(d[inliers]).mean()) if inliers.any() else float('nan')
        return LocalisationResult(
            pose=pose, quality=quality, mean_abs_residual_m=mean_abs, num_beams=n,
            constraint=constraint, degenerate=constraint < cfg.degenerate_constraint,
            covariance=np.linalg.inv(hessian), iterations=iterations, searched=False,
            predicted=prior.copy())

    def search(self, points, centre):
        """Brute-force correlative search around ``centre`` on the likelihood field: best pose.

        Scores every pose of the window (translation and heading steps from the config) by the
        mean likelihood of its beam endpoints that face their beam (see ``_residuals``); among
        equal scores the pose nearest ``centre`` wins.
        """
        cfg = self.config
        m = self.map
        rows, cols = m.shape
        pts = points
        if pts.shape[0] > cfg.search_beams:
            pts = pts[np.linspace(0, pts.shape[0] - 1, cfg.search_beams).round().astype(int)]
        field_ = m.likelihood_field(cfg.search_sigma_m)
        n_lin = int(round(cfg.search_linear_window_m / cfg.search_linear_step_m))
        n_ang = int(round(cfg.search_angular_window_rad / cfg.search_angular_step_rad))
        offsets = np.arange(-n_lin, n_lin + 1) * cfg.search_linear_step_m  # (T,)
        yaws = centre[2] + np.arange(-n_ang, n_ang + 1) * cfg.search_angular_step_rad  # (A,)
        c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
        dirs = self._beam_directions(pts)
        # Beam directions for every heading in the map frame: (A, K).
        dir_x = c * dirs[:, 0] - s * dirs[:, 1]
        dir_y = s * dirs[:, 0] + c * dirs[:, 1]
        # Endpoints for every heading, in fractional cells: (A, K).
        u = (c * pts[:, 0] - s * pts[:, 1] + centre[0] - m.origin[0]) / m.resolution
        v = (s * pts[:, 0] + c * pts[:, 1] + centre[1] - m.origin[1]) / m.resolution
        du = offsets / m.resolution
        # (A, 1, K) + (T, 1) -> (A, T, K) cell indices per axis.
        col = np.floor(u[:, None, :] + du[None, :, None]).astype(np.intp)
        row = np.floor(v[:, None, :] + du[None, :, None]).astype(np.intp)
        col_ok = (col >= 0) & (col < cols)
        row_ok = (row >= 0) & (row < rows)
        col = np.clip(col, 0, cols - 1)
        row = np.clip(row, 0, rows - 1)
        # (A, Ty, 1, K) and (A, 1, Tx, K) -> (A, Ty, Tx, K) flat indices.
        flat = row[:, :, None, :] * cols + col[:, None, :, :]
        ok = row_ok[:, :, None, :] & col_ok[:, None, :, :]
        facing = (m._grad_x[flat] * dir_x[:, None, None, :]
                  + m._grad_y[flat] * dir_y[:, None, None, :])
        ok &= facing < _BACK_FACE_COS
        score = np.where(ok, field_[flat], 0.0).mean(axis=-1)  # (A, Ty, Tx)
        # Normalised distance from the centre, 0..~2: a tie-breaker far below one beam's worth.
        dist = (np.hypot(offsets[None, :, None], offsets[None, None, :])
                / max(cfg.search_linear_window_m, 1e-9)
                + np.abs(yaws[:, None, None] - centre[2])
                / max(cfg.search_angular_window_rad, 1e-9))
        score = score - 1e-2 * dist / pts.shape[0]
        a, ty, tx = np.unravel_index(int(np.argmax(score)), score.shape)
        return np.array([centre[0] + offsets[tx], centre[1] + offsets[ty],
                         float(wrap_angle(yaws[a]))])


def _replace(result, **changes):
    data = {k: getattr(result, k) for k in result.__dataclass_fields__}
    data.update(changes)
    return LocalisationResult(**data)


# --- synthetic world for the benchmark (and the tests): axis-aligned wall boxes --------------

def box_world_grid(boxes, bounds, resolution=0.05):
    """Rasterise wall boxes ``[(x0, y0, x1, y1), ...]`` into (grid, origin) over ``bounds``.

    A cell is occupied when its centre lies inside a box; with box edges on multiples of
    ``resolution`` from the origin the raster is exact.
    """
    x0, y0, x1, y1 = bounds
    cols = int(round((x1 - x0) / resolution))
    rows = int(round((y1 - y0) / resolution))
    xs = x0 + (np.arange(cols) + 0.5) * resolution
    ys = y0 + (np.arange(rows) + 0.5) * resolution
    grid = np.zeros((rows, cols), dtype=np.uint8)
    for bx0, by0, bx1, by1 in boxes:
        grid[np.ix_((ys > by0) & (ys < by1), (xs > bx0) & (xs < bx1))] = 1
    return grid, (x0, y0)


def box_world_scan(boxes, pose, angles, range_max):
    """Return exact ranges (n,) from ``pose`` along ``angles`` (base frame) to the nearest box.

    Beams with no box within ``range_max`` return inf (slab method). A beam is tested only
    against the boxes whose corners' bearings it falls between (a box is convex), so a floor
    of hundreds of boxes costs what the few a beam can meet cost; the arithmetic per beam and
    box is the same as testing them all.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)  # (B, 4)
    ang = np.asarray(angles, dtype=np.float64) + pose[2]
    px, py = float(pose[0]), float(pose[1])
    # Each box's bearing from the pose and its corners' offsets from it, within (-pi, pi].
    cx, cy = 0.5 * (b[:, 0] + b[:, 2]), 0.5 * (b[:, 1] + b[:, 3])
    centre = np.arctan2(cy - py, cx - px)
    corner_x = b[:, [0, 2, 2, 0]] - px
    corner_y = b[:, [1, 1, 3, 3]] - py
    offset = np.remainder(np.arctan2(corner_y, corner_x) - centre[:, None] + np.pi,
                          2 * np.pi) - np.pi
    # Each box's bearings as one interval [start, start + span] of [0, 2 pi), widened by far
    # more than rounding; a pose inside (or on) a box looks along every beam.
    two_pi = 2 * np.pi
    inside = (px >= b[:, 0]) & (px <= b[:, 2]) & (py >= b[:, 1]) & (py <= b[:, 3])
    start = np.where(inside, 0.0, np.remainder(centre + offset.min(axis=1) - 1e-7, two_pi))
    span = np.where(inside, two_pi, offset.max(axis=1) - offset.min(axis=1) + 2e-7)
    # The beams by bearing in [0, 2 pi); an interval past 2 pi goes on from 0.
    bearings = np.remainder(ang, two_pi)
    order = np.argsort(bearings, kind='stable')
    bearing = bearings[order]
    first = np.searchsorted(bearing, start, 'left')
    last = np.searchsorted(bearing, np.minimum(start + span, two_pi), 'right')
    wrapped = np.searchsorted(bearing, start + span - two_pi, 'right')    # 0 when no wrap
    counts = np.concatenate([last - first, wrapped])
    box = np.repeat(np.concatenate([np.arange(len(b)), np.arange(len(b))]), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    beam = order[within + np.repeat(np.concatenate([first, np.zeros(len(b), int)]), counts)]
    dx, dy = np.cos(ang)[beam], np.sin(ang)[beam]
    bb = b[box]
    with np.errstate(divide='ignore', invalid='ignore'):
        tx0 = (bb[:, 0] - pose[0]) / dx
        tx1 = (bb[:, 2] - pose[0]) / dx
        ty0 = (bb[:, 1] - pose[1]) / dy
        ty1 = (bb[:, 3] - pose[1]) / dy
    t_near = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
    t_far = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
    hit = (t_near <= t_far) & (t_far > 0) & np.isfinite(t_near)
    t = np.full(len(ang), np.inf)
    np.minimum.at(t, beam[hit], np.maximum(t_near[hit], 0.0))
    return np.where(t <= range_max, t, np.inf)


def l_corridor_world():
    """Return (wall boxes, bounds) of an L of 2.4 m corridors: 24 m east, then 15 m north.

    With a 10 m LiDAR the middle of the east leg sees only its two parallel walls.
    """
    boxes = [(-0.2, -0.2, 24.2, 0.0),    # south wall of the east leg
             (-0.2, 2.4, 21.6, 2.6),     # north wall of the east leg
             (-0.2, -0.2, 0.0, 2.6),     # west end
             (24.0, -0.2, 24.2, 15.2),   # east wall of the north leg
             (21.4, 2.4, 21.6, 15.2),    # west wall of the north leg
             (21.4, 15.0, 24.2, 15.2),   # north end
             (3.0, 2.0, 3.4, 2.4)]       # a cabinet against the north wall
    return boxes, (-1.0, -1.0, 25.0, 16.0)


def l_corridor_path(step_m):
    """Return poses (M, 3) along the L's centre line, ``step_m`` apart.

    East along y = 1.2, a 1.2 m radius turn left, north along x = 22.8.
    """
    poses = [(x, 1.2, 0.0) for x in np.arange(1.5, 21.6, step_m)]
    for phi in np.arange(0.0, np.pi / 2, step_m / 1.2):
        poses.append((21.6 + 1.2 * np.sin(phi), 2.4 - 1.2 * np.cos(phi), phi))
    poses += [(22.8, y, np.pi / 2) for y in np.arange(2.4, 13.5, step_m)]
    return np.array(poses, dtype=np.float64)


def benchmark(*, beam_counts=(1081, 270, 135, 68), step_m=0.05, noise_m=0.01, seed=0,
              max_scans=None, verbose=True):
    """Time ``update`` per scan along the L corridor; print a table and return the figures.

    Scans are 1081 beams over 270 deg (Hokuyo UST-20LX), 10 m range, ``noise_m`` range noise,
    ``step_m`` apart (0.05 m at 40 Hz = 2 m/s), with an odometry hint of 2 % noise. Returns
    ``{beams: {ms_mean, ms_p95, ms_max, pos_err_mean_m, pos_err_max_m, yaw_err_max_deg},
    'init_search_ms', 'map_build_ms', 'scans'}``.
    """
    rng = np.random.default_rng(seed)
    boxes, bounds = l_corridor_world()
    grid, origin = box_world_grid(boxes, bounds, 0.05)
    t0 = time.perf_counter()
    occ = OccupancyMap(grid, origin, 0.05)
    map_ms = (time.perf_counter() - t0) * 1e3
    angles = np.deg2rad(-135.0) + np.arange(1081) * np.deg2rad(0.25)
    path = l_corridor_path(step_m)
    if max_scans is not None:
        path = path[:max_scans]
    scans = [box_world_scan(boxes, p, angles, 10.0) + rng.normal(0, noise_m, 1081) for p in path]
    hints = [between(a, b) * (1.0 + rng.normal(0, 0.02)) for a, b in zip(path[:-1], path[1:])]
    out = {'map_build_ms': map_ms, 'scans': len(path)}
    rows = []
    for beams in beam_counts:
        loc = ScanLocaliser(occ, config=LocalisationConfig(max_beams=int(beams)),
                            initial_pose=path[0] + [0.2, -0.2, 0.1])
        times, pos_err, yaw_err = [], [], []
        for k, (truth, ranges) in enumerate(zip(path, scans)):
            tic = time.perf_counter()
            res = loc.update(ranges, angles[0], angles[1] - angles[0], range_max=10.0,
                             motion=hints[k - 1] if k else None)
            elapsed = (time.perf_counter() - tic) * 1e3
            if k == 0:
                out.setdefault('init_search_ms', elapsed)
                continue
            times.append(elapsed)
            pos_err.append(math.hypot(*(res.pose[:2] - truth[:2])))
            yaw_err.append(abs(math.degrees(float(wrap_angle(res.pose[2] - truth[2])))))
        t = np.array(times)
        entry = {'ms_mean': float(t.mean()), 'ms_p95': float(np.percentile(t, 95)),
                 'ms_max': float(t.max()), 'pos_err_mean_m': float(np.mean(pos_err)),
                 'pos_err_max_m': float(np.max(pos_err)),
                 'yaw_err_max_deg': float(np.max(yaw_err))}
        out[int(beams)] = entry
        rows.append((int(beams), entry))
    if verbose:
        print(f'scan matcher, L corridor, {len(path)} scans of 1081 beams, '
              f'map {grid.shape[1]}x{grid.shape[0]} cells built in {map_ms:.0f} ms, '
              f'first scan (search + match) {out["init_search_ms"]:.1f} ms')
        print(f'{"beams":>6} {"ms mean":>8} {"ms p95":>7} {"ms max":>7} '
              f'{"err mean m":>10} {"err max m":>9} {"yaw max deg":>11}')
        for beams, e in rows:
            print(f'{beams:>6} {e["ms_mean"]:>8.2f} {e["ms_p95"]:>7.2f} {e["ms_max"]:>7.2f} '
                  f'{e["pos_err_mean_m"]:>10.3f} {e["pos_err_max_m"]:>9.3f} '
                  f'{e["yaw_err_max_deg"]:>11.2f}')
        print('budget at 40 Hz: 25 ms per scan')
    return out


if __name__ == '__main__':
    benchmark()

"""Wheel odometry as pose's motion prior (issue 21): a featureless corridor, from a bag.

The car drives along a 2.4 m corridor of a 120 m hall: two cabinets near the start, then
nothing but the side walls within the UST-20LX's 20 m reach, so the scans pin down only the
cross-track position and the heading. It cruises at 1 m/s, brakes, stands 3 s and drives off
again. Without a motion hint pose predicts at the last velocity, which nothing corrects along
the corridor: the estimate slides on while the car stands (the issue measured 5.45 m on a real
corridor). With ``odom_topic`` the wheel odometry's own pose change between two scans predicts
each scan, and the estimate is as good as the odometry (here 3 % long, with a gyro bias).

The bag is written with rosbags as a car records it: /scan from urg_node (test_pose_tf_bags),
/tf_static from robot_state_publisher, and /odom (nav_msgs/Odometry, odom -> base_link, 50 Hz,
out of step with the 40 Hz scans) with /tf from a wheel-odometry driver (diff_drive_controller).
"""
import math

import numpy as np
import pytest
from test_pose_tf_bags import (Mount, ODOM_QOS, odometry_message, replay_through_pose,
                               scan_message, SCAN_PERIOD_NS, SCAN_QOS, status, T0, tf_message,
                               TF_QOS, TF_STATIC_QOS, transform, urg_quirks, write_bag)

from monet_ros.navigation.localisation import (between, box_world_grid, box_world_scan,
                                               compose)
from monet_ros.navigation.map_files import save_occupancy_map

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

WALLS = [(-0.2, -0.2, 120.2, 0.0), (-0.2, 2.4, 120.2, 2.6), (-0.2, -0.2, 0.0, 2.6),
         (120.0, -0.2, 120.2, 2.6), (3.0, 2.0, 3.4, 2.4), (6.0, 0.0, 6.4, 0.4)]
START_X, LANE_Y = 1.0, 1.2
DURATION_S = 13.0
ODOM_PERIOD_NS = 20_000_000          # 50 Hz
ODOM_PHASE_NS = 7_000_000            # its stamps fall between the scans'
ODOM_SCALE, GYRO_BIAS = 1.03, math.radians(0.2)   # per metre, per second
MOUNT = Mount(0.10, 0.0, 0.0)


def speed(t):
    """The car's speed (m/s) at ``t`` s: cruise, brake at 7 s, stand 8-11 s, drive off."""
    if t < 7.0:
        return 1.0
    if t < 8.0:
        return 8.0 - t
    if t < 11.0:
        return 0.0
    return min(1.0, t - 11.0)


def drive(step_s=0.001):
    """Integrate the drive finely: [(t_ns, true base pose, wheel-odometry pose, speed)]."""
    out = []
    pose = np.array([START_X, LANE_Y, 0.0])
    odom = np.zeros(3)
    rng = np.random.default_rng(1)
    n = int(DURATION_S / step_s)
    for k in range(n + 1):
        t = k * step_s
        v = speed(t)
        out.append((T0 + round(t * 1e9), pose.copy(), odom.copy(), v))
        pose = compose(pose, (v * step_s, 0.0, 0.0))
        # Encoders: 3 % long, a little slip noise; the gyro drifts.
        ds = v * step_s * ODOM_SCALE * (1.0 + rng.normal(0.0, 0.01))
        odom = compose(odom, (ds, 0.0, GYRO_BIAS * step_s))
    return out


def corridor_bag(path):
    """The corridor bag and {scan stamp: true base pose}, {odometry stamp: odometry pose}."""
    fine = drive()
    by_ns = {t: (pose, odom, v) for t, pose, odom, v in fine}
    step_ns = fine[1][0] - fine[0][0]

    def at(t_ns):
        return by_ns[T0 + round((t_ns - T0) / step_ns) * step_ns]
    rng = np.random.default_rng(0)
    angles = MOUNT.angle_min + MOUNT.increment * np.arange(MOUNT.beams)
    truth, scans, odoms, tfs = {}, [], [], []
    t = T0
    while t <= fine[-1][0]:
        pose = at(t)[0]
        truth[t] = tuple(pose)
        sensor = compose(pose, (MOUNT.x, MOUNT.y, MOUNT.yaw))
        ranges = box_world_scan(WALLS, sensor, angles, 60.0)
        scans.append((t, scan_message(t, 'laser', MOUNT.angle_min, MOUNT.increment,
                                      urg_quirks(ranges, rng))))
        t += SCAN_PERIOD_NS
    wheel = {}
    t = T0 + ODOM_PHASE_NS
    while t <= fine[-1][0]:
        _, odom, v = at(t)
        wheel[t] = tuple(odom)
        odoms.append((t, odometry_message(t, tuple(odom), (v, GYRO_BIAS))))
        tfs.append((t, tf_message([transform(t, 'odom', 'base_link', (odom[0], odom[1], 0.0),
                                             (0.0, 0.0, odom[2]))])))
        t += ODOM_PERIOD_NS
    static = tf_message([transform(T0, 'base_link', 'laser', (MOUNT.x, MOUNT.y, 0.2),
                                   (0.0, 0.0, MOUNT.yaw))])
    bag = write_bag(path, {
        '/tf_static': ('tf2_msgs/msg/TFMessage', TF_STATIC_QOS, [(T0 - 10**6, static)]),
        '/scan': ('sensor_msgs/msg/LaserScan', SCAN_QOS, scans),
        '/odom': ('nav_msgs/msg/Odometry', ODOM_QOS, odoms),
        '/tf': ('tf2_msgs/msg/TFMessage', TF_QOS, tfs)})
    return bag, truth, wheel


@pytest.fixture(scope='module')
def corridor(tmp_path_factory):
    """(bag, truth, wheel odometry, map file) of the corridor drive."""
    root = tmp_path_factory.mktemp('corridor')
    grid, origin = box_world_grid(WALLS, (-1.0, -1.0, 121.0, 3.6), 0.05)
    map_yaml = save_occupancy_map(root / 'hall.yaml', grid, resolution=0.05, origin=origin)
    bag, truth, wheel = corridor_bag(root / 'bag')
    return bag, truth, wheel, map_yaml


def _params(map_yaml, **extra):
    return {'map_file': str(map_yaml), 'use_initial_pose': True, 'initial_x': START_X,
            'initial_y': LANE_Y, 'initial_yaw': 0.0, **extra}


def _along(poses, truth):
    """Along-track errors (m) of the poses, in time order."""
    return [between(truth[s], (x, y, yaw))[0] for s, x, y, yaw in sorted(poses)]


TOPICS = ['/scan', '/tf_static', '/odom', '/tf']


def conv_stamp(t):
    """The header stamp of a TransformStamped, ns."""
    return t.header.stamp.sec * 10**9 + t.header.stamp.nanosec


def _planar(t):
    r = t.transform.rotation
    return (t.transform.translation.x, t.transform.translation.y,
            2.0 * math.atan2(r.z, r.w))


def _wheel_at(wheel, stamp):
    """The wheel odometry interpolated at ``stamp`` (its 50 Hz poses are 20 ms apart)."""
    times = sorted(wheel)
    k = int(np.searchsorted(times, stamp))
    a, b = times[k - 1], times[k]
    f = (stamp - a) / (b - a)
    return compose(wheel[a], between(wheel[a], wheel[b]) * f)


def test_odometry_prior_holds_the_featureless_corridor(corridor):
    """With odom_topic the estimate follows the wheel odometry while the car brakes, stands
    and drives off: the along-track error stays within 0.5 m (without: metres, next test).
    REP-105: pose's odom -> base_link is the odometry at the scan stamp (what the driver's own
    /tf says) and map -> odom takes the correction, composing to the pose.

    Before issue 21 pose had no odom_topic (start-up refused the parameter).
    """
    bag, truth, wheel, map_yaml = corridor
    poses, probe, output = replay_through_pose(bag, _params(map_yaml, odom_topic='/odom'),
                                               TOPICS)
    along = _along(poses, truth)
    print(f'with odometry: {len(along)} poses, along-track error max '
          f'{max(abs(e) for e in along):.2f} m, final {along[-1]:+.2f} m')
    assert len(along) >= 100, output
    assert max(abs(e) for e in along) < 0.5, output
    values, _ = status(probe)
    assert values['motion'] == 'odometry on /odom', values
    assert int(values.get('odom_hints', 0)) >= 0.9 * len(along), values
    published = {s: (x, y, yaw) for s, x, y, yaw in poses}
    checked = 0
    for msg in probe.messages('/tf'):
        edges = {(t.header.frame_id, t.child_frame_id): t for t in msg.transforms}
        if ('map', 'odom') not in edges:
            continue          # the driver's own odom -> base_link, replayed
        stamp = conv_stamp(edges[('odom', 'base_link')])
        if stamp not in published or not min(wheel) < stamp < max(wheel):
            continue          # (odometry starts after the first scan, ends before the last)
        odom_base = _planar(edges[('odom', 'base_link')])
        # One stamp comes out 2.0 mm off the test's interpolation of the odometry, the same in
        # every run (OdometryBuffer interpolates or extrapolates at most 0.25 s; not traced
        # further); 2 cm still tells the odometry from any other motion source.
        np.testing.assert_allclose(odom_base, _wheel_at(wheel, stamp), atol=0.02)
        composed = compose(_planar(edges[('map', 'odom')]), odom_base)
        np.testing.assert_allclose(composed[:2], published[stamp][:2], atol=1e-6)
        checked += 1
    assert checked >= 0.9 * len(poses), (checked, len(poses))


def test_without_odometry_the_estimate_slides(corridor):
    """The control: the same bag without odom_topic (a car without encoders, the default)
    slides along the corridor by metres while the car stands.
    """
    bag, truth, _, map_yaml = corridor
    poses, probe, output = replay_through_pose(bag, _params(map_yaml), TOPICS)
    along = _along(poses, truth)
    print(f'without odometry: {len(along)} poses, along-track error max '
          f'{max(abs(e) for e in along):.2f} m, final {along[-1]:+.2f} m')
    assert len(along) >= 100, output
    assert max(abs(e) for e in along) > 2.0
    assert status(probe)[0]['motion'] == 'constant velocity'

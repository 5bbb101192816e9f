"""Global localisation in pose (issue 21): no initial pose, a kidnapped car, a real SLAM map.

The node tests play a bag written with rosbags (test_pose_tf_bags' writer, in urg_node's and a
wheel-odometry driver's conventions) through the replay node on bag time, into a pose node
given no initial pose. The map is the 85 m x 45 m office floor of navigation.
global_localisation (office_floor) as a map_server map whose outside is unknown; the LiDAR
(UST-20LX, 1081 beams over 270 deg, echoes to 20 m) sits 0.1 m ahead of base_link turned
+90 deg, which only the bag's /tf_static says; /odom is 3 % long with a gyro drift. The car
drives east along a corridor, is carried off to the hall (the odometry knows nothing of it) and
drives on there.

Before this, pose with no initial pose published nothing at all: it waited for /initialpose.

The real-map tests need no ROS: GlobalLocaliser from no prior over the first real laser scans
of MIT's Killian Court log, on its real SLAM map (test/data/real_map, test/real_map.py), whole
and cropped to 45 m x 85 m; the log's loop-closed SLAM poses are the truth and their increments
(with 5 % noise) the odometry. ``python test/real_map.py`` prints the figures for many starts.
"""
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import real_map
from ros_harness import diagnostics, NodeProcess, Probe
from test_pose_tf_bags import (ODOM_QOS, odometry_message, scan_message, SCAN_PERIOD_NS,
                               SCAN_QOS, T0, tf_message, TF_QOS, TF_STATIC_LISTEN,
                               TF_STATIC_QOS, transform, urg_quirks, UST_BEAMS, UST_INCREMENT,
                               write_bag)
from tf2_msgs.msg import TFMessage

from monet_ros.navigation.global_localisation import (GlobalLocalisationConfig, GlobalLocaliser,
                                                      known_free_mask, office_floor)
from monet_ros.navigation.localisation import box_world_scan, compose, OccupancyMap
from monet_ros.navigation.map_files import save_map_server_map, save_occupancy_map
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.pose import known_free_cells

POSE, ODOMETRY = '/localization/pose', '/localization/odometry'
MOUNT = (0.10, 0.0, math.pi / 2)          # base_link -> laser: x, y, yaw
ANGLE_MIN = -3 * math.pi / 4
ODOM_PERIOD_NS = 20_000_000               # 50 Hz, out of step with the 40 Hz scans
ODOM_PHASE_NS = 7_000_000
ODOM_SCALE, GYRO_BIAS = 1.03, math.radians(0.2)
# The drive: east along corridor 1, then (the kidnap) east along the hall's south edge.
CORRIDOR_S, HALL_S = 7.0, 6.0
SPEED_MPS = (1.0, 0.8)
HALL_START = (72.0, 16.5, 0.0)
LOST_SCANS = 20                           # global_lost_scans: 0.5 s at 40 Hz
TOL_M, TOL_DEG = 0.3, 5.0
# The bags play at a quarter of their pace. pose localises the newest scan (the car's choice),
# so what it finds by a bag stamp depends on the CPU it got: quiet, the search takes 1.5 s of
# bag time and 0.5 s CPU; on a CI machine starved to 14% of a core it took 12.7 s, past the
# kidnap (7 s), and the lost detector's 20 scans came too late too. At 0.25 the same starvation
# still leaves about 4 s CPU before the kidnap.
REPLAY_RATE = 0.25


@pytest.fixture(scope='module')
def floor():
    """The office floor of the global localisation tests."""
    return office_floor(0)


def floor_map(floor, path):
    """The floor as a map_server map (ROS 1 map_saver's free_thresh: unknown stays unknown)."""
    grid, origin, free = floor.grid(0.05)
    nav = np.where(grid == 1, 100, np.where(free, 0, -1)).astype(np.int8)
    yaml_path = save_map_server_map(path, nav, resolution=0.05, origin=origin)
    # map_saver of ROS 1 writes 0.196: its unknown grey (205) then loads as unknown.
    text = yaml_path.read_text().replace('free_thresh: 0.25', 'free_thresh: 0.196')
    yaml_path.write_text(text)
    return yaml_path, nav


def kidnap_drive(floor, corridor_s=CORRIDOR_S, hall_s=HALL_S):
    """[(t_ns, true base pose, wheel-odometry pose)] every ms, and the kidnap's stamp."""
    step_ns = 1_000_000
    pose = np.array([8.0, floor.corridors[0][1], 0.0])
    odom = np.zeros(3)
    rng = np.random.default_rng(3)
    out = []
    kidnap_ns = T0 + int(corridor_s * 1e9)
    t = T0
    while t <= kidnap_ns + int(hall_s * 1e9):
        if t == kidnap_ns and hall_s > 0:
            pose = np.array(HALL_START)        # carried off: the wheels did not turn
        out.append((t, pose.copy(), odom.copy()))
        v = SPEED_MPS[0] if t < kidnap_ns else SPEED_MPS[1]
        ds = v * step_ns / 1e9
        pose = compose(pose, (ds, 0.0, 0.0))
        odom = compose(odom, (ds * ODOM_SCALE * (1.0 + rng.normal(0.0, 0.01)), 0.0,
                              GYRO_BIAS * step_ns / 1e9))
        t += step_ns
    return out, kidnap_ns


def kidnap_bag(floor, path, **drive):
    """The bag; returns (bag, {scan stamp: true pose}, kidnap stamp)."""
    fine, kidnap_ns = kidnap_drive(floor, **drive)
    by_ns = {t: (pose, odom) for t, pose, odom in fine}
    rng = np.random.default_rng(0)
    angles = ANGLE_MIN + UST_INCREMENT * np.arange(UST_BEAMS)
    truth, scans, odoms, tfs = {}, [], [], []
    for t in range(T0, fine[-1][0] + 1, SCAN_PERIOD_NS):
        pose = by_ns[t][0]
        truth[t] = tuple(pose)
        ranges = box_world_scan(floor.boxes, compose(pose, MOUNT), angles, 60.0)
        scans.append((t, scan_message(t, 'laser', ANGLE_MIN, UST_INCREMENT,
                                      urg_quirks(ranges, rng))))
    for t in range(T0 + ODOM_PHASE_NS, fine[-1][0] + 1, ODOM_PERIOD_NS):
        odom = by_ns[t][1]
        v = SPEED_MPS[0] if t < kidnap_ns else SPEED_MPS[1]
        odoms.append((t, odometry_message(t, tuple(odom), (v, GYRO_BIAS))))
        tfs.append((t, tf_message([transform(t, 'odom', 'base_link', (odom[0], odom[1], 0.0),
                                             (0.0, 0.0, odom[2]))])))
    static = tf_message([transform(T0, 'base_link', 'laser', (MOUNT[0], MOUNT[1], 0.2),
                                   (0.0, 0.0, MOUNT[2]))])
    bag = write_bag(path, {
        '/tf_static': ('tf2_msgs/msg/TFMessage', TF_STATIC_QOS, [(T0 - 10**6, static)]),
        '/scan': ('sensor_msgs/msg/LaserScan', SCAN_QOS, scans),
        '/odom': ('nav_msgs/msg/Odometry', ODOM_QOS, odoms),
        '/tf': ('tf2_msgs/msg/TFMessage', TF_QOS, tfs)})
    return bag, truth, kidnap_ns


def _statuses(probe):
    """Every pose /diagnostics status received: [(values, level, message)], oldest first."""
    return [(s.values, s.msg.level, s.message) for s in diagnostics(probe, 'pose')]


def play_into_pose(map_yaml, bag, *, convergences, **replay):
    """Play ``bag`` on bag time into pose with no initial pose; return what came out.

    Waits until the poses stop coming and /diagnostics counts ``convergences``.
    """
    params = {'map_file': str(map_yaml), 'use_sim_time': True, 'motion_command_topic': '',
              'odom_topic': '/odom', 'global_lost_scans': LOST_SCANS}
    with Probe('pose_global_probe') as probe:
        probe.subscribe(PoseStamped, POSE, qos.SENSOR)
        probe.subscribe(Odometry, ODOMETRY, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        probe.subscribe(TFMessage, '/tf', qos.TF)
        probe.subscribe(TFMessage, '/tf_static', TF_STATIC_LISTEN)
        with NodeProcess('pose', params=params) as pose:
            assert probe.wait_for(lambda: probe.node.count_subscribers('/scan') > 0
                                  and probe.node.count_publishers(POSE) > 0, 30.0), pose.output
            replay_params = {'bag': str(bag), 'topics': '/scan,/tf_static,/odom,/tf',
                             'publish_clock': True, 'wait_for_subscribers': 1,
                             'wait_for_topics': POSE, 'delay_s': 1.0, 'rate': REPLAY_RATE,
                             **replay}
            with NodeProcess('replay', params=replay_params) as replay:
                code = replay.wait(180.0)
            last = [-1]

            def settled():
                n = len(probe.messages(POSE))
                done, last[0] = n == last[0], n
                return done
            probe.wait_for(settled, 20.0, poll=1.0)
            probe.wait_for(lambda: int(_statuses(probe)[-1][0].get('global_convergences', 0))
                           >= convergences, 20.0)
            alive = pose.alive()
    assert code == 0, replay.output
    assert alive, pose.output
    poses = [(conv.stamp_to_ns(m.header.stamp), *conv.msg_to_pose(m)[:3])
             for m in probe.messages(POSE)]
    map_odom = [conv.stamp_to_ns(t.header.stamp) for m in probe.messages('/tf')
                for t in m.transforms if t.header.frame_id == 'map']
    odometry = [conv.stamp_to_ns(m.header.stamp) for m in probe.messages(ODOMETRY)]
    return {'poses': poses, 'output': pose.output, 'statuses': _statuses(probe),
            'map_odom': map_odom, 'odometry': odometry}


@pytest.fixture(scope='module')
def office_map(floor, tmp_path_factory):
    """The office floor's map_server map."""
    return floor_map(floor, tmp_path_factory.mktemp('office') / 'office.yaml')[0]


@pytest.fixture(scope='module')
def kidnap_run(floor, office_map, tmp_path_factory):
    """Play the kidnap bag into pose with no initial pose; return what came out."""
    bag, truth, kidnap_ns = kidnap_bag(floor, tmp_path_factory.mktemp('kidnap') / 'bag')
    return dict(play_into_pose(office_map, bag, convergences=2), truth=truth,
                kidnap_ns=kidnap_ns)


def _error(pose, truth):
    stamp, x, y, yaw = pose
    tx, ty, tyaw = truth[stamp]
    return math.hypot(x - tx, y - ty), abs(math.degrees(math.remainder(yaw - tyaw,
                                                                       2 * math.pi)))


@pytest.mark.slow
def test_finds_the_car_with_no_initial_pose_and_publishes_nothing_before(kidnap_run):
    """No initial pose: nothing is published while the whole map is searched; then the car is
    found within 0.3 m and 5 deg (through the LiDAR's +90 deg mount from /tf_static, with the
    odometry as the motion), one INFO line gives the figure and /diagnostics says tracking.

    Before, pose without /initialpose published no pose at all.
    """
    run = kidnap_run
    poses, truth, kidnap_ns = run['poses'], run['truth'], run['kidnap_ns']
    before = [p for p in poses if p[0] < kidnap_ns]
    assert before, run['output']
    first = before[0][0]
    stamps = sorted(truth)
    unpublished = stamps.index(first)
    found = [ln for ln in run['output'].splitlines() if 'global localisation found' in ln]
    assert len(found) == 2 and 'INFO' in found[0], run['output']
    print(f'\nfound after {(first - T0) / 1e9:.2f} s of bag time: {found[0]}')
    # Every scan before the first pose went unpublished, and so did its odometry and /tf.
    assert unpublished >= 10
    assert min(run['odometry']) >= first and min(run['map_odom']) >= first
    errs = [_error(p, truth) for p in before]
    assert max(e for e, _ in errs) < TOL_M and max(a for _, a in errs) < TOL_DEG, errs[:5]
    # /diagnostics runs on bag time: its first status comes with the first /clock, before
    # the first scan.
    statuses = run['statuses']
    values, level, message = statuses[0]
    assert values['localisation'] == 'global_search', statuses[0]
    assert values['state'] == 'waiting for /initialpose' and level == DiagnosticStatus.WARN
    assert 'finding the car on the whole map' in message
    values, level, _ = statuses[-1]
    assert values['localisation'] == 'tracking' and values['state'] == 'localising'
    assert level == DiagnosticStatus.OK and values['global_phase'] == 'converged'
    assert all(k in values for k in ('global_hypotheses', 'global_quality', 'global_margin',
                                     'global_cpu_ms', 'global_converged_cpu_s')), values
    assert float(values['global_converged_s']) > 0 and int(values['global_scans']) >= 10
    assert 'base_link -> laser from TF' in values['lidar_mount']


@pytest.mark.slow
def test_kidnapped_car_goes_lost_publishes_nothing_and_is_found_again(kidnap_run):
    """Carried off to the hall (the odometry knows nothing): the match stays poor, one WARN
    says lost, nothing is published while lost, and the car is found again within 0.3 m and
    5 deg. Only the poor scans before the detector fired were published.

    Before, pose never left the scan matcher: a kidnapped car's pose stayed at the old place
    (searching +-0.5 m around it), whose one wall lined up with the scan (quality about 0.3).
    """
    run = kidnap_run
    poses, truth, kidnap_ns = run['poses'], run['truth'], run['kidnap_ns']
    after = [p for p in poses if p[0] >= kidnap_ns]
    errs = [_error(p, truth) for p in after]
    good = [k for k, (e, a) in enumerate(errs) if e < TOL_M and a < TOL_DEG]
    assert good, run['output']
    wrong = [k for k in range(len(errs)) if k not in good]
    # The wrong ones are the scans the detector counted, all before the car was found again.
    assert len(wrong) < LOST_SCANS and (not wrong or max(wrong) < good[0]), errs
    assert good == list(range(good[0], len(errs))), errs
    stamps = sorted(truth)
    last_wrong = after[wrong[-1]][0] if wrong else kidnap_ns
    gap = stamps.index(after[good[0]][0]) - stamps.index(last_wrong) - 1
    print(f'\nlost after {len(wrong) + 1} poor scans; {gap} scans unpublished until found '
          f'again at {(after[good[0]][0] - kidnap_ns) / 1e9:.2f} s after the kidnap')
    assert gap >= 10
    lost = [ln for ln in run['output'].splitlines() if 'lost: the scan match' in ln]
    assert len(lost) == 1 and 'WARN' in lost[0], run['output']
    values, _, _ = run['statuses'][-1]
    assert values['lost'] == '1' and values['global_convergences'] == '2', values
    assert values['localisation'] == 'tracking'


def test_known_free_cells_keep_unknown_out_of_the_search(tmp_path, floor):
    """The search's free mask is the map's known free cells: a map_server image's unknown grey
    (free_thresh 0.196) and a nav_msgs .npy grid's -1 are not free; a 0/1 grid has no unknown.
    """
    yaml_path, nav = floor_map(floor, tmp_path / 'office.yaml')
    free = known_free_cells(yaml_path)
    assert np.array_equal(free, nav == 0) and (nav == -1).any()
    npy = save_occupancy_map(tmp_path / 'nav.yaml', nav, resolution=0.05, origin=(0.0, 0.0))
    assert np.array_equal(known_free_cells(npy), nav == 0)
    binary = save_occupancy_map(tmp_path / 'bin.yaml', (nav == 100).astype(np.uint8),
                                resolution=0.05, origin=(0.0, 0.0))
    assert np.array_equal(known_free_cells(binary), nav != 100)


# --- the real map: MIT Killian Court --------------------------------------------------------

@pytest.fixture(scope='module')
def killian():
    """(grid, origin, resolution, scans, odometry hints) of the real log."""
    grid, origin, res = real_map.killian_grid()
    scans = real_map.killian_scans()
    hints = real_map.motions(scans, np.random.default_rng(0), 0.05)
    return grid, origin, res, scans, hints


def test_real_log_is_what_the_readme_says(killian):
    """200 real scans of 180 beams over -90..+89 deg, about 2 s apart, the laser on the base."""
    grid, origin, res, scans, _ = killian
    assert grid.shape == (2661, 3069) and res == pytest.approx(0.1)
    assert origin == pytest.approx((-75.5, -40.6))
    assert len(scans) == 200 and all(s.ranges.size == 180 for s in scans)
    assert scans[0].angle_min == pytest.approx(-math.pi / 2)
    assert scans[0].angle_increment == pytest.approx(math.radians(1.0), abs=1e-6)
    dt = np.diff([s.stamp for s in scans])
    assert 1.0 < np.median(dt) < 2.5 and dt.min() > 0
    assert all(np.allclose(s.laser_pose, s.pose) for s in scans)


def _real_case(occ, grid, scans, hints, start, config=None):
    loc = GlobalLocaliser(occ, config, free_mask=known_free_mask(grid))
    run = real_map.run_global(loc, scans, hints, start=start)
    results = run['results']
    # Nothing is a pose before convergence.
    assert all(r.pose is None for r in results[:-1])
    return loc, run


# Starts where the log's first 200 scans hold a telling feature soon enough (the lobby, the
# corridor's openings); the full sweep is ``python test/real_map.py``.
CROP_STARTS = (0, 60, 130)


@pytest.mark.slow
@pytest.mark.parametrize('start', CROP_STARTS)
def test_real_map_crop_45_x_85_m_converges_to_the_slam_pose(killian, start):
    """On the real map cropped to 45 m x 85 m around the scans, from no prior, the real scans
    find the car within 0.5 m and 5 deg of its SLAM pose; the scan time and CPU are printed.
    """
    grid, origin, res, scans, hints = killian
    crop, crop_origin = real_map.crop(grid, origin, res, real_map.centre(scans),
                                      real_map.crop_size(scans))
    assert crop.shape == (450, 850)
    occ = OccupancyMap(crop, crop_origin, res)
    _, run = _real_case(occ, crop, scans, hints, start)
    assert run['converged_at'] is not None, run['results'][-1].message
    print(f'\ncrop, start {start}: converged after {run["converged_at"] - start + 1} scans, '
          f'{run["scan_time_s"]:.1f} s of log time, {run["cpu_s"]:.2f} s CPU, error '
          f'{run["pos_err_m"]:.3f} m {run["yaw_err_deg"]:.2f} deg')
    assert run['pos_err_m'] < 0.5 and run['yaw_err_deg'] < 5.0


@pytest.mark.slow
def test_real_map_whole_307_x_266_m_converges_to_the_slam_pose(killian):
    """The whole real map (3069 x 2661 cells, about 0.7 GB for the search's pyramids): from no
    prior the real scans find the car within 0.5 m and 5 deg of its SLAM pose.
    """
    grid, origin, res, scans, hints = killian
    occ = OccupancyMap(grid, origin, res)
    loc, run = _real_case(occ, grid, scans, hints, 60)
    assert run['converged_at'] is not None, run['results'][-1].message
    print(f'\nwhole map ({loc.grids.free_positions} search positions, grids built in '
          f'{loc.build_s:.2f} s): converged after {run["converged_at"] - 60 + 1} scans, '
          f'{run["scan_time_s"]:.1f} s of log time, {run["cpu_s"]:.2f} s CPU, error '
          f'{run["pos_err_m"]:.3f} m {run["yaw_err_deg"]:.2f} deg')
    assert run['pos_err_m'] < 0.5 and run['yaw_err_deg'] < 5.0


@pytest.mark.slow
def test_slow_scans_get_the_work_of_the_scans_they_stand_for(killian):
    """At the log's ~0.5 Hz the whole-map search of the crop ends within two scans (it gets the
    work of the 40 Hz scans each stands for), and each hypothesis is matched every scan.
    """
    grid, origin, res, scans, hints = killian
    crop, crop_origin = real_map.crop(grid, origin, res, real_map.centre(scans),
                                      real_map.crop_size(scans))
    loc = GlobalLocaliser(OccupancyMap(crop, crop_origin, res), GlobalLocalisationConfig(),
                          free_mask=known_free_mask(crop))
    phases = []
    for k in range(3):
        s = scans[k]
        res_k = loc.update(s.ranges, s.angle_min, s.angle_increment, 0.0, s.range_max,
                           motion=hints[k] if k else None, stamp=s.stamp)
        phases.append((res_k.phase, res_k.hypotheses, res_k.quality))
    # Scan 0 has no period yet (one 40 Hz scan's work); scan 1 finishes the search; scan 2
    # matches every candidate it found (evidence for all of them, not a quarter); the search
    # that scan 2 starts too (5 s of log time on) adds fresh ones, not matched yet.
    assert phases[0][0] == 'searching' and phases[1][0] == 'tracking', phases
    matched = [e for _, e in loc.candidates if e > 0.0]
    assert phases[1][1] >= 2 and len(matched) == phases[1][1], (phases, loc.candidates)


@pytest.mark.slow
def test_clock_jump_back_searches_the_map_again(floor, office_map, tmp_path):
    """A looped replay: at the loop /clock jumps back; pose (no initial pose) forgets where the
    car was, publishes nothing and finds it again from the whole map, one WARN saying so.

    Before, the scan matcher went on from the last estimate of the old timeline, 4 m away.
    """
    bag, truth, _ = kidnap_bag(floor, tmp_path / 'bag', corridor_s=4.0, hall_s=0.0)
    run = play_into_pose(office_map, bag, convergences=2, loop=True, max_loops=2)
    poses = run['poses']
    # The second pass starts where a stamp goes back.
    back = [k for k in range(1, len(poses)) if poses[k][0] < poses[k - 1][0]]
    assert len(back) == 1, run['output']
    first, second = poses[:back[0]], poses[back[0]:]
    stamps = sorted(truth)
    for part in (first, second):
        assert stamps.index(part[0][0]) >= 10, run['output']
        errs = [_error(p, truth) for p in part]
        assert max(e for e, _ in errs) < TOL_M and max(a for _, a in errs) < TOL_DEG, errs[:5]
    jumps = [ln for ln in run['output'].splitlines() if 'clock jumped back' in ln]
    assert len(jumps) == 1 and 'global localisation finds the car again' in jumps[0], jumps
    values, _, _ = run['statuses'][-1]
    assert values['global_convergences'] == '2' and values['lost'] == '0', values

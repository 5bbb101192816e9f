"""Global localisation with no prior: a 45 m x 85 m office floor, symmetric toy maps, a kidnap.

Scans are exact ray casts on the floors' wall boxes (1081 beams over 270 deg or 1440 over
360 deg, 20 m range) with noise, inf, 0 and NaN beams and short returns, from a car driving at
40 Hz; the maps are the 0.05 m rasters of the same boxes. Timings are printed (run pytest with
-s), never asserted: the figures belong to ``benchmark()`` in the module.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from monet_ros.navigation.global_localisation import (BENCHMARK_CASES, corrupt_scan, drive,
                                                      GlobalLocalisationConfig, GlobalLocaliser,
                                                      known_free_mask, LostDetector,
                                                      office_floor, UST20LX_ANGLES)
from monet_ros.navigation.localisation import (between, box_world_grid, box_world_scan, compose,
                                               LocalisationConfig, OccupancyMap, ScanLocaliser)

RATE_HZ = 40.0
MAX_SCANS = 400          # 10 s of scans at 40 Hz: the convergence limit
SCAN_360 = np.deg2rad(180.0) - np.arange(1440) * np.deg2rad(0.25)   # negative increment


@pytest.fixture(scope='module')
def floor():
    return office_floor(0)


@pytest.fixture(scope='module')
def office(floor):
    grid, origin, free = floor.grid(0.05)
    occ = OccupancyMap(grid, origin, 0.05)
    return occ, GlobalLocaliser(occ, free_mask=free)


def report(name, run):
    cpu = np.array([r.cpu_s for r in run['results']]) * 1e3
    at = run['converged_at']
    conv = 'not converged' if at is None else (
        f'converged after {at / RATE_HZ:.2f} s of scans, error {run["pos_err_m"]:.3f} m '
        f'{run["yaw_err_deg"]:.2f} deg')
    print(f'\n{name}: {conv}; CPU per scan mean {cpu.mean():.1f} ms, max {cpu.max():.1f} ms, '
          f'total {cpu.sum() / 1e3:.2f} s over {cpu.size} scans')


@pytest.mark.slow
def test_config_and_inputs_are_checked(office):
    """Bad settings, a non-map, a mismatched free mask and bad motion are refused in one line."""
    occ, _ = office
    for bad in ({'global_search_resolution_m': 0.0}, {'global_search_keep_ratio': 1.5},
                {'global_max_hypotheses': 0}, {'global_search_levels': 13},
                {'global_clearance_m': -0.1}):
        with pytest.raises(ValueError, match='localisation.global_'):
            GlobalLocalisationConfig(**bad)
    with pytest.raises(TypeError):
        GlobalLocaliser(np.zeros((10, 10)))
    with pytest.raises(ValueError, match='free_mask shape'):
        GlobalLocaliser(occ, free_mask=np.ones((3, 3), dtype=bool))
    grid = np.ones((20, 20), dtype=np.uint8)
    with pytest.raises(ValueError, match='no free cell'):
        GlobalLocaliser(OccupancyMap(grid, (0.0, 0.0), 0.05))
    loc = GlobalLocaliser(occ, free_mask=None)
    ranges = np.full(1081, 5.0)
    with pytest.raises(ValueError, match='motion must be finite'):
        loc.update(ranges, UST20LX_ANGLES[0], UST20LX_ANGLES[1] - UST20LX_ANGLES[0],
                   motion=(0.0, np.nan, 0.0))


def test_office_floor_is_large_varied_and_locally_repetitive(floor):
    """The test floor is 85 m x 45 m with cluttered rooms and a run of identical empty ones."""
    assert floor.bounds == (0.0, 0.0, 85.0, 45.0)
    rooms = np.array(floor.rooms)
    assert len(rooms) > 40 and rooms[:, 4].mean() > 0.5
    empty4 = [r for r in floor.rooms if not r[4] and abs(r[2] - r[0] - 4.0) < 1e-6]
    assert len(empty4) >= 5


def test_known_free_mask_reads_each_grid_convention():
    """nav_msgs free is 0..49 (not unknown, not wall); 0/1 and bool grids free where 0."""
    nav = np.array([[-1, 0, 10], [49, 50, 100]], dtype=np.int8)
    assert known_free_mask(nav).tolist() == [[False, True, True], [True, False, False]]
    assert known_free_mask(np.array([[0, 1]], dtype=np.uint8)).tolist() == [[True, False]]
    assert known_free_mask(np.array([[False, True]])).tolist() == [[True, False]]


def test_no_beam_scan_gives_no_pose(office):
    """A blinded scan (NaN, inf, 0) is no evidence: not converged, no pose, no exception."""
    _, loc = office
    loc.reset()
    ranges = np.tile([np.nan, np.inf, 0.0], 361)[:1081]
    res = loc.update(ranges, UST20LX_ANGLES[0], UST20LX_ANGLES[1] - UST20LX_ANGLES[0], 0.02, 20.0)
    assert not res.converged and res.pose is None and 'too few' in res.message


def test_search_work_per_scan_is_bounded(office, floor):
    """Each scan scores at most global_search_work_per_scan lookups (plus one batch)."""
    occ, _ = office
    cfg = GlobalLocalisationConfig(global_search_work_per_scan=200000, global_search_batch=512)
    loc = GlobalLocaliser(occ, cfg, free_mask=floor.grid(0.05)[2])
    rng = np.random.default_rng(3)
    pose = (5.0, floor.corridors[0][1], 0.0)
    ranges = corrupt_scan(rng, box_world_scan(floor.boxes, pose, UST20LX_ANGLES, 20.0))
    scored = []
    for _ in range(30):
        res = loc.update(ranges, UST20LX_ANGLES[0], UST20LX_ANGLES[1] - UST20LX_ANGLES[0], 0.02,
                         20.0)
        if res.phase != 'searching':
            break
        scored.append(res.searched_poses)
    steps = np.diff([0] + scored)
    lookups = steps * cfg.global_search_beams
    limit = cfg.global_search_work_per_scan + 4 * cfg.global_search_batch * cfg.global_search_beams
    assert len(steps) == 30 and lookups.max() <= limit and lookups.min() > 0


# Five of the benchmark's starts: both corridors both ways, the hall turning on the spot (with
# 360 deg scans of negative increment) and the hall's edge.
CONVERGE_CASES = [BENCHMARK_CASES[i] for i in (0, 1, 2, 3, 4)]


@pytest.mark.slow
@pytest.mark.parametrize('case', CONVERGE_CASES, ids=[c[0] for c in CONVERGE_CASES])
def test_converges_from_no_prior_within_10_s(office, floor, case):
    """From no prior the car is found within 0.3 m and 5 deg in 10 s of 40 Hz scans.

    Nothing is reported as a pose before convergence.
    """
    _, loc = office
    name, start, speed, yaw_rate, hint = case
    loc.reset()
    angles = SCAN_360 if 'turning' in name else UST20LX_ANGLES
    run = drive(loc, floor, start(floor), speed, yaw_rate, rng=np.random.default_rng(11),
                max_scans=MAX_SCANS, angles=angles, motion_hint=hint)
    report(name, run)
    assert run['converged_at'] is not None, run['results'][-1].message
    assert run['pos_err_m'] < 0.3 and run['yaw_err_deg'] < 5.0
    assert all(r.pose is None for r in run['results'][:-1])
    final = run['results'][-1]
    assert final.phase == 'converged' and final.margin >= loc.config.global_converge_margin


@pytest.mark.slow
def test_lidar_mount_of_the_scan_matcher_applies(office, floor):
    """A LiDAR turned +90 deg on the base, known to the node's ScanLocaliser: the base is found."""
    occ, _ = office
    mounted = ScanLocaliser(occ, config=LocalisationConfig(lidar_yaw_rad=math.pi / 2))
    loc = GlobalLocaliser(occ, free_mask=floor.grid(0.05)[2], matcher=mounted)
    assert loc.localisation_config.lidar_yaw_rad == pytest.approx(math.pi / 2)
    run = drive(loc, floor, (5.0, floor.corridors[0][1], 0.0), 1.0, 0.0,
                rng=np.random.default_rng(13), max_scans=MAX_SCANS, lidar_yaw=math.pi / 2)
    report('LiDAR at +90 deg', run)
    assert run['converged_at'] is not None
    assert run['pos_err_m'] < 0.3 and run['yaw_err_deg'] < 5.0
    with pytest.raises(ValueError, match='same OccupancyMap'):
        GlobalLocaliser(occ, matcher=ScanLocaliser(OccupancyMap(np.eye(8, dtype=np.uint8),
                                                                (0.0, 0.0), 0.05)))


def _box_floor(boxes):
    xs = [b[0] for b in boxes] + [b[2] for b in boxes]
    ys = [b[1] for b in boxes] + [b[3] for b in boxes]
    return SimpleNamespace(boxes=boxes, bounds=(min(xs) - 0.5, min(ys) - 0.5, max(xs) + 0.5,
                                                max(ys) + 0.5))


def _never_converges(boxes, start, speed, yaw_rate, name):
    floor = _box_floor(boxes)
    grid, origin = box_world_grid(boxes, floor.bounds, 0.05)
    loc = GlobalLocaliser(OccupancyMap(grid, origin, 0.05))
    run = drive(loc, floor, start, speed, yaw_rate, rng=np.random.default_rng(5),
                max_scans=MAX_SCANS)
    report(name, run)
    run['localiser'] = loc
    assert run['converged_at'] is None
    assert all(r.pose is None for r in run['results'])
    final = run['results'][-1]
    assert final.phase == 'tracking' and final.hypotheses >= 2, final.message
    return run


@pytest.mark.slow
def test_symmetric_room_keeps_waiting():
    """An 8 m x 5 m empty room looks the same turned 180 deg: no pose, however it drives."""
    w = 0.2
    boxes = [(-w, -w, 8.0 + w, 0.0), (-w, 5.0, 8.0 + w, 5.0 + w), (-w, 0.0, 0.0, 5.0),
             (8.0, 0.0, 8.0 + w, 5.0)]
    run = _never_converges(boxes, (5.5, 2.5, 0.0), 0.3, 0.3, 'symmetric room')
    final = run['results'][-1]
    assert final.margin < 0.1 and 'ambiguous' in final.message
    # The truth is among the candidates, and so is its twin turned about the room's centre.
    truth = run['truth'][-1]
    twin = np.array([8.0 - truth[0], 5.0 - truth[1], truth[2] + math.pi])
    for pose in (truth, twin):
        assert any(math.hypot(*between(pose, c)[:2]) < 0.3 and abs(between(pose, c)[2]) < 0.1
                   for c, _ in run['localiser'].candidates)


@pytest.mark.slow
def test_featureless_corridor_keeps_waiting():
    """Along a 100 m corridor whose ends are out of range nothing tells where the car is."""
    boxes = [(0.0, -0.2, 100.0, 0.0), (0.0, 2.4, 100.0, 2.6), (-0.2, -0.2, 0.0, 2.6),
             (100.0, -0.2, 100.2, 2.6)]
    _never_converges(boxes, (35.0, 1.2, 0.0), 1.0, 0.0, 'featureless corridor')


@pytest.mark.slow
def test_kidnapped_car_is_found_again(office, floor):
    """Converge, track with the scan matcher, teleport the car: lost is told, then found again.

    The node's loop: global localisation until converged, ScanLocaliser from its pose, a
    LostDetector on the match quality, and GlobalLocaliser.reset when it fires.
    """
    occ, loc = office
    rng = np.random.default_rng(21)
    loc.reset()
    run = drive(loc, floor, (10.0, floor.corridors[0][1], 0.0), 1.0, 0.0, rng=rng,
                max_scans=MAX_SCANS)
    assert run['converged_at'] is not None
    tracker = ScanLocaliser(occ, config=loc.localisation_config)
    tracker.set_pose(run['results'][-1].pose)
    lost = LostDetector.from_config(loc.config)
    assert (lost.threshold, lost.scans) == (0.4, 40)
    inc = UST20LX_ANGLES[1] - UST20LX_ANGLES[0]
    pose = run['truth'][-1]
    step = np.array([1.0 / RATE_HZ, 0.0, 0.0])
    # Tracking: stays found.
    for _ in range(40):
        pose = compose(pose, step)
        ranges = corrupt_scan(rng, box_world_scan(floor.boxes, pose, UST20LX_ANGLES, 20.0))
        res = tracker.update(ranges, UST20LX_ANGLES[0], inc, range_min=0.02, range_max=20.0,
                             motion=step)
        assert not lost.update(res.quality)
    assert math.hypot(*between(pose, res.pose)[:2]) < 0.2
    # Kidnapped into the hall, turned around; the odometry knows nothing of it.
    pose = np.array([78.0, 20.0, 2.5])
    for k in range(200):
        ranges = corrupt_scan(rng, box_world_scan(floor.boxes, pose, UST20LX_ANGLES, 20.0))
        res = tracker.update(ranges, UST20LX_ANGLES[0], inc, range_min=0.02, range_max=20.0,
                             motion=np.zeros(3))
        if lost.update(res.quality):
            break
    print(f'\nkidnap noticed after {k + 1} scans')
    assert lost.run >= 40 and k < 120
    loc.reset()
    again = drive(loc, floor, pose, 0.5, 0.1, rng=rng, max_scans=MAX_SCANS)
    report('after the kidnap', again)
    assert again['converged_at'] is not None
    assert again['pos_err_m'] < 0.3 and again['yaw_err_deg'] < 5.0


def test_lost_detector_counts_poor_scans_in_a_row():
    """Poor scans in a row, not in total, declare the car lost; NaN counts as poor."""
    det = LostDetector(threshold=0.3, scans=3)
    assert [det.update(q) for q in (0.1, 0.2, 0.9, 0.1, float('nan'))] == [False] * 5
    assert det.update(0.0)
    det.reset()
    assert not det.update(0.0)
    with pytest.raises(ValueError):
        LostDetector(threshold=2.0)

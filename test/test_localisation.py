"""LiDAR localisation on synthetic scans: an L-shaped corridor of wall boxes, exact ray casts."""
import itertools
import math
import pathlib

import numpy as np
import pytest

from monet_ros import configio
from monet_ros.navigation.localisation import (benchmark, between, box_world_grid, box_world_scan,
                                               CommandMotion, CommandMotionConfig, compose,
                                               l_corridor_path, l_corridor_world,
                                               LocalisationConfig, OccupancyMap, ScanLocaliser,
                                               wrap_angle)

ROOT = pathlib.Path(__file__).resolve().parents[1]
ANGLES = np.deg2rad(-135.0) + np.arange(1081) * np.deg2rad(0.25)  # Hokuyo UST-20LX layout
RANGE_MAX = 10.0


@pytest.fixture(scope='module')
def world():
    boxes, bounds = l_corridor_world()
    grid, origin = box_world_grid(boxes, bounds, 0.05)
    return boxes, OccupancyMap(grid, origin, 0.05)


def scan(boxes, pose, rng=None, noise=0.01):
    ranges = box_world_scan(boxes, pose, ANGLES, RANGE_MAX)
    if rng is not None:
        ranges = ranges + rng.normal(0.0, noise, ranges.shape)
    return ranges


def update(loc, ranges, **kw):
    return loc.update(ranges, ANGLES[0], ANGLES[1] - ANGLES[0], range_min=0.02,
                      range_max=RANGE_MAX, **kw)


def errors(pose, truth):
    """(along-track, cross-track, yaw) errors in the true pose's frame, metres and degrees."""
    d = between(truth, pose)
    return d[0], d[1], math.degrees(d[2])


def _every_box_scan(boxes, pose, angles, range_max):
    """The slab method against every box for every beam (what box_world_scan culls)."""
    b = np.asarray(boxes, dtype=np.float64)
    ang = np.asarray(angles, dtype=np.float64) + pose[2]
    dx, dy = np.cos(ang)[:, None], np.sin(ang)[:, None]
    with np.errstate(divide='ignore', invalid='ignore'):
        tx0, tx1 = (b[None, :, 0] - pose[0]) / dx, (b[None, :, 2] - pose[0]) / dx
        ty0, ty1 = (b[None, :, 1] - pose[1]) / dy, (b[None, :, 3] - pose[1]) / dy
    t_near = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
    t_far = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
    hit = (t_near <= t_far) & (t_far > 0) & np.isfinite(t_near)
    t = np.where(hit, np.maximum(t_near, 0.0), np.inf).min(axis=1)
    return np.where(t <= range_max, t, np.inf)


def test_box_world_scan_culls_no_box_a_beam_can_meet():
    """Beams tested only against the boxes they point between: the same ranges, bit for bit.

    Random poses (inside boxes too) on the office floor's 292 boxes and on the L corridor,
    the UST-20LX's beams, a 360-degree scan running backwards and beams on the +-pi seam.
    """
    from monet_ros.navigation.global_localisation import office_floor
    rng = np.random.default_rng(0)
    seam = np.array([-math.pi, -math.pi / 2, 0.0, math.pi / 2, math.pi, 3.0])
    backwards = np.deg2rad(180.0) - np.arange(1440) * np.deg2rad(0.25)
    for boxes in (np.asarray(office_floor(0).boxes), np.asarray(l_corridor_world()[0])):
        lo, hi = boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)
        for _ in range(15):
            pose = np.array([*rng.uniform(lo, hi), rng.uniform(-4.0, 4.0)])
            for angles, range_max in ((ANGLES, 60.0), (backwards, 20.0), (seam, 30.0)):
                assert np.array_equal(box_world_scan(boxes, pose, angles, range_max),
                                      _every_box_scan(boxes, pose, angles, range_max))
    assert np.all(np.isinf(box_world_scan(np.zeros((0, 4)), np.zeros(3), ANGLES, 10.0)))


def test_signed_distance_field_known_answers():
    """A wall filling x >= 2.5 m: distance 1 m at x = 1.5, zero on the face, negative inside."""
    grid = np.zeros((40, 80), dtype=np.uint8)
    grid[:, 50:] = 1
    occ = OccupancyMap(grid, (0.0, 0.0), 0.05)
    d, gx, gy, inside = occ.sample(np.array([[1.5, 1.0], [2.5, 1.0], [2.6, 1.0], [0.77, 0.5]]))
    assert d == pytest.approx([1.0, 0.0, -0.1, 1.73], abs=1e-5)
    assert gx[:2] == pytest.approx([-1.0, -1.0]) and gy[:2] == pytest.approx([0.0, 0.0])
    assert inside.all()
    assert not occ.sample(np.array([[-0.5, 1.0], [1.0, 2.5]]))[3].any()


def test_signed_distance_field_is_exactly_euclidean_off_axis():
    """One wall cell: free cells at (3, 4) and (5, 12) cells from it are 5 and 13 cells away."""
    grid = np.zeros((30, 30), dtype=np.uint8)
    grid[10, 10] = 1
    sdf = OccupancyMap(grid, (0.0, 0.0), 0.1).signed_distance_field
    assert sdf[13, 14] == pytest.approx((5.0 - 0.5) * 0.1, abs=1e-6)
    assert sdf[15, 22] == pytest.approx((13.0 - 0.5) * 0.1, abs=1e-6)
    assert sdf[10, 10] == pytest.approx(-0.5 * 0.1, abs=1e-6)


def test_grid_conventions_and_bad_maps():
    """0/1, bool and nav_msgs 0..100/-1 grids mean the same walls; bad maps are refused."""
    ones = np.zeros((10, 12), dtype=np.uint8)
    ones[3, 4] = 1
    ros = np.where(ones == 1, 100, -1).astype(np.int8)
    for grid in (ones, ones.astype(bool), ros):
        assert np.array_equal(OccupancyMap(grid, (0, 0), 0.05).occupied, ones == 1)
    with pytest.raises(ValueError, match='0/1'):
        OccupancyMap(ones * 255, (0, 0), 0.05)
    with pytest.raises(ValueError, match='dtype'):
        OccupancyMap(ones.astype(float), (0, 0), 0.05)
    with pytest.raises(ValueError, match='no occupied'):
        OccupancyMap(np.zeros((5, 5), dtype=np.uint8), (0, 0), 0.05)
    with pytest.raises(ValueError, match='no free'):
        OccupancyMap(np.ones((5, 5), dtype=np.uint8), (0, 0), 0.05)
    with pytest.raises(ValueError, match='resolution'):
        OccupancyMap(ones, (0, 0), 0.0)
    with pytest.raises(ValueError, match='2D'):
        OccupancyMap(ones[0], (0, 0), 0.05)
    with pytest.raises(ValueError, match='origin'):
        OccupancyMap(ones, (0, 0, 0, 1), 0.05)


def test_box_world_scan_known_answers():
    """The ray caster the tests rely on: ranges to known walls of a 4 x 2 m room."""
    boxes = [(-1.0, -1.0, 5.0, 0.0), (-1.0, 2.0, 5.0, 3.0), (-1.0, -1.0, 0.0, 3.0),
             (4.0, -1.0, 5.0, 3.0)]
    pose = np.array([1.0, 0.5, 0.0])
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2, np.pi / 4])
    r = box_world_scan(boxes, pose, angles, 10.0)
    assert r == pytest.approx([3.0, 1.5, 1.0, 0.5, 1.5 * math.sqrt(2)])
    short = box_world_scan(boxes, pose, angles, 0.9)
    assert short[3] == pytest.approx(0.5) and np.isinf(short).sum() == 4


def test_pose_algebra_round_trip():
    """compose and between are inverse; angles wrap."""
    a = np.array([1.0, -2.0, 3.0])
    b = np.array([-0.5, 4.0, -2.9])
    assert compose(a, between(a, b)) == pytest.approx(b)
    assert float(wrap_angle(3 * np.pi)) == pytest.approx(-np.pi)


@pytest.mark.parametrize('truth', [(20.5, 1.2, 0.2), (1.5, 1.2, 0.0), (22.8, 6.0, 1.5)])
def test_converges_from_perturbed_pose(world, truth):
    """From (+-0.3 m, +-0.3 m, +-10 deg) off, one scan brings it within 0.1 m and 3 deg."""
    boxes, occ = world
    truth = np.array(truth)
    rng = np.random.default_rng(7)
    ranges = scan(boxes, truth, rng)
    worst = (0.0, 0.0)
    for sx, sy, sa in itertools.product((-1, 1), repeat=3):
        start = truth + [0.3 * sx, 0.3 * sy, math.radians(10.0) * sa]
        loc = ScanLocaliser(occ, initial_pose=start)
        res = update(loc, ranges)
        along, cross, yaw = errors(res.pose, truth)
        worst = max(worst[0], math.hypot(along, cross)), max(worst[1], abs(yaw))
        assert res.searched and res.quality > 0.9
    assert worst[0] < 0.1 and worst[1] < 3.0, worst


def sees_features(truth):
    """Whether the 10 m LiDAR at ``truth`` on the L's centre line sees more than two parallel
    walls (with a settling margin): the first 4 m, the last 6 m of the east leg, the turn, and
    the north leg outside 3.3 m < y < 6 m (its corner behind, its end wall beyond range).
    """
    x, y, yaw = truth
    if yaw == 0.0:
        return x < 4.0 or x > 16.0
    if yaw < np.pi / 2:
        return True
    return y < 3.3 or y > 6.0


def tracking_run(occ, boxes, *, step, hint_scale=None, use_velocity=True, max_x=None,
                 rng_seed=3):
    """Drive the L at ``step`` metres per 25 ms scan; return per-scan (truth, result)."""
    rng = np.random.default_rng(rng_seed)
    path = l_corridor_path(step)
    if max_x is not None:
        path = path[path[:, 0] < max_x]
    cfg = LocalisationConfig(use_constant_velocity=use_velocity)
    loc = ScanLocaliser(occ, config=cfg, initial_pose=path[0] + [0.1, -0.1, 0.05])
    out = []
    for k, truth in enumerate(path):
        motion = None
        if hint_scale is not None and k:
            # Odometry with a scale bias and a little noise per step.
            motion = between(path[k - 1], truth) * hint_scale + rng.normal(0, [2e-3, 2e-3, 1e-3])
        res = update(loc, scan(boxes, truth, rng), motion=motion, stamp=0.025 * k)
        out.append((truth, res))
    return out


@pytest.mark.slow
def test_tracks_the_l_corridor_with_a_biased_motion_hint(world):
    """With odometry 2 % long, it tracks the whole L. From x = 4.4 m to 14.9 m the 10 m LiDAR
    sees only the two parallel walls: there the pose follows the hint (flagged degenerate, with
    a large along-track covariance) and the hint's surplus accumulates; once the far wall is in
    range the error is pulled back.
    """
    boxes, occ = world
    run = tracking_run(occ, boxes, step=0.08, hint_scale=1.02)
    for truth, res in run[1:]:
        along, cross, yaw = errors(res.pose, truth)
        assert abs(cross) < 0.03 and abs(yaw) < 1.0, (truth, along, cross, yaw)
        assert abs(along) < 0.3, (truth, along)
    featureless = [(t, r) for t, r in run if 5.0 < t[0] < 14.0 and t[2] == 0.0]
    assert featureless and all(r.degenerate for _, r in featureless)
    cov_along = np.mean([r.covariance[0, 0] for _, r in featureless])
    cov_cross = np.mean([r.covariance[1, 1] for _, r in featureless])
    assert cov_along > 100 * cov_cross
    # 2 % of the 9 m between the first and last featureless scans, give or take.
    drift = (errors(featureless[-1][1].pose, featureless[-1][0])[0]
             - errors(featureless[0][1].pose, featureless[0][0])[0])
    assert 0.1 < drift < 0.3
    for truth, res in run:
        if sees_features(truth):
            assert math.hypot(*(res.pose[:2] - truth[:2])) < 0.05, truth


@pytest.mark.slow
def test_tracks_without_a_hint_by_constant_velocity(world):
    """No odometry: the constant-velocity extrapolation carries it down the 10 m featureless
    stretch (the velocity error on entry accumulates) and round the corner at 3.2 m/s.
    """
    boxes, occ = world
    run = tracking_run(occ, boxes, step=0.08)
    err = [math.hypot(*(r.pose[:2] - t[:2])) for t, r in run[1:]]
    yaw = [abs(math.degrees(float(wrap_angle(r.pose[2] - t[2])))) for t, r in run[1:]]
    assert max(err) < 0.3 and max(yaw) < 1.0
    # Where the scan sees features, the constant-velocity prior costs no accuracy.
    featured = [e for (t, _), e in zip(run[1:], err) if sees_features(t)]
    assert len(featured) > len(err) / 2 and max(featured) < 0.05


@pytest.mark.slow
def test_without_hint_or_velocity_the_corridor_is_ambiguous(world):
    """The negative control: no motion model at all, and along the featureless stretch the
    estimate lags behind the car while cross-track and heading stay right.
    """
    boxes, occ = world
    run = tracking_run(occ, boxes, step=0.08, use_velocity=False, max_x=11.0)
    lag = [errors(r.pose, t) for t, r in run if 6.0 < t[0] < 11.0]
    assert min(a for a, _, _ in lag) < -0.5
    assert max(abs(c) for _, c, _ in lag) < 0.03
    assert max(abs(y) for _, _, y in lag) < 1.0


def test_unmapped_obstacle_and_lidar_offset(world):
    """A person in the corridor (not in the map) and a LiDAR mounted 0.2 m ahead of the base."""
    boxes, occ = world
    truth = np.array([19.0, 1.0, 0.1])
    person = (20.0, 0.8, 20.4, 1.2)
    lidar = compose(truth, (0.2, 0.0, 0.0))
    ranges = box_world_scan(boxes + [person], lidar, ANGLES, RANGE_MAX)
    cfg = LocalisationConfig(lidar_x_m=0.2)
    loc = ScanLocaliser(occ, config=cfg, initial_pose=truth + [0.2, -0.2, 0.1])
    res = update(loc, ranges)
    assert math.hypot(*(res.pose[:2] - truth[:2])) < 0.02
    assert abs(math.degrees(res.pose[2] - truth[2])) < 0.5
    # The person's beams are not inliers, so quality drops below 1 but stays high.
    assert 0.8 < res.quality < 1.0


def test_command_motion_known_answers():
    """The commanded speed through the drive's lag, on the commanded steering's arc."""
    cm = CommandMotion(CommandMotionConfig(command_timeout_s=10.0))
    assert cm.advance(0.0) is None                     # the first call sets the time
    assert cm.advance(0.5) is None                     # no command yet: no hint
    cm.command(0.5, 0.0, 0.4)                          # 0.6 m/s from rest, tau 0.3 s
    dx, dy, dyaw = cm.advance(1.5)
    assert dx == pytest.approx(0.6 * (1.0 - 0.3 * (1.0 - math.exp(-1.0 / 0.3))))
    assert (dy, dyaw) == (pytest.approx(0.0), pytest.approx(0.0))
    assert cm.speed == pytest.approx(0.6 * (1.0 - math.exp(-1.0 / 0.3)))
    # Full left at speed: an arc of radius wheelbase / tan(20 deg), split across two calls.
    cm = CommandMotion(CommandMotionConfig(command_speed_time_constant_s=0.0,
                                           command_timeout_s=10.0))
    cm.advance(0.0)
    cm.command(0.0, 1.0, 1.0)
    radius = 0.255 / math.tan(math.radians(20.0))
    turn = 1.5 * 0.4 / radius
    first = cm.advance(0.2)
    total = compose(first, cm.advance(0.4))
    assert total == pytest.approx([radius * math.sin(turn), radius * (1 - math.cos(turn)), turn])


def test_command_motion_timeout_order_and_bad_input():
    """A stale command drives neutral, a late one drives from the last advance, time running
    backwards forgets everything, and bad values raise.
    """
    cm = CommandMotion(CommandMotionConfig(command_speed_time_constant_s=0.0))
    cm.advance(0.0)
    cm.command(0.0, 0.0, 1.0)
    assert cm.advance(1.0)[0] == pytest.approx(1.5 * 0.2)   # 0.2 s timeout, then neutral
    assert cm.speed == 0.0
    cm.command(0.5, 0.0, 0.2)             # arrived after the scan at 1.0 s: drives from 1.0 s
    assert cm.advance(1.1)[0] == pytest.approx(0.3 * 0.1)
    cm.command(1.1, 0.0, 0.4)
    cm.command(1.15, 0.0, 0.8)            # two commands between scans, both count
    assert cm.advance(1.2)[0] == pytest.approx(0.6 * 0.05 + 1.2 * 0.05)
    assert cm.advance(0.5) is None        # a clock reset (bag loop, sim restart)
    assert cm.advance(0.6) is None        # and the old commands are gone
    with pytest.raises(ValueError, match='finite'):
        cm.command(1.0, math.nan, 0.0)
    with pytest.raises(ValueError, match='finite'):
        cm.advance(math.inf)
    with pytest.raises(ValueError, match='command_wheelbase_m'):
        CommandMotionConfig(command_wheelbase_m=0.0)
    with pytest.raises(ValueError, match='command_max_steering_deg'):
        CommandMotionConfig(command_max_steering_deg=90.0)


@pytest.mark.slow
def test_command_hint_keeps_the_featureless_corridor_where_constant_velocity_drifts(world):
    """A car accelerating from rest along the L's featureless middle (a 4 m LiDAR sees only
    the parallel walls): the constant-velocity prediction never learns the acceleration and
    falls behind; dead reckoning from the commands keeps the along-track error small.
    """
    boxes, occ = world
    cfg = CommandMotionConfig()
    period, tau, target = 0.025, cfg.command_speed_time_constant_s, 1.0
    truth, speed = [np.array([6.0, 1.2, 0.0])], 0.0
    for _ in range(120):                                 # 3 s: ~2.1 m
        decay = math.exp(-period / tau)
        step = target * period + (speed - target) * tau * (1.0 - decay)
        speed = target + (speed - target) * decay
        truth.append(truth[-1] + [step, 0.0, 0.0])
    rng = np.random.default_rng(5)
    final = {}
    for hint in (False, True):
        loc = ScanLocaliser(occ, config=LocalisationConfig(search_on_init=False),
                            initial_pose=truth[0])
        cm = CommandMotion(cfg)
        for k, pose in enumerate(truth):
            ranges = box_world_scan(boxes, pose, ANGLES, 4.0) + rng.normal(0.0, 0.01, 1081)
            motion = cm.advance(k * period) if hint else None
            res = loc.update(ranges, ANGLES[0], ANGLES[1] - ANGLES[0], range_max=4.0,
                             motion=motion, stamp=k * period)
            cm.command(k * period, 0.0, target / cfg.command_max_speed_mps)
            assert res.degenerate
        final[hint] = errors(res.pose, truth[-1])
    assert final[False][0] < -1.0                        # constant velocity: left behind
    assert abs(final[True][0]) < 0.05 and abs(final[True][1]) < 0.03


def test_bad_input_and_empty_scans(world):
    """Malformed scans raise; an all-no-echo scan keeps the prediction with quality 0."""
    boxes, occ = world
    loc = ScanLocaliser(occ, config=LocalisationConfig(use_constant_velocity=False))
    with pytest.raises(RuntimeError, match='set_pose'):
        update(loc, np.ones(1081))
    with pytest.raises(ValueError, match='outside the map'):
        loc.set_pose((100.0, 0.0, 0.0))
    loc.set_pose((5.0, 1.2, 0.0))
    with pytest.raises(ValueError, match='1D'):
        update(loc, np.ones((2, 1081)))
    with pytest.raises(ValueError, match='increment'):
        loc.update(np.ones(1081), 0.0, 0.0)
    with pytest.raises(ValueError, match='motion'):
        update(loc, np.ones(1081), motion=(np.nan, 0.0, 0.0))
    res = update(loc, np.full(1081, np.inf), motion=(0.1, 0.0, 0.0))
    assert res.quality == 0.0 and res.num_beams == 0
    assert res.pose == pytest.approx([5.1, 1.2, 0.0])
    with pytest.raises(ValueError, match='scan_sigma_m'):
        LocalisationConfig(scan_sigma_m=0.0)


def test_benchmark_reports_a_table(capsys):
    """The benchmark prints its table and returns ms per scan with its accuracy."""
    out = benchmark(beam_counts=(68,), max_scans=30, step_m=0.1)
    printed = capsys.readouterr().out
    assert 'ms mean' in printed and '68' in printed
    entry = out[68]
    assert entry['ms_mean'] > 0 and entry['ms_p95'] >= entry['ms_mean'] * 0.5
    assert entry['pos_err_max_m'] < 0.1 and out['scans'] == 30


def test_yaml_defaults_equal_code():
    """config/navigation.yaml's localisation section is the dataclass's defaults."""
    data = configio.load_yaml(ROOT / 'config' / 'navigation.yaml')['localisation']
    assert configio.to_dict(configio.from_dict(LocalisationConfig, data)) == \
        configio.to_dict(LocalisationConfig())

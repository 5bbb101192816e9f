"""The expert driver: scripted scenarios without a camera, avoidance sides, noise, recoveries."""
import dataclasses

import numpy as np
import pytest

from monet_ros.navigation.road_graph import Route
from monet_ros.sim import expert as expert_module
from monet_ros.sim.episode import SimCar
from monet_ros.sim.evaluate import run_scenario
from monet_ros.sim.expert import Expert, expert_factory, ExpertConfig
from monet_ros.sim.scenarios import load_scenarios, with_boxes
from monet_ros.sim.world import Box, load_world

# A representative subset of the held-out table (the full one runs via `monet-ros evaluate`):
# per task the narrowest corridor and one other, the box weave and a junction turn.
SUBSET = {
    'ST': ['st_link_narrow', 'st_tail_narrow'],
    'SI': ['si_fourway_east', 'si_t_east'],
    'LT': ['lt_corner_to_tail', 'lt_fourway_to_west'],
    'RT': ['rt_east_to_link', 'rt_tail_to_upper'],
    'CA': ['ca_link_narrow', 'ca_south_weave'],
}


@pytest.fixture(scope='module')
def heldout():
    return {sc.name: sc for sc in load_scenarios('heldout')}


def recording_factory(cars, cfg=ExpertConfig()):
    inner = expert_factory(cfg)

    def factory(car, seed):
        cars.append(car)
        return inner(car, seed)
    return factory


@pytest.mark.slow
@pytest.mark.parametrize('task', sorted(SUBSET))
def test_expert_succeeds_on_heldout_subset_without_camera(heldout, task):
    cars = []
    for name in SUBSET[task]:
        sc = heldout[name]
        assert sc.task == task
        result = run_scenario(recording_factory(cars), sc, seed=0)
        assert result.outcome == 'success', (name, result)
        assert result.max_deviation_m < sc.spec.max_route_deviation
        assert result.label_steps.get(task, 0) > 0
    # Nothing rendered a camera frame: the expert and the evaluator never asked for one.
    assert all(car._camera is None for car in cars)


@pytest.mark.slow
def test_every_heldout_ca_scenario_needs_the_avoidance(heldout, monkeypatch):
    # Without its lateral shifts the expert drives into every scripted box: the CA scenarios
    # block the corridor, and the subset test above would fail if avoidance broke.
    monkeypatch.setattr(expert_module._RouteGeometry, '_shift_for', lambda self, ext: None)
    for sc in heldout.values():
        if sc.task == 'CA':
            assert run_scenario(expert_factory(), sc).outcome == 'collision', sc.name


def corridor_world(boxes=()):
    world = load_world('heldout', 0, overrides={'obstacles': {'total': 0}})
    return with_boxes(world, list(boxes))


def test_avoidance_passes_on_the_freer_side_and_ignores_boxes_beside_the_path():
    # South corridor: y in [0, 2.4], centre line y = 1.2, driving east (left = +y).
    route = Route(np.array([[3.5, 1.2], [20.0, 1.2]]))
    left_of_centre = Box(9.0, 1.4, 0.4, 0.4, 0.0, 0.5)
    right_of_centre = Box(9.0, 1.0, 0.4, 0.4, 0.0, 0.5)
    beside = Box(9.0, 2.05, 0.3, 0.3, 0.0, 0.5)
    cfg = ExpertConfig()
    for box, sign in ((left_of_centre, -1), (right_of_centre, +1)):
        geo = Expert(corridor_world([box]), cfg=cfg).geometry(route)
        (shift,) = geo.shifts
        assert np.sign(shift.offset) == sign
        # Clearance from the box edge: exactly clearance_m (the smallest shift that passes).
        edge = (box.y - 0.2 - 1.2) if sign < 0 else (box.y + 0.2 - 1.2)
        assert abs(shift.offset - edge) == pytest.approx(cfg.clearance_m)
        assert shift.s_start == pytest.approx(9.0 - 0.2 - 3.5 - cfg.avoid_before_m)
        at_box = geo.avoidance_offset(np.array([9.0 - 3.5]))[0]
        assert at_box == pytest.approx(shift.offset)
        assert geo.avoidance_offset(np.array([0.0, 14.0])) == pytest.approx([0.0, 0.0])
    assert Expert(corridor_world([beside]), cfg=cfg).geometry(route).shifts == ()


def test_pass_left_within_m_keeps_a_near_centred_box_on_one_side():
    # South corridor as above (2.4 m wide, centre y = 1.2, driving east, left = +y). By default
    # the side flips where the box crosses the centre line; with pass_left_within_m = 0.25 a box
    # up to 0.25 m left of it is passed on the left too, and one further left on the right.
    route = Route(np.array([[3.5, 1.2], [20.0, 1.2]]))

    def side(box_y, cfg):
        (shift,) = Expert(corridor_world([Box(9.0, box_y, 0.4, 0.4, 0.0, 0.5)]),
                          cfg=cfg).geometry(route).shifts
        return shift.offset

    default, biased = ExpertConfig(), ExpertConfig(pass_left_within_m=0.25)
    assert side(1.2 - 0.03, default) > 0 > side(1.2 + 0.03, default)
    for dy in (-0.3, -0.03, 0.0, 0.03, 0.2):
        offset = side(1.2 + dy, biased)
        assert offset > 0, dy
        # The full clearance where the left has room: the box is 0.2 m half wide.
        assert offset == pytest.approx(max(dy + 0.2 + biased.clearance_m, 0.0)), dy
    assert side(1.2 + 0.3, biased) < 0
    # The left gap narrower than pass_min_gap_m: the right, however near the centre the box is.
    narrow = ExpertConfig(pass_left_within_m=0.25, pass_min_gap_m=1.1)
    assert side(1.2 + 0.03, narrow) < 0
    with pytest.raises(ValueError, match='pass_left_within_m'):
        ExpertConfig(pass_left_within_m=-0.1)


def test_pass_side_from_car_follows_where_the_car_heads():
    # A box on the centre line of the south corridor (2.4 m, centre y = 1.2, driving east):
    # the side is the one the car would pass the box's centre on, holding its heading; once the
    # car is beside the box its own offset decides.
    route = Route(np.array([[3.5, 1.2], [20.0, 1.2]]))
    cfg = ExpertConfig(pass_side_from_car=True)
    geo = Expert(corridor_world([Box(9.0, 1.2, 0.4, 0.4, 0.0, 0.5)]), cfg=cfg).geometry(route)
    (choice,) = geo.choices
    assert choice.left == pytest.approx(0.2 + cfg.clearance_m)
    assert choice.right == pytest.approx(-0.2 - cfg.clearance_m)

    def side(x, y, yaw_deg):
        geo.follow_car(x - 3.5, (x, y, np.deg2rad(yaw_deg)))
        return np.sign(geo.shifts[0].offset)

    assert side(5.0, 1.25, 0.0) == side(5.0, 1.2, 0.0) == 1       # left of it, or dead on it
    assert side(5.0, 1.15, 0.0) == -1
    assert side(5.0, 1.2, -3.0) == -1                            # on the line, heading right
    assert side(5.0, 1.3, -3.0) == -1                            # 0.1 m left, 0.11 m right at it
    assert side(9.0, 1.3, -20.0) == 1                            # beside it: where it is
    # A side whose gap is too narrow is never chosen.
    narrow = ExpertConfig(pass_side_from_car=True, pass_min_gap_m=1.1)
    geo = Expert(corridor_world([Box(9.0, 1.3, 0.4, 0.4, 0.0, 0.5)]),
                 cfg=narrow).geometry(route)
    assert geo.choices[0].left is None
    geo.follow_car(1.5, (5.0, 1.6, 0.0))
    assert geo.shifts[0].offset < 0
    with pytest.raises(ValueError, match='pass_side_from_car'):
        ExpertConfig(pass_side_from_car=True, pass_left_within_m=0.25)


def drive(world, route, start, cfg, seed, steps):
    car = SimCar(world, route, start_pose=start, seed=seed)
    expert = Expert(world, cfg=cfg, vehicle_cfg=car.vehicle.cfg, seed=seed)
    trace = []
    for _ in range(steps):
        obs = car.observe()
        command = expert.act(obs)
        assert not car.step(*command)
        trace.append((*command, car.progress.distance, expert.perturbing))
    return np.array(trace, dtype=float)


@pytest.mark.slow
def test_noise_is_seeded_and_perturbations_push_off_then_recover():
    world = corridor_world()
    route = Route(np.array([[3.5, 1.2], [40.0, 1.2]]))
    start = np.array([3.5, 1.2, 0.0])
    noisy = ExpertConfig(steering_noise_std=0.05, throttle_noise_std=0.02)
    a = drive(world, route, start, noisy, seed=3, steps=60)
    b = drive(world, route, start, noisy, seed=3, steps=60)
    c = drive(world, route, start, noisy, seed=4, steps=60)
    clean = drive(world, route, start, ExpertConfig(), seed=3, steps=60)
    assert np.array_equal(a, b)
    assert not np.allclose(a[:, 0], c[:, 0])
    assert np.std(a[:, 0] - clean[:, 0]) > 0.02
    # Perturbations: a high rate so one starts early; the car leaves the centre line while
    # perturbing and comes back once released.
    pushy = ExpertConfig(perturb_rate_hz=2.0, perturb_offset_m=(0.4, 0.5),
                         perturb_hold_s=(2.0, 2.0))
    p = drive(world, route, start, pushy, seed=1, steps=240)
    perturbing = p[:, 3] > 0
    assert perturbing.any() and not perturbing.all()
    assert p[perturbing, 2].max() > 0.3
    first = np.flatnonzero(perturbing)[0]
    released = first + np.flatnonzero(~perturbing[first:])[0]
    # Within 3 s of the release the car is back within 10 cm of the route.
    assert p[released:released + 45, 2].min() < 0.1


@pytest.mark.slow
def test_speed_drops_before_a_turn(heldout):
    sc = heldout['lt_south_to_spine']
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    expert = Expert(sc.world, vehicle_cfg=car.vehicle.cfg)
    throttle_at = {}
    while car.progress.s < 14.0:
        obs = car.observe()
        steering, throttle = expert.act(obs)
        throttle_at[round(obs.route_s)] = throttle
        assert not car.step(steering, throttle)
    cfg = expert.cfg
    # The turn vertex is at s = 12 (route from x = 8 to the T at x = 20).
    assert throttle_at[4] == pytest.approx(cfg.cruise_speed / car.vehicle.cfg.max_speed)
    assert throttle_at[11] == pytest.approx(cfg.turn_speed / car.vehicle.cfg.max_speed)


def test_config_validation():
    with pytest.raises(ValueError, match='cruise_speed'):
        ExpertConfig(cruise_speed=0)
    with pytest.raises(ValueError, match='lookahead_max_m'):
        ExpertConfig(lookahead_min_m=2.0, lookahead_max_m=1.0)
    with pytest.raises(ValueError, match='perturb_offset_m'):
        ExpertConfig(perturb_offset_m=(0.5, 0.2))
    assert dataclasses.replace(ExpertConfig(), seed=5).seed == 5

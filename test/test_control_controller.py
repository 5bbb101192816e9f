"""The conventional controller core (monet_ros/control/controller.py), on true poses.

Static cases use exact scans of axis-aligned walls (navigation.localisation.box_world_scan);
closed-loop cases drive the simulated car (sim/episode.SimCar) and give the controller the
car's true pose, so they test the controller alone (test/test_evaluate.py runs it localised).
"""
import math

import numpy as np
import pytest

from monet_ros.control.controller import Controller, ControllerConfig
from monet_ros.navigation.localisation import box_world_scan
from monet_ros.sim.episode import SimCar
from monet_ros.sim.scenarios import (build_scenario, load_scenarios, ObstacleSpec,
                                     ScenarioSpec)
from monet_ros.sim.world import load_world

ANGLES = np.deg2rad(np.linspace(-135.0, 135.0, 1081))
# A 2.4 m corridor along x (y in [0, 2.4]) from x = -5 to 40, walls 0.2 m thick.
CORRIDOR = [(-5.0, -0.2, 40.0, 0.0), (-5.0, 2.4, 40.0, 2.6)]
STRAIGHT = np.array([(0.0, 1.2), (30.0, 1.2)])


def _scan(boxes, pose):
    return box_world_scan(boxes, np.asarray(pose, dtype=float), ANGLES, 20.0)


def test_on_a_clear_straight_route_it_holds_the_line_at_cruise_speed():
    ctl = Controller()
    pose = (2.0, 1.2, 0.0)
    steering, throttle = ctl.act(pose, 1.0, STRAIGHT, _scan(CORRIDOR, pose), ANGLES)
    assert steering == pytest.approx(0.0, abs=1e-6)
    assert throttle == pytest.approx(1.0 / 1.5)                 # cruise 1.0 m/s of 1.5
    assert ctl.status.limit == 'cruise' and not ctl.status.blocked
    # 0.3 m right of the route: steer left, back towards it; left of it: right.
    right = (2.0, 0.9, 0.0)
    assert ctl.act(right, 1.0, STRAIGHT, _scan(CORRIDOR, right), ANGLES)[0] > 0.1
    left = (2.0, 1.5, 0.0)
    assert ctl.act(left, 1.0, STRAIGHT, _scan(CORRIDOR, left), ANGLES)[0] < -0.1


def test_pure_pursuit_steering_is_the_bicycle_angle_of_the_lookahead_arc():
    # No walls: a route offset 0.5 m to the left, look-ahead at rest 0.6 m.
    ctl = Controller()
    steering, _ = ctl.act((0.0, 0.0, 0.0), 0.0, [(0.0, 0.5), (10.0, 0.5)],
                          np.full(ANGLES.shape, np.inf), ANGLES)
    x = math.sqrt(0.6 ** 2 - 0.5 ** 2)
    # First sample 0.05 m apart at least 0.6 m away.
    x = math.ceil(x / 0.05 - 1e-9) * 0.05
    kappa = 2.0 * 0.5 / (x * x + 0.25)
    expected = math.atan(kappa * 0.255) / math.radians(20.0)
    assert steering == pytest.approx(min(expected, 1.0), abs=1e-6)


def _drive(car, ctl, steps, *, until=None):
    """Closed loop on the car's true pose; return the list of (pose, status).

    Stops after ``steps`` control steps or when ``until(pose)`` holds.
    """
    out = []
    points = car.route.points
    for _ in range(steps):
        if until is not None and until(car.pose):
            break
        obs = car.observe()
        scan = obs.scan
        command = ctl.act(obs.pose, obs.speed, points, scan.ranges, scan.angles)
        collided = car.step(*command)
        out.append((car.pose, ctl.status))
        assert not collided, f'collision at {car.pose}'
    return out


@pytest.fixture(scope='module')
def heldout():
    return {sc.name: sc for sc in load_scenarios('heldout', load_world('heldout', 0))}


@pytest.mark.slow
def test_a_left_turn_is_followed_closely_and_slowly(heldout):
    sc = heldout['lt_south_to_spine']     # east along y = 1.2, left into the spine at x = 20
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    ctl = Controller()
    trace = _drive(car, ctl, 15 * 25)
    deviation = [sc.route.nearest(p[:2]).distance for p, _ in trace]
    assert max(deviation) < 0.35
    north = [p for p, _ in trace if p[1] > 5.0]
    assert north and abs(north[-1][0] - 20.0) < 0.1          # in the spine, on its centre line
    assert abs(math.remainder(north[-1][2] - math.pi / 2, 2 * math.pi)) < 0.1
    # Slowed for the turn, and stopped at the end of the route (node (20, 10)).
    assert any(st.limit == 'turn' for _, st in trace)
    assert car.pose[1] > 9.0 and car.vehicle.speed < 0.05


@pytest.mark.slow
def test_it_steers_around_a_box_and_returns_to_the_route(heldout):
    sc = heldout['ca_link_narrow']       # 1.6 m link corridor, box right of centre at x = 30
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    ctl = Controller()
    trace = _drive(car, ctl, 15 * 25, until=lambda pose: pose[0] > 36.0)
    beside = [(p, st) for p, st in trace if 29.5 < p[0] < 30.5]
    assert beside and all(p[1] > 10.1 for p, _ in beside)       # passed on the left (free) side
    assert any(st.blocked for _, st in trace) and max(st.offset_m for _, st in trace) > 0.2
    after = [p for p, _ in trace if 33.0 < p[0] < 35.0]
    assert after and all(abs(p[1] - 10.0) < 0.1 for p in after)  # back on the route
    assert car.pose[0] > 36.0


@pytest.mark.slow
def test_it_stops_before_a_box_that_leaves_no_gap():
    world = load_world('heldout', 0)
    # Across the 1.6 m link corridor, 5 m ahead of the start.
    box = ObstacleSpec(x=27.0, y=10.0, length=0.3, width=1.55, yaw_deg=0.0, height=0.5)
    sc = build_scenario(ScenarioSpec(name='wall', task='CA', start=(22.0, 10.0, 0.0),
                                     route=[(40.0, 10.0)], obstacles=[box]), world)
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    ctl = Controller()
    trace = _drive(car, ctl, 15 * 12)
    front = car.pose[0] + 0.38
    assert 26.85 - front > 0.05          # the box's face is at x = 26.85
    assert car.vehicle.speed < 0.02
    assert trace[-1][1].obstacle_stop and trace[-1][1].throttle == 0.0
    assert trace[-1][1].limit == 'obstacle'


def test_a_box_beside_the_bumper_gives_a_fan_arc_not_a_dead_stop():
    # A box 0.15 m ahead of the bumper, its edge 0.05 m left of the route through it: every
    # offset is blocked before the car could reach it and the pursued arc stops the car; a
    # right arc passes the box's corner.
    box = (2.53, 1.25, 3.0, 1.7)
    pose = (2.0, 1.2, 0.0)
    ctl = Controller()
    scan = _scan(CORRIDOR + [box], pose)
    steering, throttle = ctl.act(pose, 0.3, STRAIGHT, scan, ANGLES)
    assert steering < -0.2 and throttle > 0.0
    blocked = Controller(ControllerConfig(fan_arcs=0))
    blocked.act(pose, 0.3, STRAIGHT, scan, ANGLES)
    assert blocked.status.obstacle_stop and blocked.status.throttle == 0.0


def test_bad_inputs_and_settings_raise():
    ctl = Controller()
    scan = np.full(ANGLES.shape, np.inf)
    with pytest.raises(ValueError, match='pose'):
        ctl.act((0.0, float('nan'), 0.0), 0.0, STRAIGHT, scan, ANGLES)
    with pytest.raises(ValueError, match='differ in shape'):
        ctl.act((0.0, 1.2, 0.0), 0.0, STRAIGHT, scan[:10], ANGLES)
    with pytest.raises(ValueError, match='route_points'):
        ctl.act((0.0, 1.2, 0.0), 0.0, [(0.0, 0.0, 0.0)], scan, ANGLES)
    with pytest.raises(ValueError, match='two distinct points'):
        ctl.act((0.0, 1.2, 0.0), 0.0, [(1.0, 1.0), (1.0, 1.0)], scan, ANGLES)
    with pytest.raises(ValueError, match='lookahead_max_m'):
        ControllerConfig(lookahead_max_m=0.1)
    with pytest.raises(ValueError, match='ramp_max_m'):
        ControllerConfig(ramp_min_m=3.0)
    with pytest.raises(ValueError, match='max_steering_deg'):
        ControllerConfig(max_steering_deg=90.0)

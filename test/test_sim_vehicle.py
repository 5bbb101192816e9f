"""The kinematic bicycle: lagged straight-line distance, turning radius, limits, collisions."""
import numpy as np
import pytest

from monet_ros.sim.geometry import Footprint
from monet_ros.sim.vehicle import Vehicle, VehicleConfig
from monet_ros.sim.world import World


def circle_fit(points):
    # Algebraic least-squares circle: x^2 + y^2 + D x + E y + F = 0.
    x, y = points[:, 0], points[:, 1]
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    d, e, f = np.linalg.lstsq(a, -(x ** 2 + y ** 2), rcond=None)[0]
    centre = np.array([-d / 2, -e / 2])
    return centre, float(np.sqrt(centre @ centre - f))


def test_straight_line_distance_includes_the_speed_lag():
    cfg = VehicleConfig(max_speed=1.5, speed_time_constant=0.3, dt=0.01)
    car = Vehicle(cfg=cfg, pose=(1.0, 2.0, 0.0))
    duration, throttle = 3.0, 0.6
    car.step(0.0, throttle, duration)
    v, tau = throttle * 1.5, 0.3
    expected = v * (duration - tau * (1 - np.exp(-duration / tau)))
    assert car.pose[0] - 1.0 == pytest.approx(expected, rel=1e-9)
    assert car.pose[1] == pytest.approx(2.0, abs=1e-12)
    assert car.speed == pytest.approx(v * (1 - np.exp(-duration / tau)), rel=1e-9)
    assert car.time == pytest.approx(duration)
    # Same answer at another integration step: the lag is integrated exactly.
    fine = Vehicle(cfg=VehicleConfig(max_speed=1.5, speed_time_constant=0.3, dt=0.001))
    fine.step(0.0, throttle, duration)
    assert fine.pose[0] == pytest.approx(expected, rel=1e-9)


def test_constant_steering_drives_the_bicycle_turning_radius():
    cfg = VehicleConfig(dt=0.005)
    car = Vehicle(cfg=cfg)
    steering = 0.5
    car.step(steering, 0.4, 2.0)                 # let both lags settle
    points = []
    for _ in range(200):
        car.step(steering, 0.4, 0.02)
        points.append(car.pose[:2].copy())
    _, radius = circle_fit(np.array(points))
    delta = 0.5 * np.deg2rad(20.0)
    assert radius == pytest.approx(0.255 / np.tan(delta), rel=1e-4)
    # Positive steering turns left: yaw grows (CCW, REP-103).
    before = car.pose[2]
    car.step(steering, 0.4, 0.1)
    assert (car.pose[2] - before) % (2 * np.pi) < np.pi
    assert car.steering_angle == pytest.approx(delta)


def test_commands_saturate_and_bad_ones_raise():
    car = Vehicle()
    assert car.command_targets(2.0, -3.0) == pytest.approx((np.deg2rad(20.0), -1.5))
    assert car.command_targets(-1.0, 0.5) == pytest.approx((-np.deg2rad(20.0), 0.75))
    with pytest.raises(ValueError, match='finite'):
        car.step(float('nan'), 0.0)
    with pytest.raises(ValueError, match='finite'):
        car.step(0.0, float('inf'))
    with pytest.raises(ValueError, match='dt'):
        VehicleConfig(dt=0.0)


def test_steering_servo_lag_is_first_order():
    cfg = VehicleConfig(steering_time_constant=0.1, dt=0.001)
    car = Vehicle(cfg=cfg)
    car.step(1.0, 0.0, 0.1)
    assert car.steering_angle == pytest.approx(np.deg2rad(20) * (1 - np.exp(-1)), rel=1e-9)
    # At rest the car turns its wheels but does not move.
    assert np.allclose(car.pose, 0.0)


def test_reverse_throttle_backs_up():
    car = Vehicle(pose=(5.0, 0.0, np.pi / 2))
    car.step(0.0, -1.0, 1.0)
    assert car.pose[0] == pytest.approx(5.0, abs=1e-9)
    assert car.pose[1] < -0.5


def _corridor_world(**extra):
    return World({'corridors': [{'name': 'c', 'start': [0, 0], 'end': [10, 0], 'width': 2.0}],
                  **extra})


def test_hitting_the_end_wall_stops_the_car_and_sets_the_flag():
    world = _corridor_world()
    fp = Footprint(length=0.5, width=0.3, rear_overhang=0.12)
    car = Vehicle(world, VehicleConfig(footprint=fp), pose=(6.0, 0.0, 0.0))
    hit = car.step(0.0, 1.0, 8.0)
    assert hit and car.collided and car.collision_count == 1
    assert car.speed == 0.0
    # Stopped at the last free pose: the front bumper just short of the wall at x = 11.
    front = car.pose[0] + fp.length - fp.rear_overhang
    assert 11.0 - 0.02 < front < 11.0
    assert not world.collides(car.pose, fp)
    # Latched: further commands do not move it until reset.
    stopped = car.pose.copy()
    car.step(0.0, -1.0, 1.0)
    assert np.array_equal(car.pose, stopped)
    car.reset((2.0, 0.0, 0.0))
    assert not car.collided and car.speed == 0.0


def test_side_wall_and_box_collisions():
    world = _corridor_world()
    car = Vehicle(world, VehicleConfig(latch_collision=False), pose=(2.0, 0.0, 0.0))
    car.step(1.0, 0.8, 4.0)                      # full left lock into the side wall
    assert car.collided and car.pose[1] > 0.5
    # Unlatched, the car can reverse away from the wall.
    y = car.pose[1]
    car.step(0.0, -0.5, 0.5)
    assert car.pose[0] < 4.0 and car.speed < 0 and car.pose[1] <= y
    boxed = _corridor_world(
        obstacle_areas=[{'corridor': 'c', 'along': [7, 7], 'count': [1, 1]}],
        obstacles={'size_min': [0.5, 0.5], 'size_max': [0.5, 0.5], 'yaw_max_deg': 0.0,
                   'spawn_clearance': 0.0})
    box = boxed.boxes[0]
    car = Vehicle(boxed, pose=(box.x - 3.0, box.y, 0.0))
    car.step(0.0, 1.0, 4.0)
    assert car.collided
    assert car.pose[0] + 0.38 < box.x - 0.25 + 1e-9
    assert car.pose[0] + 0.38 > box.x - 0.25 - 0.03

"""The swept-corridor free distance and time to collision (monet_ros/control/obstacles.py)."""
import math

import numpy as np
import pytest

from monet_ros.control.obstacles import free_distance, time_to_collision

ANGLES = np.deg2rad(np.linspace(-135.0, 135.0, 1081))


def _points(*xy):
    """Return ranges with one beam on each point (x, y) and no return elsewhere."""
    ranges = np.full(ANGLES.shape, np.inf)
    for x, y in xy:
        ranges[np.argmin(np.abs(ANGLES - math.atan2(y, x)))] = math.hypot(x, y)
    return ranges


def test_a_wall_ahead_is_reached_after_its_distance_less_the_bumper():
    ranges = np.where(np.cos(ANGLES) > 0, 2.0 / np.cos(ANGLES), np.inf)
    assert free_distance(ranges, ANGLES, front_m=0.38) == pytest.approx(1.62, abs=1e-9)
    assert time_to_collision(ranges, ANGLES, 0.81, front_m=0.38) == pytest.approx(2.0, abs=1e-6)


def test_a_box_beside_the_lane_is_clear_straight_but_hit_on_the_arc_towards_it():
    ranges = _points((2.0, 0.5))
    assert free_distance(ranges, ANGLES) == math.inf
    left = free_distance(ranges, ANGLES, curvature=0.25)
    # Arc of radius 4 about (0, 4): the hit lies 0.03 m off it, 4 * atan2(2, 3.5) along it.
    assert left == pytest.approx(4.0 * math.atan2(2.0, 3.5) - 0.38, abs=0.02)
    assert free_distance(ranges, ANGLES, curvature=-0.25) == math.inf


def test_hits_behind_and_no_returns_are_ignored_and_a_stopped_car_never_collides():
    ranges = _points((-1.0, 0.0))
    ranges[500] = np.nan
    assert free_distance(ranges, ANGLES) == math.inf
    ahead = _points((1.0, 0.0))
    assert time_to_collision(ahead, ANGLES, 0.0) == math.inf
    assert time_to_collision(ahead, ANGLES, -1.0) == math.inf
    assert time_to_collision(_points((0.3, 0.0)), ANGLES, 1.0) == 0.0
    with pytest.raises(ValueError, match='shape'):
        free_distance(ranges[:10], ANGLES)

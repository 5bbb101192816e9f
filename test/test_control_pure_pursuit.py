"""Pure-pursuit geometry (monet_ros/control/pure_pursuit.py): laws, route frame, anchor."""
import math

import numpy as np
import pytest

from monet_ros.control.pure_pursuit import (curvature_to_steering, lookahead_distance,
                                            pursuit_curvature, RouteAnchor, RouteFrame,
                                            steering_to_curvature, vertex_turns)
from monet_ros.navigation.road_graph import Route

# East 10 m, then north 10 m (a left turn at (10, 0)).
L_ROUTE = np.array([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])


def test_lookahead_grows_with_speed_and_is_clamped():
    kw = dict(minimum=0.6, per_speed_s=0.6, maximum=1.6)
    assert lookahead_distance(0.0, **kw) == pytest.approx(0.6)
    assert lookahead_distance(1.0, **kw) == pytest.approx(1.2)
    assert lookahead_distance(5.0, **kw) == pytest.approx(1.6)
    assert lookahead_distance(-2.0, **kw) == pytest.approx(0.6)   # reversing: as at rest


def test_pursuit_curvature_known_answers():
    # The arc through (1, 1) from the origin facing +x has radius 1 (centre (0, 1)).
    assert pursuit_curvature((0.0, 0.0, 0.0), (1.0, 1.0)) == pytest.approx(1.0)
    assert pursuit_curvature((0.0, 0.0, 0.0), (1.0, -1.0)) == pytest.approx(-1.0)
    assert pursuit_curvature((0.0, 0.0, 0.0), (2.0, 0.0)) == pytest.approx(0.0)
    # Facing north, a target to the west is on the left.
    assert pursuit_curvature((5.0, 5.0, math.pi / 2), (4.0, 6.0)) == pytest.approx(1.0)
    assert pursuit_curvature((1.0, 1.0, 0.0), (1.0, 1.0)) == 0.0


def test_steering_and_curvature_round_trip():
    kw = dict(wheelbase_m=0.255, max_steering_rad=math.radians(20.0))
    # Full lock: tan(20 deg) / 0.255 = 1.427 1/m.
    assert steering_to_curvature(1.0, **kw) == pytest.approx(math.tan(math.radians(20)) / 0.255)
    for steering in (-1.0, -0.3, 0.0, 0.55, 1.0):
        assert curvature_to_steering(steering_to_curvature(steering, **kw), **kw) == \
            pytest.approx(steering)


def test_vertex_turns_are_signed():
    s, turn = vertex_turns(L_ROUTE)
    assert s.tolist() == [10.0]
    assert turn[0] == pytest.approx(math.pi / 2)           # left
    s, turn = vertex_turns([(0.0, 0.0), (10.0, 0.0), (10.0, -5.0)])
    assert turn[0] == pytest.approx(-math.pi / 2)          # right


def test_route_frame_extends_both_ends_and_projects_with_signed_lateral():
    frame = RouteFrame(L_ROUTE, extend_m=3.0)
    base, axis, normal = frame.sample(np.array([-2.0, 5.0, 15.0, 22.0]))
    np.testing.assert_allclose(base, [(-2.0, 0.0), (5.0, 0.0), (10.0, 5.0), (10.0, 12.0)])
    np.testing.assert_allclose(axis[1], (1.0, 0.0))
    np.testing.assert_allclose(normal[2], (-1.0, 0.0))    # left of north is west
    along, lateral = frame.project([(5.0, 0.7), (5.0, -0.4), (9.0, 5.0), (11.0, 5.0)],
                                   0.0, 20.0)
    np.testing.assert_allclose(along, [5.0, 5.0, 15.0, 15.0])
    np.testing.assert_allclose(lateral, [0.7, -0.4, 1.0, -1.0])


def test_points_beyond_a_corner_take_the_side_of_the_segment_they_flank():
    # Heading south, then west: the wall straight ahead of the south-bound car, beyond the
    # corner, is on the outside of the right turn (left of the west-bound leg), not on the line.
    frame = RouteFrame([(20.0, 10.0), (20.0, 1.2), (0.0, 1.2)], extend_m=3.0)
    along, lateral = frame.project([(20.0, 0.0)], 0.0, 20.0)
    assert along[0] == pytest.approx(8.8)
    assert lateral[0] == pytest.approx(1.2)


def test_anchor_moves_forward_on_a_route_that_passes_near_itself():
    # Out along y = 0 and back along y = 0.4: the way back passes 0.4 m from the way out.
    route = Route([(0.0, 0.0), (10.0, 0.0), (10.0, 0.4), (0.0, 0.4)])
    anchor = RouteAnchor(back_m=0.5, ahead_m=2.0)
    for x in np.arange(0.0, 10.0, 0.5):
        anchor.update(route, (x, 0.0))
    for x in np.arange(10.0, 4.0, -0.5):
        proj = anchor.update(route, (x, 0.4))
    # Still on the way back (s > 10.4), though (4.5, 0.4) is as near the way out.
    assert proj.s == pytest.approx(10.4 + 5.5)
    # A new route is anchored near the car; far from its start, anywhere on it.
    late = Route([(0.0, 5.0), (30.0, 5.0)])
    assert anchor.update(late, (20.0, 5.2)).s == pytest.approx(20.0)
    with pytest.raises(ValueError):
        RouteAnchor(ahead_m=0.0)

"""The corridor rule (monet_ros/control/corridor.py): which offset passes what the scan sees."""
import numpy as np
import pytest

from monet_ros.control.corridor import candidate_offsets, choose_offset

OFFSETS = candidate_offsets(1.3, 0.05)
CAR = dict(half_width_m=0.15, margin_m=0.08, front_m=0.38, rear_m=0.12, horizon_m=4.0,
           offsets=OFFSETS)


def _walls(half_width, s_from=-1.0, s_to=10.0, step=0.05):
    """Endpoints of two corridor walls at +-half_width, in route coordinates."""
    s = np.arange(s_from, s_to, step)
    return np.concatenate([s, s]), np.concatenate([np.full_like(s, half_width),
                                                   np.full_like(s, -half_width)])


def _box(s_lo, s_hi, lat_lo, lat_hi, step=0.02):
    """Endpoints on the outline of a box in route coordinates."""
    s = np.arange(s_lo, s_hi + 1e-9, step)
    lat = np.arange(lat_lo, lat_hi + 1e-9, step)
    along = np.concatenate([s, s, np.full_like(lat, s_lo), np.full_like(lat, s_hi)])
    lateral = np.concatenate([np.full_like(s, lat_lo), np.full_like(s, lat_hi), lat, lat])
    return along, lateral


def _join(*parts):
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))


def test_candidates_are_symmetric_and_hold_zero():
    d = candidate_offsets(1.3, 0.05)
    assert len(d) == 53 and d[26] == 0.0 and d[0] == pytest.approx(-1.3)
    with pytest.raises(ValueError):
        candidate_offsets(1.0, 0.0)


def test_a_clear_corridor_keeps_the_route_line():
    along, lateral = _walls(1.2)
    choice = choose_offset(along, lateral, s_car=0.0, lateral_car=0.0, **CAR)
    assert choice.offset == 0.0 and not choice.blocked
    assert choice.free_m == pytest.approx(4.0)
    assert choice.clearance_m == pytest.approx(1.2 - 0.15)
    empty = choose_offset([], [], s_car=0.0, lateral_car=0.3, **CAR)
    assert empty.offset == 0.0 and empty.free_m == 4.0


def test_a_box_left_of_centre_is_passed_on_the_right_inside_the_walls():
    # Box 3 m ahead, lateral -0.1..0.5 in a 2.4 m corridor: the right gap is the nearer.
    pts = _join(_walls(1.2), _box(3.0, 3.5, -0.1, 0.5))
    choice = choose_offset(*pts, s_car=0.0, lateral_car=0.0, **CAR)
    assert choice.blocked and choice.centre_free_m == pytest.approx(3.0 - 0.38, abs=0.03)
    assert choice.free_m == pytest.approx(4.0)
    # Right of the box by more than half the car plus the margin, and not into the wall.
    assert -1.2 + 0.23 <= choice.offset <= -0.1 - 0.23
    assert choice.clearance_m >= 0.08


def test_a_narrow_gap_is_driven_through_its_middle():
    # 1.6 m corridor, box on the right half: the left gap is 0.85 m wide (-0.05..0.8).
    pts = _join(_walls(0.8), _box(2.5, 2.9, -0.45, -0.05))
    choice = choose_offset(*pts, s_car=0.0, lateral_car=0.0, **CAR)
    middle = 0.5 * (-0.05 + 0.8)
    assert choice.offset == pytest.approx(middle, abs=0.06)


def test_without_a_gap_the_offset_stays_and_the_free_length_is_to_the_block():
    # A box across the whole corridor, 2 m ahead.
    pts = _join(_walls(0.8), _box(2.0, 2.4, -0.8, 0.8))
    choice = choose_offset(*pts, s_car=0.0, lateral_car=0.0, **CAR)
    assert choice.offset == 0.0 and choice.blocked
    assert choice.free_m == pytest.approx(2.0 - 0.38, abs=0.03)


def test_the_car_does_not_swing_back_into_a_box_beside_it():
    # Passing a box on its right at offset -0.6: the box reaches 0.3 m past the rear axle.
    box = _box(-0.2, 0.3, -0.15, 0.4)
    pts = _join(_walls(1.2), box)
    kw = dict(CAR, s_car=0.0, lateral_car=-0.6, previous=-0.6)
    assert choose_offset(*pts, **kw).offset <= -0.4
    # With only a long ramp modelled, the way back would look clear: the short one forbids it.
    assert choose_offset(*pts, **dict(kw, ramps=(2.0,))).offset > -0.4
    # Once the box is behind the rear bumper, the car returns to the route.
    later = choose_offset(*pts, **dict(kw, s_car=0.6))
    assert later.offset == 0.0


def test_points_past_the_goal_do_not_block_and_bad_input_raises():
    pts = _join(_walls(1.2), _box(3.0, 3.5, -0.5, 0.5))
    choice = choose_offset(*pts, s_car=0.0, lateral_car=0.0, route_end=2.0, **CAR)
    assert choice.offset == 0.0 and not choice.blocked and choice.horizon_m == 2.0
    with pytest.raises(ValueError, match='shape'):
        choose_offset([1.0, 2.0], [0.0], s_car=0.0, lateral_car=0.0, **CAR)
    with pytest.raises(ValueError, match='ramp'):
        choose_offset([1.0], [0.0], s_car=0.0, lateral_car=0.0, ramps=(0.0,), **CAR)

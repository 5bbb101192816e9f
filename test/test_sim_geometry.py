"""Known answers for the world geometry: union boundaries, ray casting, intersections, grids."""
import numpy as np
import pytest

from monet_ros.sim import geometry
from monet_ros.sim.geometry import BOX, Footprint, OccupancyGrid, RayCaster, WALL


def _perimeter(starts, ends):
    return float(np.sum(np.hypot(*(ends - starts).T)))


def _signed_area(starts, ends):
    # Shoelace over directed segments: positive when free space is on the left (CCW outline).
    return 0.5 * float(np.sum(starts[:, 0] * ends[:, 1] - ends[:, 0] * starts[:, 1]))


def test_union_boundary_of_one_rectangle_is_its_four_sides_ccw():
    starts, ends = geometry.rect_union_boundary([(0, 0, 4, 2)])
    assert len(starts) == 4
    assert _perimeter(starts, ends) == pytest.approx(12.0)
    assert _signed_area(starts, ends) == pytest.approx(8.0)


def test_union_boundary_of_a_plus_merges_collinear_pieces():
    # Two 2 m wide bars crossing at the origin: a plus with 12 sides.
    rects = [(-5, -1, 5, 1), (-1, -5, 1, 5)]
    starts, ends = geometry.rect_union_boundary(rects)
    assert len(starts) == 12
    assert _perimeter(starts, ends) == pytest.approx(4 * (2 + 2 * 4))
    assert _signed_area(starts, ends) == pytest.approx(20 + 20 - 4)
    # Overlapping the same bar twice or splitting it changes nothing.
    starts2, _ = geometry.rect_union_boundary(rects + [(-5, -1, 0, 1)])
    assert len(starts2) == 12


def test_union_boundary_with_a_hole_orients_the_inner_loop_clockwise():
    # A ring of four bars around a 2 x 2 hole: outer 4 sides, inner 4 sides.
    rects = [(0, 0, 4, 1), (0, 3, 4, 4), (0, 0, 1, 4), (3, 0, 4, 4)]
    starts, ends = geometry.rect_union_boundary(rects)
    assert len(starts) == 8
    assert _perimeter(starts, ends) == pytest.approx(16 + 8)
    assert _signed_area(starts, ends) == pytest.approx(16 - 4)


def test_segments_intersect_known_cases():
    p0 = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [0, 0]], dtype=float)
    p1 = np.array([[2, 2], [1, 0], [1, 0], [1, 0], [2, 0]], dtype=float)
    q0 = np.array([[0, 2], [0, 1], [1, 0], [2, 0], [1, 0]], dtype=float)
    q1 = np.array([[2, 0], [1, 1], [1, 1], [3, 0], [3, 0]], dtype=float)
    hits = geometry.segments_intersect(p0, p1, q0, q1).diagonal()
    # crossing X, parallel apart, touching at an end, collinear apart, collinear overlapping.
    assert hits.tolist() == [True, False, True, False, True]


def test_points_in_rotated_rectangle():
    corners = geometry.rotated_rect_corners((1.0, 1.0), 2.0, 1.0, np.pi / 2)
    inside = geometry.points_in_convex_polygon([[1.0, 1.9], [1.4, 1.0], [1.6, 1.0], [1, 2.1]],
                                               corners)
    assert inside.tolist() == [True, True, False, False]


def test_footprint_corners_follow_the_rear_axle_pose():
    fp = Footprint(length=0.5, width=0.3, rear_overhang=0.1)
    corners = geometry.footprint_corners((1.0, 2.0, 0.0), fp)
    assert corners[:, 0].min() == pytest.approx(0.9)
    assert corners[:, 0].max() == pytest.approx(1.4)
    assert corners[:, 1].min() == pytest.approx(1.85)
    turned = geometry.footprint_corners((0.0, 0.0, np.pi / 2), fp)
    assert turned[:, 1].min() == pytest.approx(-0.1)
    assert turned[:, 1].max() == pytest.approx(0.4)
    with pytest.raises(ValueError, match='rear_overhang'):
        Footprint(rear_overhang=0.6)


def test_ray_caster_distances_kinds_and_texture_coordinate():
    starts = [(2, -1), (-1, 3)]
    ends = [(2, 3), (1, 3)]
    caster = RayCaster(starts, ends, [WALL, BOX])
    dirs = np.array([[1, 0], [0, 1], [-1, 0], [2, 0], [1, 1]], dtype=float)
    hits = caster.cast((0, 0), dirs)
    assert hits.distance[:3] == pytest.approx([2.0, 3.0, np.inf])
    # Non-unit direction: distance in units of the vector (depth for camera rays).
    assert hits.distance[3] == pytest.approx(1.0)
    assert hits.distance[4] == pytest.approx(2.0)
    assert hits.segment.tolist() == [0, 1, -1, 0, 0]
    assert hits.kind.tolist() == [WALL, BOX, -1, WALL, WALL]
    # Along-coordinate = projection on the segment direction (y for a wall running +y).
    assert hits.along[4] == pytest.approx(2.0)
    only_boxes = caster.cast((0, 0), dirs, kind=BOX)
    assert only_boxes.distance.tolist()[:3] == [np.inf, pytest.approx(3.0), np.inf]
    pruned = caster.cast((0, 0), dirs, max_range=2.5)
    assert np.isinf(pruned.distance[1]) and pruned.distance[0] == pytest.approx(2.0)


def test_ray_through_a_shared_corner_does_not_leak():
    starts, ends = geometry.rect_union_boundary([(0, 0, 2, 2)])
    caster = RayCaster(starts, ends, np.zeros(len(starts)))
    hits = caster.cast((1, 1), np.array([[1, 1], [-1, -1], [1, -1], [-1, 1]], dtype=float))
    assert hits.distance == pytest.approx([1.0] * 4)


def test_occupancy_grid_cell_round_trip():
    grid = OccupancyGrid(data=np.zeros((4, 6), dtype=np.int8), resolution=0.5, origin_x=-1.0,
                         origin_y=2.0)
    rows, cols = np.meshgrid(np.arange(4), np.arange(6), indexing='ij')
    centres = grid.cell_to_world(rows.ravel(), cols.ravel())
    back_r, back_c = grid.world_to_cell(centres)
    assert back_r.tolist() == rows.ravel().tolist()
    assert back_c.tolist() == cols.ravel().tolist()
    assert grid.world_to_cell([[-1.0, 2.0]])[1][0] == 0
    assert grid.world_to_cell([[-0.99, 3.99]])[0][0] == 3

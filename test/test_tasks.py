"""Task labels on hand-made routes: straight, four-way, left, right, corner, box ahead."""
import numpy as np
import pytest

from monet_ros.navigation.road_graph import RoadGraph, Route
from monet_ros.sim.scenarios import load_scenarios
from monet_ros.sim.tasks import box_extents, TaskLabelConfig, TaskLabeler, TASKS, vertex_turns
from monet_ros.sim.world import Box

# A plus-shaped network: centre (10, 0), arms west, east, north and south, plus a corner that
# continues the north arm east at (10, 10) -> (20, 10).
NODES = np.array([[10, 0], [0, 0], [20, 0], [10, 10], [10, -10], [20, 10]], dtype=float)
EDGES = [(0, 1), (0, 2), (0, 3), (0, 4), (3, 5)]
GRAPH = RoadGraph(NODES, EDGES)


def route(*points):
    return Route(np.array(points, dtype=float))


def labels(labeler, s_values):
    return labeler.labels_along(np.asarray(s_values, dtype=float))


def test_task_names_are_fixed():
    assert TASKS == ('ST', 'SI', 'LT', 'RT', 'CA')


def test_straight_corridor_is_st_everywhere():
    lab = TaskLabeler(route((0, 0), (8, 0)), RoadGraph([[0, 0], [10, 0]], [(0, 1)]))
    assert set(labels(lab, np.linspace(0, 8, 81))) == {'ST'}


def test_straight_through_a_four_way_is_si_in_its_window_only():
    # From (1, 0) east through the centre (s = 9) to (20, 0).
    lab = TaskLabeler(route((1, 0), (10, 0), (20, 0)), GRAPH)
    assert lab.intersection_s == pytest.approx([9.0])
    # Window: 3 m before to 1 m after the crossing.
    assert labels(lab, [5.9, 6.0, 9.0, 10.0, 10.1]) == ['ST', 'SI', 'SI', 'SI', 'ST']


def test_left_and_right_turns_at_the_four_way():
    left = TaskLabeler(route((1, 0), (10, 0), (10, 9)), GRAPH)
    right = TaskLabeler(route((1, 0), (10, 0), (10, -9)), GRAPH)
    # The turn vertex is at s = 9; window 3 m before, 1 m after; turns outrank SI.
    assert labels(left, [5.9, 6.0, 9.0, 10.0, 10.1]) == ['ST', 'LT', 'LT', 'LT', 'ST']
    assert labels(right, [5.9, 6.0, 9.0, 10.0, 10.1]) == ['ST', 'RT', 'RT', 'RT', 'ST']
    assert vertex_turns(left.route)[1] == pytest.approx([np.pi / 2])


def test_a_corner_of_one_corridor_is_a_turn_too():
    # North along x = 10 then east at the degree-2 corner (10, 10): a right turn.
    lab = TaskLabeler(route((10, 2), (10, 10), (20, 10)), GRAPH)
    assert lab.label_at(8.0) == 'RT'
    assert lab.label_at(2.0) == 'ST'
    # The route's first point (2 m past the centre node) is no crossing.
    assert lab.label_at(0.0) == 'ST'


def test_a_jog_that_cancels_within_the_window_is_not_a_turn():
    lab = TaskLabeler(route((0, 0), (5, 0), (5, 1), (10, 1)), None)
    # Window [s - 1, s + 3]: at s = 3.5 both vertices (s = 5 and 6) are in and cancel.
    assert lab.label_at(3.5) == 'ST'
    assert lab.label_at(2.5) == 'LT'


def test_the_route_end_is_not_an_intersection():
    lab = TaskLabeler(route((1, 0), (10, 0)), GRAPH)
    assert len(lab.intersection_s) == 0
    assert lab.label_at(8.5) == 'ST'


def test_box_ahead_in_the_corridor_is_ca():
    box = Box(6.0, 0.2, 0.4, 0.4, 0.0, 0.5)
    lab = TaskLabeler(route((0, 0), (12, 0)), RoadGraph([[0, 0], [12, 0]], [(0, 1)]), [box])
    # Box spans s in [5.8, 6.2]: CA from 3 m before its near edge to 0.5 m past its far edge.
    assert labels(lab, [2.7, 2.8, 6.0, 6.7, 6.8]) == ['ST', 'CA', 'CA', 'CA', 'ST']
    ext = box_extents(lab.route, box.corners())
    assert len(ext) == 1
    assert (ext[0].lat_lo, ext[0].lat_hi) == pytest.approx((0.0, 0.4))


def test_box_beside_the_corridor_is_not_ca_and_ca_outranks_turns():
    side = Box(6.0, 0.75, 0.4, 0.4, 0.0, 0.5)           # lateral [0.55, 0.95] > 0.45
    lab = TaskLabeler(route((0, 0), (12, 0)), None, [side])
    assert lab.blocking_boxes == ()
    assert lab.label_at(5.0) == 'ST'
    before_turn = Box(7.5, 0.0, 0.4, 0.4, 0.0, 0.5)
    lab = TaskLabeler(route((1, 0), (10, 0), (10, 9)), GRAPH, [before_turn])
    # The box spans s in [6.3, 6.7], inside the turn's window [6, 10].
    assert lab.label_at(7.0) == 'CA'
    assert lab.label_at(9.8) == 'LT'


def test_out_and_back_route_meets_the_box_twice():
    box = Box(5.0, 0.1, 0.4, 0.4, 0.0, 0.5)
    lab = TaskLabeler(route((0, 0.2), (8, 0.2), (8, -0.2), (0, -0.2)), None, [box])
    assert len(lab.blocking_boxes) == 2
    assert lab.label_at(4.0) == 'CA'            # outbound, 1 m before the box
    assert lab.label_at(8.4 + 2.0) == 'CA'      # on the way back, 1 m before it again
    assert lab.label_at(8.4 + 3.9) == 'ST'      # 0.7 m past its far edge (s = 11.6)


def test_label_from_pose_uses_the_anchor():
    lab = TaskLabeler(route((1, 0), (10, 0), (10, 9)), GRAPH)
    assert lab.label((8.0, 0.3, 0.0)) == 'LT'
    assert lab.label((3.0, -0.3)) == 'ST'


def test_config_validation():
    with pytest.raises(ValueError, match='turn_min_deg'):
        TaskLabelConfig(turn_min_deg=0)
    with pytest.raises(ValueError, match='ca_half_width_m'):
        TaskLabelConfig(ca_half_width_m=0)
    with pytest.raises(ValueError, match='intersection_min_degree'):
        TaskLabelConfig(intersection_min_degree=2)


@pytest.mark.parametrize('world', ['heldout', 'env1', 'env2'])
def test_every_shipped_scenario_passes_through_its_task(world):
    for sc in load_scenarios(world):
        lab = TaskLabeler(sc.route, sc.world.road_graph(), sc.world.boxes)
        seen = set(labels(lab, np.arange(0.0, sc.goal_s, 0.05)))
        assert sc.task in seen, (sc.name, seen)
        # Only the scenario's task and plain corridor driving: the scenarios are clean.
        assert seen <= {sc.task, 'ST'}, (sc.name, seen)

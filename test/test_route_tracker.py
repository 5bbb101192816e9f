"""Route tracker (goal snapping, replanning, forward anchor) and the map/graph file round trips."""
import numpy as np
import pytest

from monet_ros.navigation import map_files
from monet_ros.navigation.road_graph import RoadGraph
from monet_ros.navigation.route_tracker import GoalRejected, RouteTracker, RouteTrackerConfig

# A T: (0,0) - (10,0) - (20,0) along x, and (10,0) - (10,10) up; node 4 is unreachable.
NODES = [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0), (10.0, 10.0), (50.0, 50.0)]
EDGES = [(0, 1), (1, 2), (1, 3)]


def _tracker(**cfg):
    return RouteTracker(RoadGraph(NODES, EDGES), config=RouteTrackerConfig(**cfg))


def test_goal_snaps_to_nearest_node_and_plans_on_next_pose():
    """A goal near node 3 snaps to it; the route is planned from the next pose."""
    t = _tracker()
    assert t.set_goal((10.5, 9.0)) == (3, pytest.approx(np.hypot(0.5, 1.0)))
    assert t.route is None
    state = t.update((2.0, 0.0, 0.0))
    assert state.replanned and t.route.node_path == (1, 3) and t.goal == 3
    assert state.route.length == pytest.approx(8.0 + 10.0)
    assert state.anchor_s == pytest.approx(0.0) and t.replans == 1


def test_goal_off_graph_is_refused_and_route_kept():
    """A goal beyond the tolerance raises GoalRejected; the previous goal and route stay."""
    t = _tracker(goal_tolerance_m=2.0)
    t.set_goal((20.0, 0.5))
    t.update((1.0, 0.0, 0.0))
    route = t.route
    with pytest.raises(GoalRejected, match='nearest road-graph node'):
        t.set_goal((30.0, 30.0))
    state = t.update((1.5, 0.0, 0.0))
    assert state.route is route and t.goal == 2 and not state.replanned


def test_unreachable_goal_keeps_previous_route():
    """A goal node on no edge of the pose's component cannot be planned: the old route stays."""
    t = _tracker()
    t.set_goal((20.0, 0.0))
    t.update((1.0, 0.0, 0.0))
    t.set_goal((50.0, 50.5))
    with pytest.raises(GoalRejected, match='cannot plan'):
        t.update((1.2, 0.0, 0.0))
    state = t.update((1.4, 0.0, 0.0))
    assert t.goal == 2 and state.route.node_path[-1] == 2


def test_goal_change_replans_and_same_goal_does_not():
    """A new goal replans once; re-sending the active goal changes nothing."""
    t = _tracker()
    t.set_goal((20.0, 0.0))
    t.update((1.0, 0.0, 0.0))
    t.set_goal((20.0, 0.2))
    assert not t.update((1.1, 0.0, 0.0)).replanned
    t.set_goal((10.0, 10.0))
    state = t.update((1.2, 0.0, 0.0))
    assert state.replanned and t.goal == 3 and t.replans == 2


def test_anchor_moves_forward_and_off_route_replans():
    """The anchor follows the pose; a pose far off the route triggers a replan from there."""
    t = _tracker(replan_distance_m=1.0)
    t.set_goal((20.0, 0.0))
    s = [t.update((x, 0.1, 0.0)).anchor_s for x in np.arange(1.0, 6.0, 0.5)]
    assert np.all(np.diff(s) > 0) and s[-1] == pytest.approx(4.5)
    state = t.update((10.0, 5.0, 1.57))   # relocalised onto the branch to node 3
    assert state.replanned and state.anchor_distance < 1e-9
    assert t.route.node_path[0] in (1, 3)


def test_bad_pose_and_goal_values():
    """Non-finite poses and goals are errors, not silent NaN maps."""
    t = _tracker()
    with pytest.raises(GoalRejected):
        t.set_goal((float('nan'), 0.0))
    with pytest.raises(ValueError):
        t.update((0.0, float('inf'), 0.0))


def test_map_file_round_trip(tmp_path):
    """An occupancy grid saved as .npy + YAML loads back with the same origin and resolution."""
    grid = np.zeros((20, 30), np.int8)
    grid[0, :] = grid[-1, :] = 100
    path = map_files.save_occupancy_map(tmp_path / 'm.yaml', grid, resolution=0.1,
                                        origin=(-1.0, 2.0))
    occ = map_files.load_occupancy_map(path)
    assert occ.shape == (20, 30) and occ.resolution == 0.1
    assert occ.origin.tolist() == [-1.0, 2.0] and occ.occupied[0].all()
    assert not occ.occupied[5].any()


def test_map_file_errors_name_the_file(tmp_path):
    """Missing YAML, missing grid, bad origin: each a MapFileError naming the file."""
    with pytest.raises(map_files.MapFileError, match='nope.yaml'):
        map_files.load_occupancy_map(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('grid: missing.npy\nresolution: 0.05\norigin: [0, 0]\n')
    with pytest.raises(map_files.MapFileError, match='missing.npy'):
        map_files.load_occupancy_map(bad)
    np.save(tmp_path / 'g.npy', np.ones((4, 4), np.int8))
    bad.write_text('grid: g.npy\nresolution: 0.05\norigin: [0, 0, 0.5]\n')
    with pytest.raises(map_files.MapFileError, match='rotated'):
        map_files.load_occupancy_map(bad)


def test_graph_file_round_trip_and_errors(tmp_path):
    """A road graph saved to YAML loads back equal; bad edges name the file."""
    g = RoadGraph(NODES, EDGES)
    path = map_files.save_road_graph(tmp_path / 'g.yaml', g)
    back = map_files.load_road_graph(path)
    assert np.array_equal(back.nodes, g.nodes) and np.array_equal(back.edges, g.edges)
    path.write_text('nodes: [[0, 0], [1, 0]]\nedges: [[0, 5]]\n')
    with pytest.raises(map_files.MapFileError, match='g.yaml'):
        map_files.load_road_graph(path)

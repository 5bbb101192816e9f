"""Road graph: edge lengths, Dijkstra, projection onto edges, routes and their look-ahead."""
import numpy as np
import pytest

from monet_ros.navigation.road_graph import LOOKAHEAD_M, RoadGraph, Route


def grid_graph():
    """A 3x2 ladder, 10 m squares, with one long diagonal and an isolated node (6).

        3 --- 4 --- 5
        |     |     |
        0 --- 1 --- 2        6 (no edges)
    """
    nodes = [(0, 0), (10, 0), (20, 0), (0, 10), (10, 10), (20, 10), (50, 50)]
    edges = [(0, 1), (1, 2), (3, 4), (4, 5), (0, 3), (1, 4), (2, 5), (1, 0)]
    return RoadGraph(np.array(nodes, dtype=float), edges)


def test_edges_deduplicated_and_lengths():
    """(1, 0) repeats (0, 1); edge lengths are Euclidean."""
    g = grid_graph()
    assert g.num_nodes == 7 and g.num_edges == 7
    assert np.allclose(g.edge_lengths, 10.0)
    diag = RoadGraph(np.array([[0.0, 0.0], [3.0, 4.0]]), [(0, 1)])
    assert diag.edge_lengths[0] == pytest.approx(5.0)
    assert sorted(diag.neighbours(0)) == [(1, 5.0)]


def test_dijkstra_known_answers():
    """Distances and a shortest path on the ladder; the isolated node is unreachable."""
    g = grid_graph()
    dist, _ = g.distances_from(0)
    assert dist[:6] == pytest.approx([0, 10, 20, 10, 20, 30])
    assert np.isinf(dist[6])
    path, length = g.shortest_path(0, 5)
    assert length == pytest.approx(30.0)
    assert path[0] == 0 and path[-1] == 5 and len(path) == 4
    # Every step of the path is an edge.
    edges = {tuple(sorted(e)) for e in g.edges.tolist()}
    assert all(tuple(sorted(p)) in edges for p in zip(path, path[1:]))


def test_dijkstra_takes_the_shorter_detour():
    """A long direct edge loses to a shorter two-edge path."""
    nodes = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 1.0]])
    g = RoadGraph(nodes, [(0, 1), (0, 2), (2, 1)])
    path, length = g.shortest_path(0, 1)
    assert path == [0, 1] and length == pytest.approx(10.0)
    g2 = RoadGraph(np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 0.1], [5.0, 40.0]]),
                   [(0, 3), (3, 1), (0, 2), (2, 1)])
    path2, length2 = g2.shortest_path(0, 1)
    assert path2 == [0, 2, 1] and length2 == pytest.approx(2 * np.hypot(5.0, 0.1))


def test_projection_onto_edges():
    """The nearest point, its edge parameter and distance, including beyond an edge's end."""
    g = grid_graph()
    proj = g.project((4.0, 1.5, 0.7))
    i, j = g.edges[proj.edge]
    assert {int(i), int(j)} == {0, 1}
    assert proj.point == pytest.approx([4.0, 0.0])
    assert proj.distance == pytest.approx(1.5)
    expected_t = 0.4 if int(i) == 0 else 0.6
    assert proj.t == pytest.approx(expected_t)
    beyond = g.project((25.0, -3.0))
    assert beyond.point == pytest.approx([20.0, 0.0])
    assert beyond.distance == pytest.approx(np.hypot(5.0, 3.0))


def test_route_picks_the_better_end_and_starts_at_the_projection():
    """From (8, 0.5) to node 3, via node 0 is 8 + 10 = 18 m and via node 1 is 2 + 20 = 22 m, so
    the route turns back to 0; from (8.5, 0) to node 5 it goes forward through node 1.
    """
    g = grid_graph()
    r = g.route((8.0, 0.5, 0.0), 3)
    assert r.node_path == (0, 3)
    assert r.points[0] == pytest.approx([8.0, 0.0])
    assert r.length == pytest.approx(18.0)
    r2 = g.route((8.5, 0.0), 5)
    assert r2.node_path[0] == 1 and r2.node_path[-1] == 5
    assert r2.length == pytest.approx(1.5 + 20.0)
    assert r2.goal == 5


def test_route_from_a_node_and_to_its_own_edge_end():
    """A pose exactly on a node gives no zero-length segment; the goal may be an end node."""
    g = grid_graph()
    r = g.route((10.0, 0.0), 1)
    assert r.length == pytest.approx(0.0) and r.points.shape == (1, 2)
    r2 = g.route((10.0, 0.0), 4)
    assert r2.length == pytest.approx(10.0)
    assert np.all(np.diff(r2.arc_length) > 0)


def test_bad_goals_raise_clear_errors():
    """Goals that are not nodes or are unreachable raise ValueError naming the goal."""
    g = grid_graph()
    with pytest.raises(ValueError, match='not a node'):
        g.route((0.0, 0.0), 7)
    with pytest.raises(ValueError, match='not a node'):
        g.route((0.0, 0.0), -1)
    with pytest.raises(ValueError, match='node index'):
        g.route((0.0, 0.0), 2.5)
    with pytest.raises(ValueError, match='not reachable'):
        g.route((0.0, 0.0), 6)
    with pytest.raises(ValueError, match='not reachable'):
        g.shortest_path(0, 6)
    with pytest.raises(ValueError, match='pose'):
        g.route((np.nan, 0.0), 1)


def test_bad_graphs_raise():
    """Malformed nodes and edges are refused with the reason."""
    with pytest.raises(ValueError, match=r'\(N, 2\)'):
        RoadGraph(np.zeros((3, 3)), [])
    with pytest.raises(ValueError, match='outside'):
        RoadGraph(np.zeros((2, 2)), [(0, 2)])
    with pytest.raises(ValueError, match='itself'):
        RoadGraph(np.zeros((2, 2)), [(1, 1)])
    with pytest.raises(ValueError, match='no edges'):
        RoadGraph(np.zeros((2, 2)), []).project((0.0, 0.0))


def test_route_arc_length_nearest_and_lookahead():
    """An L route: arc length, the anchored nearest point, and the 25 m look-ahead portion."""
    r = Route(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 30.0]]))
    assert r.length == pytest.approx(40.0)
    assert r.point_at(12.0) == pytest.approx([10.0, 2.0])
    near = r.nearest((4.0, -1.0, 3.0))
    assert near.s == pytest.approx(4.0) and near.point == pytest.approx([4.0, 0.0])
    assert near.distance == pytest.approx(1.0)
    ahead = r.lookahead((4.0, -1.0))
    # Anchored at the nearest point on the path, not at the raw pose.
    assert ahead[0] == pytest.approx([4.0, 0.0])
    assert ahead[-1] == pytest.approx([10.0, 19.0])
    assert np.sum(np.hypot(*np.diff(ahead, axis=0).T)) == pytest.approx(LOOKAHEAD_M)
    # Near the end, the look-ahead stops at the goal.
    tail = r.lookahead((9.0, 28.0), 25.0)
    assert tail[-1] == pytest.approx([10.0, 30.0])
    assert r.remaining((9.0, 28.0)) == pytest.approx(2.0)
    back = r.lookahead((4.0, 0.0), 1.0, behind=2.0)
    assert back[0] == pytest.approx([2.0, 0.0]) and back[-1] == pytest.approx([5.0, 0.0])


def test_route_window_keeps_the_anchor_on_the_right_leg():
    """An out-and-back route: the window picks the return leg the global search would miss."""
    r = Route(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.2], [0.0, 0.2]]))
    assert r.nearest((3.0, 0.05)).s == pytest.approx(3.0)
    assert r.nearest((3.0, 0.05), s_min=10.0).s == pytest.approx(10.2 + 7.0)
    with pytest.raises(ValueError, match='empty'):
        r.nearest((0.0, 0.0), s_min=5.0, s_max=4.0)

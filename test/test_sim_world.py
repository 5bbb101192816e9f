"""World building: road graphs of known layouts, validation, boxes, grids, shipped worlds."""
from collections import deque

import numpy as np
import pytest
from scipy import ndimage

from monet_ros.sim import world as world_mod
from monet_ros.sim.geometry import BOX, Footprint, WALL
from monet_ros.sim.world import load_world, World, WorldError

SHIPPED = ['env1', 'env2', 'heldout']


def corridor(name, start, end, width=2.0):
    return {'name': name, 'start': list(start), 'end': list(end), 'width': width}


def make(corridors, **extra):
    return World({'name': 'test', 'corridors': corridors, **extra})


def _graph_set(w):
    # Edges as sets of node coordinates, independent of node numbering.
    nodes = [tuple(np.round(p, 6)) for p in w.graph_nodes]
    return set(nodes), {frozenset((nodes[i], nodes[j])) for i, j in w.graph_edges}


def _connected(n, edges):
    adj = {i: [] for i in range(n)}
    for i, j in edges:
        adj[i].append(j)
        adj[j].append(i)
    seen = {0}
    queue = deque([0])
    while queue:
        for j in adj[queue.popleft()]:
            if j not in seen:
                seen.add(j)
                queue.append(j)
    return len(seen) == n


def test_straight_corridor_has_two_nodes_one_edge_and_four_walls():
    w = make([corridor('c', (0, 0), (10, 0), 2.0)])
    nodes, edges = _graph_set(w)
    assert nodes == {(0.0, 0.0), (10.0, 0.0)}
    assert edges == {frozenset({(0.0, 0.0), (10.0, 0.0)})}
    # Dead ends extend by half the width so end nodes have clearance.
    assert w.bounds == pytest.approx((-1.0, -1.0, 11.0, 1.0))
    starts, ends = w.wall_segments
    assert len(starts) == 4
    assert np.all(w.segments.kinds == WALL)


def test_plus_t_and_corner_graphs():
    plus = make([corridor('h', (0, 0), (10, 0)), corridor('v', (5, -5), (5, 5))])
    nodes, edges = _graph_set(plus)
    assert len(nodes) == 5 and len(edges) == 4
    assert all(frozenset({(5.0, 0.0), n}) in edges for n in nodes - {(5.0, 0.0)})
    # Four-way crossing: 12 wall segments.
    assert len(plus.wall_segments[0]) == 12

    tee = make([corridor('h', (0, 0), (10, 0)), corridor('v', (5, 0), (5, 6))])
    nodes, edges = _graph_set(tee)
    assert nodes == {(0.0, 0.0), (5.0, 0.0), (10.0, 0.0), (5.0, 6.0)}
    assert len(edges) == 3
    # The branch stops on the through corridor's centreline: no wall pokes into it.
    assert tee.bounds == pytest.approx((-1.0, -1.0, 11.0, 7.0))
    assert len(tee.wall_segments[0]) == 8

    corner = make([corridor('h', (0, 0), (10, 0)), corridor('v', (10, 0), (10, 8))])
    nodes, edges = _graph_set(corner)
    assert len(nodes) == 3 and len(edges) == 2
    assert len(corner.wall_segments[0]) == 6
    assert corner.bounds == pytest.approx((-1.0, -1.0, 11.0, 9.0))


@pytest.mark.parametrize('corridors, message', [
    ([corridor('d', (0, 0), (5, 5))], 'axis-aligned'),
    ([corridor('h', (0, 0), (10, 0)), corridor('v', (5, 0.5), (5, 6))], 'not on its centreline'),
    ([corridor('a', (0, 0), (10, 0)), corridor('b', (5, 0), (15, 0))], 'overlap'),
    ([corridor('a', (0, 0), (10, 0)), corridor('b', (0, 10), (10, 10))], 'connected'),
    ([corridor('a', (0, 0), (10, 0)), corridor('a', (10, 0), (10, 5))], 'unique'),
    ([corridor('a', (0, 0), (0, 0))], 'coincide'),
])
def test_invalid_layouts_are_rejected_with_a_reason(corridors, message):
    with pytest.raises(WorldError, match=message):
        make(corridors)


def test_bad_spawn_areas_and_names_are_rejected():
    c = [corridor('c', (0, 0), (10, 0))]
    with pytest.raises(WorldError, match='spawn'):
        make(c, spawns=[{'name': 's', 'x': 5.0, 'y': 0.9, 'yaw_deg': 0}])
    with pytest.raises(WorldError, match='unknown corridor'):
        make(c, obstacle_areas=[{'corridor': 'nope', 'along': [1, 2], 'count': [1, 1]}])
    with pytest.raises(WorldError, match='too short'):
        make(c, obstacle_areas=[{'corridor': 'c', 'along': [4, 5], 'count': [3, 3]}])
    with pytest.raises(WorldError, match='unknown key'):
        make(c, colour='red')
    with pytest.raises(WorldError, match='unknown world'):
        load_world('no_such_world')


def test_collision_test_against_walls_and_boxes():
    w = make([corridor('c', (0, 0), (20, 0), 2.0)],
             obstacle_areas=[{'corridor': 'c', 'along': [10, 10], 'count': [1, 1]}],
             obstacles={'size_min': [0.4, 0.4], 'size_max': [0.4, 0.4], 'yaw_max_deg': 0.0})
    fp = Footprint(length=0.5, width=0.3, rear_overhang=0.1)
    box = w.boxes[0]
    assert box.x == pytest.approx(10.0)
    assert not w.collides((3.0, 0.0, 0.0), fp)
    # Half width 1.0, car half width 0.15: touching at y = 0.85.
    assert not w.collides((3.0, 0.84, 0.0), fp)
    assert w.collides((3.0, 0.86, 0.0), fp)
    # Turned across the corridor the car is 0.5 m long: still fits in 2 m.
    assert not w.collides((3.0, -0.05, np.pi / 2), fp)
    # Nose into the box, and the box wholly under the car (box smaller than the footprint).
    assert w.collides((box.x - 0.5, box.y, 0.0), fp)
    big = Footprint(length=1.0, width=0.9, rear_overhang=0.5)
    assert w.collides((box.x, box.y, 0.0), big)
    # Entirely outside free space.
    assert w.collides((3.0, 5.0, 0.0), fp)
    assert np.sum(w.segments.kinds == BOX) == 4


def test_occupancy_grid_matches_free_space_queries():
    w = load_world('heldout', seed=3)
    grid = w.occupancy_grid(resolution=0.05)
    assert grid.resolution == 0.05
    xs, ys = grid.cell_centers()
    rng = np.random.default_rng(0)
    rows = rng.integers(0, grid.shape[0], 4000)
    cols = rng.integers(0, grid.shape[1], 4000)
    pts = np.stack([xs[cols], ys[rows]], axis=1)
    assert np.array_equal(grid.occupied[rows, cols], ~w.is_free(pts))
    # Every box's centre cell is occupied, the padding border is occupied.
    for b in w.boxes:
        r, c = grid.world_to_cell([[b.x, b.y]])
        assert grid.occupied[r[0], c[0]]
    assert grid.occupied[0].all() and grid.occupied[:, -1].all()
    # A 10 x 2 m straight corridor (plus 1 m dead-end clearance each end): 12 x 2 m free.
    straight = make([corridor('c', (0, 0), (10, 0), 2.0)]).occupancy_grid(resolution=0.1)
    assert np.sum(~straight.occupied) == 120 * 20
    assert straight.data.dtype == np.int8 and set(np.unique(straight.data)) == {0, 100}


def test_boxes_are_seeded():
    a = load_world('env1', seed=11)
    b = load_world('env1', seed=11)
    c = load_world('env1', seed=12)
    assert a.boxes == b.boxes
    assert np.array_equal(a.segments.starts, b.segments.starts)
    assert a.boxes != c.boxes
    assert len(load_world('env1', seed=5, overrides={'obstacles': {'total': 0}}).boxes) == 0
    assert len(load_world('env1', seed=5, overrides={'obstacles': {'total': 7}}).boxes) == 7


def _edge_passable(w, grid, passable, edge_index):
    # Nodes of this edge must be joined through passable cells inside the edge's own corridor
    # strip (another route around a blocked corridor does not count).
    i, j = w.graph_edges[edge_index]
    rx0, ry0, rx1, ry1 = w.corridor_rects[w.edge_corridors[edge_index]]
    a, b = w.graph_nodes[i], w.graph_nodes[j]
    x0, x1 = (min(a[0], b[0]), max(a[0], b[0])) if a[1] == b[1] else (rx0, rx1)
    y0, y1 = (min(a[1], b[1]), max(a[1], b[1])) if a[0] == b[0] else (ry0, ry1)
    (r0, r1), (c0, c1) = grid.world_to_cell([[x0, y0], [x1, y1]])
    window = passable[r0:r1 + 1, c0:c1 + 1]
    labels, _ = ndimage.label(window)
    (ra, rb), (ca, cb) = grid.world_to_cell([a, b])
    la, lb = labels[ra - r0, ca - c0], labels[rb - r0, cb - c0]
    return la != 0 and la == lb


@pytest.mark.slow
@pytest.mark.parametrize('name', SHIPPED)
def test_boxes_never_block_a_corridor(name):
    # The car (0.3 m wide) plus 0.1 m margin each side must fit along every edge's corridor.
    clearance = 0.15 + 0.1
    for seed, total in ((0, None), (1, None), (2, 12)):
        overrides = {'obstacles': {'total': total}} if total else None
        w = load_world(name, seed=seed, overrides=overrides)
        assert len(w.boxes) > 0
        grid = w.occupancy_grid(resolution=0.05)
        passable = ndimage.distance_transform_edt(~grid.occupied) * grid.resolution > clearance
        blocked = [e for e in range(len(w.graph_edges))
                   if not _edge_passable(w, grid, passable, e)]
        assert not blocked, f'{name} seed {seed}: edges {blocked} blocked'


def test_blocking_detector_can_fail():
    # Same check on a corridor with a wall-to-wall box: must report the edge blocked.
    w = make([corridor('c', (0, 0), (10, 0), 2.0)])
    grid = w.occupancy_grid(resolution=0.05)
    occupied = grid.occupied.copy()
    (r0, r1), (c0, _) = grid.world_to_cell([[5.0, -1.0], [5.0, 1.0]])
    occupied[r0:r1 + 1, c0:c0 + 10] = True
    passable = ndimage.distance_transform_edt(~occupied) * grid.resolution > 0.25
    assert not _edge_passable(w, grid, passable, 0)


@pytest.mark.parametrize('name', SHIPPED)
def test_shipped_world_is_valid(name):
    w = load_world(name, seed=0)
    empty = load_world(name, overrides={'obstacles': {'total': 0}})
    assert name in world_mod.available_worlds()
    assert w.name == name
    assert _connected(len(w.graph_nodes), w.graph_edges)
    assert len(set(w.graph_edges)) == len(w.graph_edges)
    assert np.all(w.is_free(w.graph_nodes))
    # Every edge runs along a free centreline (sampled every 0.1 m, before boxes).
    for i, j in empty.graph_edges:
        a, b = empty.graph_nodes[i], empty.graph_nodes[j]
        assert np.all(empty.is_free([a + t * (b - a) for t in np.linspace(0, 1, 200)]))
    widths = [c.width for c in w.description.corridors]
    assert min(widths) >= 1.5 and max(widths) <= 3.0
    assert len(w.spawns) >= 3
    for spawn_name, pose in w.spawns.items():
        assert w.is_free(pose[None, :2])[0], spawn_name
        assert not w.collides(pose), spawn_name
    assert w.occupancy_grid().resolution == 0.05


def test_world_sizes_match_the_paper():
    assert load_world('env1').size == pytest.approx((71.0, 16.0), abs=0.5)
    assert load_world('env2').size == pytest.approx((88.0, 35.0), abs=0.5)
    env1 = load_world('env1')
    kinds = []
    for k in range(len(env1.graph_nodes)):
        kinds.append(sum(k in e for e in env1.graph_edges))
    # Env. 1 is the intersection-rich one: several T and four-way junctions.
    assert sum(d >= 3 for d in kinds) >= 8 and 4 in kinds


def test_road_graph_is_built_from_the_world():
    w = load_world('env1')
    graph = w.road_graph()
    assert graph.num_nodes == len(w.graph_nodes) == 16
    assert graph.num_edges == len(w.graph_edges) == 21
    distance, _ = graph.distances_from(0)
    assert np.all(np.isfinite(distance))

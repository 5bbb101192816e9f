"""The sparse road graph of the corridors, shortest paths on it, and routes to a goal node.

Pure numpy; the simulator world builds a ``RoadGraph`` and the topology-map node routes on it.
"""
from dataclasses import dataclass
import heapq

import numpy as np

# How far ahead of the anchored point the topology map shows the route (docs/model.md, Inputs).
LOOKAHEAD_M = 25.0


def _position(pose):
    """Return the (2,) float position of a pose given as (x, y) or (x, y, yaw)."""
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    if p.size not in (2, 3) or not np.all(np.isfinite(p)):
        raise ValueError(f'pose must be finite (x, y) or (x, y, yaw), got {pose!r}')
    return p[:2]


def _project_on_segments(starts, ends, point):
    """Nearest points of ``point`` on segments ``starts[k] -> ends[k]``: (t, closest, distance)."""
    seg = ends - starts  # (K, 2)
    len2 = np.einsum('ij,ij->i', seg, seg)
    # A zero-length segment projects onto its start (t = 0).
    safe = np.where(len2 > 0.0, len2, 1.0)
    t = np.clip(np.einsum('ij,ij->i', point - starts, seg) / safe, 0.0, 1.0)
    t = np.where(len2 > 0.0, t, 0.0)
    closest = starts + t[:, None] * seg  # (K, 2)
    distance = np.hypot(closest[:, 0] - point[0], closest[:, 1] - point[1])
    return t, closest, distance


@dataclass(frozen=True)
class GraphProjection:
    """Nearest point of the graph to a position: ``point = nodes[i] + t * (nodes[j] - nodes[i])``.

    ``edge`` indexes ``RoadGraph.edges`` (whose row is ``(i, j)``), ``t`` is in [0, 1].
    """

    edge: int
    t: float
    point: np.ndarray
    distance: float


@dataclass(frozen=True)
class RouteProjection:
    """Nearest point of a route to a position: arc length ``s``, the point, its distance."""

    s: float
    point: np.ndarray
    distance: float
    segment: int


class RoadGraph:
    """An undirected graph of road centre lines: nodes in metres, straight edges between them."""

    def __init__(self, nodes, edges):
        nodes = np.asarray(nodes, dtype=np.float64)
        if nodes.ndim != 2 or nodes.shape[1] != 2 or nodes.shape[0] == 0:
            raise ValueError(f'nodes must be an (N, 2) array of metres, got shape {nodes.shape}')
        if not np.all(np.isfinite(nodes)):
            raise ValueError('nodes must be finite')
        n = nodes.shape[0]
        seen = set()
        clean = []
        for k, edge in enumerate(edges):
            try:
                i, j = (int(v) for v in edge)
            except (TypeError, ValueError):
                raise ValueError(
                    f'edge {k} must be a pair of node indices, got {edge!r}') from None
            if not (0 <= i < n and 0 <= j < n):
                raise ValueError(f'edge {k} = ({i}, {j}) refers to a node outside 0..{n - 1}')
            if i == j:
                raise ValueError(f'edge {k} = ({i}, {j}) joins a node to itself')
            key = (min(i, j), max(i, j))
            if key in seen:
                continue  # The graph is undirected: (i, j) and (j, i) are the same road.
            seen.add(key)
            clean.append((i, j))
        self.nodes = nodes
        self.nodes.setflags(write=False)
        self.edges = np.asarray(clean, dtype=np.int64).reshape(-1, 2)
        self.edges.setflags(write=False)
        d = nodes[self.edges[:, 1]] - nodes[self.edges[:, 0]]  # (E, 2)
        self.edge_lengths = np.hypot(d[:, 0], d[:, 1])
        self.edge_lengths.setflags(write=False)
        self._neighbours = [[] for _ in range(n)]
        for (i, j), length in zip(self.edges.tolist(), self.edge_lengths.tolist()):
            self._neighbours[i].append((j, length))
            self._neighbours[j].append((i, length))

    @property
    def num_nodes(self):
        """Number of nodes."""
        return self.nodes.shape[0]

    @property
    def num_edges(self):
        """Number of (deduplicated, undirected) edges."""
        return self.edges.shape[0]

    def neighbours(self, node):
        """Return ``[(neighbour, edge_length), ...]`` of ``node``."""
        return list(self._neighbours[self._check_node(node)])

    def _check_node(self, node):
        if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, np.integer)):
            raise ValueError(f'goal/start must be a node index (int), got {node!r}')
        node = int(node)
        if not 0 <= node < self.num_nodes:
            raise ValueError(f'node {node} is not a node of the road graph '
                             f'(valid: 0..{self.num_nodes - 1})')
        return node

    def distances_from(self, source):
        """Dijkstra from ``source``: (distance (N,) with inf if unreachable, predecessor (N,)).

        The graph is undirected, so these are also the distances *to* ``source``, and following
        ``predecessor`` from any node walks the shortest path towards ``source`` (-1 at the end).
        """
        source = self._check_node(source)
        dist = np.full(self.num_nodes, np.inf)
        pred = np.full(self.num_nodes, -1, dtype=np.int64)
        dist[source] = 0.0
        heap = [(0.0, source)]
        done = np.zeros(self.num_nodes, dtype=bool)
        while heap:
            d, u = heapq.heappop(heap)
            if done[u]:
                continue
            done[u] = True
            for v, length in self._neighbours[u]:
                nd = d + length
                if nd < dist[v]:
                    dist[v] = nd
                    pred[v] = u
                    heapq.heappush(heap, (nd, v))
        return dist, pred

    def shortest_path(self, start, goal):
        """Return ``(node_indices, length)`` of a shortest path; ValueError if unreachable."""
        start = self._check_node(start)
        goal = self._check_node(goal)
        dist, pred = self.distances_from(goal)
        if not np.isfinite(dist[start]):
            raise ValueError(f'goal node {goal} is not reachable from node {start}')
        return self._walk(start, pred), float(dist[start])

    @staticmethod
    def _walk(node, pred):
        path = [int(node)]
        while pred[path[-1]] >= 0:
            path.append(int(pred[path[-1]]))
        return path

    def project(self, position):
        """Nearest point of any edge to ``position`` ((x, y) or a pose): a GraphProjection."""
        if self.num_edges == 0:
            raise ValueError('the road graph has no edges to project onto')
        p = _position(position)
        t, closest, distance = _project_on_segments(
            self.nodes[self.edges[:, 0]], self.nodes[self.edges[:, 1]], p)
        k = int(np.argmin(distance))
        return GraphProjection(edge=k, t=float(t[k]), point=closest[k].copy(),
                               distance=float(distance[k]))

    def route(self, pose, goal):
        """Return the Route from ``pose`` to node ``goal``.

        The pose is projected onto its nearest edge; the route goes from that point to the end of
        the edge with the shorter total length, then along the graph's shortest path. Raises
        ValueError if ``goal`` is not a node or cannot be reached from the pose's edge.
        """
        goal = self._check_node(goal)
        proj = self.project(pose)
        dist, pred = self.distances_from(goal)
        i, j = (int(v) for v in self.edges[proj.edge])
        length = self.edge_lengths[proj.edge]
        via_i = proj.t * length + dist[i]
        via_j = (1.0 - proj.t) * length + dist[j]
        if not (np.isfinite(via_i) or np.isfinite(via_j)):
            raise ValueError(f'goal node {goal} is not reachable from the edge ({i}, {j}) '
                             f'nearest to the pose')
        first = i if via_i <= via_j else j
        node_path = self._walk(first, pred)
        points = np.vstack([proj.point[None, :], self.nodes[node_path]])  # (1 + P, 2)
        return Route(points, node_path=tuple(node_path), goal=goal)


class Route:
    """A polyline with arc-length parametrisation ``s`` from 0 at its first point to ``length``."""

    def __init__(self, points, *, node_path=(), goal=None):
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] == 0:
            raise ValueError(f'route points must be an (M, 2) array, got shape {points.shape}')
        if not np.all(np.isfinite(points)):
            raise ValueError('route points must be finite')
        # Drop repeated points so every segment has a length (the pose may sit on a node).
        step = np.hypot(*np.diff(points, axis=0).T)
        keep = np.concatenate([[True], step > 1e-9])
        self.points = points[keep]
        self.points.setflags(write=False)
        self.arc_length = np.concatenate([[0.0], np.cumsum(step[step > 1e-9])])
        self.arc_length.setflags(write=False)
        self.node_path = tuple(int(v) for v in node_path)
        self.goal = None if goal is None else int(goal)

    @property
    def length(self):
        """Total arc length in metres."""
        return float(self.arc_length[-1])

    def point_at(self, s):
        """Point at arc length ``s`` (clamped to [0, length])."""
        s = min(max(float(s), 0.0), self.length)
        return np.array([np.interp(s, self.arc_length, self.points[:, 0]),
                         np.interp(s, self.arc_length, self.points[:, 1])])

    def nearest(self, pose, *, s_min=None, s_max=None):
        """Nearest point of the route (optionally of its part in [s_min, s_max]) to ``pose``.

        The window lets a caller keep the anchor moving forward on a route that passes near
        itself (a loop or an out-and-back corridor).
        """
        p = _position(pose)
        if self.points.shape[0] == 1:
            d = float(np.hypot(*(self.points[0] - p)))
            return RouteProjection(s=0.0, point=self.points[0].copy(), distance=d, segment=0)
        lo = 0.0 if s_min is None else max(0.0, float(s_min))
        hi = self.length if s_max is None else min(self.length, float(s_max))
        if hi < lo:
            raise ValueError(f'empty route window [{s_min}, {s_max}]')
        part = self.between(lo, hi)
        if part.shape[0] == 1:
            d = float(np.hypot(*(part[0] - p)))
            seg = int(np.searchsorted(self.arc_length, lo, side='right')) - 1
            return RouteProjection(s=lo, point=part[0].copy(), distance=d,
                                   segment=min(max(seg, 0), len(self.arc_length) - 2))
        t, closest, distance = _project_on_segments(part[:-1], part[1:], p)
        k = int(np.argmin(distance))
        s_part = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(part, axis=0).T))])
        s = lo + s_part[k] + t[k] * (s_part[k + 1] - s_part[k])
        seg = int(np.searchsorted(self.arc_length, s, side='right')) - 1
        return RouteProjection(s=float(s), point=closest[k].copy(), distance=float(distance[k]),
                               segment=min(max(seg, 0), len(self.arc_length) - 2))

    def between(self, s0, s1):
        """Return the polyline from arc length ``s0`` to ``s1`` (clamped): (K, 2), K >= 1."""
        s0 = min(max(float(s0), 0.0), self.length)
        s1 = min(max(float(s1), 0.0), self.length)
        if s1 < s0:
            raise ValueError(f'between({s0}, {s1}): the end comes before the start')
        inner = self.points[(self.arc_length > s0) & (self.arc_length < s1)]
        ends = [self.point_at(s0)[None, :]]
        if s1 > s0:
            ends = [ends[0], inner, self.point_at(s1)[None, :]]
        return np.vstack(ends)

    def lookahead(self, pose, distance=LOOKAHEAD_M, *, behind=0.0, s_min=None, s_max=None):
        """Return the route ahead of ``pose``'s anchor, up to ``distance`` metres: (K, 2).

        The anchor is the route point nearest to ``pose``; the polyline starts ``behind`` metres
        before it (at the anchor itself when ``behind`` is 0).
        """
        if distance < 0 or behind < 0:
            raise ValueError('lookahead distance and behind must be >= 0')
        anchor = self.nearest(pose, s_min=s_min, s_max=s_max)
        return self.between(anchor.s - behind, anchor.s + distance)

    def remaining(self, pose):
        """Arc length left from the anchor of ``pose`` to the end (the goal)."""
        return self.length - self.nearest(pose).s

    def __repr__(self):
        return (f'Route(goal={self.goal}, nodes={list(self.node_path)}, '
                f'length={self.length:.2f} m)')

"""Topology-map renderer on known poses: ego placement, heading-up geometry, route colouring."""
import pathlib

import numpy as np
import pytest

from monet_ros import configio
from monet_ros.navigation.road_graph import RoadGraph
from monet_ros.navigation.topology_map import (ego_pixel, render_topology_map, to_model_input,
                                               TopologyMapConfig, world_to_canvas)

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = TopologyMapConfig()
EGO_ROW, EGO_COL = ego_pixel(CFG)


def is_white(px):
    return np.all(px >= 200, axis=-1)


def is_red(px):
    return (px[..., 0] >= 200) & (px[..., 1] <= 60) & (px[..., 2] <= 60)


def is_green(px):
    return (px[..., 1] >= 200) & (px[..., 0] <= 60) & (px[..., 2] <= 60)


def crossroads():
    """Centre node 1 at (3, 0); arms west (0), east (2), north = left of +x (3), south (4)."""
    nodes = np.array([[-5.0, 0.0], [3.0, 0.0], [10.0, 0.0], [3.0, 6.0], [3.0, -6.0]])
    return RoadGraph(nodes, [(0, 1), (1, 2), (1, 3), (1, 4)])


def test_ego_pixel_is_where_expected_and_green():
    """Defaults: 100x100 canvas, ego at canvas (59.5, 49.5) -> output (37.9, 31.5)."""
    assert CFG.canvas_shape == (100, 100)
    assert (EGO_ROW, EGO_COL) == pytest.approx((37.9, 31.5))
    img = render_topology_map((0.0, 0.0, 0.0), RoadGraph(np.zeros((1, 2)), []), None, CFG)
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    assert np.all(is_green(img[38, 31:33]))
    green = np.argwhere(is_green(img))
    assert green.mean(axis=0) == pytest.approx((EGO_ROW, EGO_COL), abs=0.6)
    # Nothing else is drawn on an empty graph.
    assert not np.any(img[:30]) and not np.any(img[46:])


def test_road_straight_ahead_is_a_vertical_line_red_from_the_anchor():
    """A road along the heading: white above and below the ego; with a route, red above only."""
    g = RoadGraph(np.array([[-20.0, 5.0], [20.0, 5.0]]), [(0, 1)])
    pose = (2.0, 5.0, 0.0)
    col = int(round(EGO_COL))
    plain = render_topology_map(pose, g, None, CFG)
    assert np.all(is_white(plain[0:34, col])) and np.all(is_white(plain[42:, col]))
    assert not np.any(plain[:, :20]) and not np.any(plain[:, 44:])
    routed = render_topology_map(pose, g, g.route(pose, 1), CFG)
    assert np.all(is_red(routed[0:34, col]))
    # The route starts at the anchored point: behind the ego the road stays white.
    assert np.all(is_white(routed[42:, col]))
    # Heading west, the same route to node 1 is behind the car.
    back = render_topology_map((2.0, 5.0, np.pi), g, g.route(pose, 1), CFG)
    assert np.all(is_red(back[42:, col])) and np.all(is_white(back[0:34, col]))


def test_road_to_the_left_is_on_the_left_of_the_image():
    """Heading up, image x to the car's right: a road 2 m to the car's left is left of the ego."""
    for yaw in (0.0, 1.0, -2.5):
        c, s = np.cos(yaw), np.sin(yaw)
        left = np.array([-s, c])
        fwd = np.array([c, s])
        nodes = np.array([2.0 * left - 10 * fwd, 2.0 * left + 10 * fwd]) + [7.0, -3.0]
        img = render_topology_map((7.0, -3.0, yaw), RoadGraph(nodes, [(0, 1)]), None, CFG)
        white_cols = np.argwhere(is_white(img))[:, 1]
        expected = EGO_COL - 2.0 * CFG.px_per_m * 64 / 100
        assert white_cols.mean() == pytest.approx(expected, abs=0.5)


def test_left_and_right_mirror_each_other():
    """The canvas is symmetric about the ego: mirrored roads give mirrored images."""
    nodes = np.array([[-4.0, 0.0], [1.5, 0.0], [3.0, 2.5], [5.0, -1.0]])
    g = RoadGraph(nodes, [(0, 1), (1, 2), (1, 3)])
    g_mirror = RoadGraph(nodes * [1.0, -1.0], [(0, 1), (1, 2), (1, 3)])
    pose = (0.0, 0.3, 0.05)
    a = render_topology_map(pose, g, g.route(pose, 2), CFG).astype(int)
    b = render_topology_map((0.0, -0.3, -0.05), g_mirror, g_mirror.route((0.0, -0.3), 2), CFG)
    # OpenCV's anti-aliasing is not exactly mirror-symmetric: a few levels at line edges.
    diff = np.abs(a - b[:, ::-1].astype(int))
    assert diff.max() <= 16 and diff.mean() < 0.1


def test_rotating_world_and_pose_together_changes_nothing():
    """Rigid motion of the world and the pose together leaves the ego-centric image unchanged."""
    rng = np.random.default_rng(3)
    nodes = rng.uniform(-8, 8, size=(7, 2))
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (1, 5), (5, 6), (6, 2)]
    g = RoadGraph(nodes, edges)
    pose = np.array([0.5, -0.4, 0.3])
    ref = render_topology_map(pose, g, g.route(pose, 4), CFG).astype(int)
    assert np.count_nonzero(ref) > 500
    for angle, shift in ((0.7, (3.0, -2.0)), (np.pi, (100.0, 40.0)), (-2.2, (-0.3, 0.9))):
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        g2 = RoadGraph(nodes @ rot.T + shift, edges)
        pose2 = np.concatenate([rot @ pose[:2] + shift, [pose[2] + angle]])
        img = render_topology_map(pose2, g2, g2.route(pose2, 4), CFG).astype(int)
        diff = np.abs(img - ref)
        assert diff.mean() < 0.5 and np.mean(diff > 16) < 0.002


def test_route_turning_left_at_the_intersection_shows_red_going_left():
    """Crossroads 3 m ahead: the route to the left arm is red left of the ego column and red
    does not continue straight on or to the right; the right-turn route mirrors it.
    """
    g = crossroads()
    pose = (0.0, 0.0, 0.0)
    junction_row = int(round(EGO_ROW - 3.0 * 6.4))
    col = int(round(EGO_COL))
    left = render_topology_map(pose, g, g.route(pose, 3), CFG)
    red = is_red(left)
    assert np.all(red[junction_row, 2:col - 4])
    assert not np.any(red[junction_row - 3:junction_row + 4, col + 5:])
    assert not np.any(red[:junction_row - 4, col])
    assert np.all(is_white(left[:junction_row - 4, col]))
    assert np.all(is_white(left[junction_row, col + 5:62]))
    right = render_topology_map(pose, g, g.route(pose, 4), CFG)
    red_r = is_red(right)
    assert np.all(red_r[junction_row, col + 5:62])
    assert not np.any(red_r[junction_row - 3:junction_row + 4, :col - 4])


def test_anchor_view_hides_the_lateral_offset():
    """'anchor' centres the view on the route point nearest the car (authors' renderer)."""
    g = RoadGraph(np.array([[-20.0, 0.0], [20.0, 0.0]]), [(0, 1)])
    pose = (0.0, 0.6, 0.0)  # 0.6 m left of the road
    route = g.route(pose, 1)
    by_pose = render_topology_map(pose, g, route, CFG)
    anchored = render_topology_map(pose, g, route, TopologyMapConfig(view_origin='anchor'))
    shift = 0.6 * CFG.px_per_m * 64 / 100
    assert np.argwhere(is_red(by_pose))[:, 1].mean() == pytest.approx(EGO_COL + shift, abs=0.5)
    assert np.argwhere(is_red(anchored))[:, 1].mean() == pytest.approx(EGO_COL, abs=0.5)


def test_far_away_graph_and_finished_route():
    """Roads kilometres away draw nothing; a route whose goal is behind shows no red ahead."""
    g = RoadGraph(np.array([[5000.0, 0.0], [6000.0, 1.0], [0.0, 0.0], [4.0, 0.0]]),
                  [(0, 1), (2, 3)])
    img = render_topology_map((0.0, 40.0, 0.3), g, None, CFG)
    assert not np.any(img[:30]) and not np.any(img[46:])
    route = g.route((0.5, 0.0), 3)
    done = render_topology_map((4.0, 0.0, 0.0), g, route, CFG)
    assert not np.any(is_red(done[:34]))


def test_world_to_canvas_axes():
    """Forward is up, the car's left is image left, 10 px per metre."""
    row0, col0 = CFG.canvas_ego
    pts = world_to_canvas([[1.0, 0.0], [0.0, 1.0]], (0.0, 0.0), 0.0, CFG)
    assert pts[0] == pytest.approx([col0, row0 - 10.0])
    assert pts[1] == pytest.approx([col0 - 10.0, row0])
    pts = world_to_canvas([[0.0, 1.0]], (0.0, 0.0), np.pi / 2, CFG)
    assert pts[0] == pytest.approx([col0, row0 - 10.0])


def test_to_model_input():
    """uint8 HWC -> float32 CHW in [0, 1]; batches too; wrong input is refused."""
    img = np.zeros((64, 64, 3), dtype=np.uint8)
    img[1, 2] = (255, 51, 0)
    x = to_model_input(img)
    assert x.shape == (3, 64, 64) and x.dtype == np.float32
    assert x[:, 1, 2] == pytest.approx([1.0, 0.2, 0.0])
    assert to_model_input(np.stack([img, img])).shape == (2, 3, 64, 64)
    with pytest.raises(ValueError, match='uint8'):
        to_model_input(img.astype(np.float32))
    with pytest.raises(ValueError, match='H, W, 3'):
        to_model_input(np.zeros((64, 64), dtype=np.uint8))


def test_config_validation_and_yaml_defaults():
    """Bad settings fail with the field's name; config/navigation.yaml equals the defaults."""
    with pytest.raises(ValueError, match='px_per_m'):
        TopologyMapConfig(px_per_m=0.0)
    with pytest.raises(ValueError, match='route_rgb'):
        TopologyMapConfig(route_rgb=(255, 0))
    with pytest.raises(ValueError, match='view_origin'):
        TopologyMapConfig(view_origin='car')
    wide = TopologyMapConfig(ahead_m=8.0, side_m=6.0)
    assert wide.canvas_shape == (120, 120)
    assert ego_pixel(wide) == pytest.approx((80 * 64 / 120 - 0.5, 31.5))
    data = configio.load_yaml(ROOT / 'config' / 'navigation.yaml')['topology_map']
    assert configio.to_dict(configio.from_dict(TopologyMapConfig, data)) == \
        configio.to_dict(TopologyMapConfig())

"""Topology-map node contract: pose + goal -> the renderer's exact image, replans, bad goals.

The node reads only graph files: env1's road graph is given as `monet-ros export-map` writes it
(a nav2_route GeoJSON), or as the project's graph YAML.
"""
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from ros_harness import diagnostic, NodeProcess, Probe
from sensor_msgs.msg import Image

from monet_ros.navigation.map_files import load_road_graph, save_nav2_route_graph, save_road_graph
from monet_ros.navigation.topology_map import ego_pixel, render_topology_map
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim.world import load_world

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

MAP = '/topology_map'
POSE = (3.0, 1.0, 0.0)          # env1 spawn 'start', heading east along the south corridor


@pytest.fixture(scope='module')
def env1_graph(tmp_path_factory):
    """env1's road graph as `monet-ros export-map env1` writes it: (GeoJSON path, its graph)."""
    path = save_nav2_route_graph(tmp_path_factory.mktemp('maps') / 'env1_graph.geojson',
                                 load_world('env1').road_graph(), name='env1_graph')
    return path, load_road_graph(path)


def _status(probe):
    s = diagnostic(probe, 'topology_map')
    return ({}, '') if s is None else (s.values, s.message)


def _pose_msg(probe, xy_yaw):
    return conv.pose_to_msg(*xy_yaw, stamp_ns=probe.node.get_clock().now().nanoseconds)


def _map_for(probe, pub, pose, timeout=10.0):
    """Publish ``pose`` until a map with its stamp arrives; return (map pixels, stamp)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = _pose_msg(probe, pose)
        stamp = conv.stamp_to_ns(msg.header.stamp)
        pub.publish(msg)
        for _ in range(10):
            for m in probe.messages(MAP):
                if conv.stamp_to_ns(m.header.stamp) == stamp:
                    return conv.image_to_numpy(m, encoding='rgb8', height=64, width=64), m
            time.sleep(0.02)
    raise AssertionError(f'no topology map for pose {pose}')


def _map_until(probe, pub, pose, expected, timeout=15.0):
    """Publish ``pose`` until the map equals ``expected`` (a goal is handled asynchronously)."""
    deadline = time.monotonic() + timeout
    pixels, msg = _map_for(probe, pub, pose)
    while not np.array_equal(pixels, expected) and time.monotonic() < deadline:
        pixels, msg = _map_for(probe, pub, pose)
    return pixels, msg


def test_pose_and_goal_render_replan_and_reject(tmp_path):
    """Ego green, route red; a new goal replans; a goal off the graph warns and keeps the route."""
    graph = load_world('env1').road_graph()
    graph_file = save_road_graph(tmp_path / 'env1_graph.yaml', graph)
    with Probe('topomap_probe') as probe:
        probe.subscribe(Image, MAP, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        poses = probe.publisher(PoseStamped, '/localization/pose', qos.SENSOR)
        goals = probe.publisher(PoseStamped, '/route/goal', qos.LATCHED)
        # Latched goal published before the node exists: a late joiner still gets it.
        goals.publish(conv.pose_to_msg(70.2, 1.1, 0.0, stamp_ns=0))   # node 5, straight ahead
        with NodeProcess('topology_map', params={'graph_file': str(graph_file)}) as node:
            assert probe.wait_for(lambda: poses.get_subscription_count() > 0, 20.0), node.output
            expected = render_topology_map(POSE, graph, graph.route(POSE, 5))
            east, msg = _map_until(probe, poses, POSE, expected)
            assert msg.encoding == 'rgb8' and msg.header.frame_id == 'base_link'
            np.testing.assert_array_equal(east, expected)
            r, c = (int(round(v)) for v in ego_pixel())
            assert tuple(east[r, c]) == (0, 255, 0)
            ahead = east[5:30, c]                          # straight ahead: red route
            assert np.all(ahead[:, 0] > 200) and np.all(ahead[:, 1] < 60)

            # A new goal behind the car, (1, 15) via node 0: the route turns back, then north.
            goals.publish(conv.pose_to_msg(1.0, 14.0, 0.0, stamp_ns=0))  # node 6
            expected = render_topology_map(POSE, graph, graph.route(POSE, 6))
            north, _ = _map_until(probe, poses, POSE, expected)
            np.testing.assert_array_equal(north, expected)

            # Off the graph: a warning and a diagnostic; the route to node 6 stays.
            goals.publish(conv.pose_to_msg(500.0, 500.0, 0.0, stamp_ns=0))
            assert probe.wait_for(lambda: 'rejected_goals' in _status(probe)[0], 10.0)
            kept, _ = _map_for(probe, poses, POSE)
            np.testing.assert_array_equal(kept, north)
            values, message = _status(probe)
            assert 'nearest road-graph node' in message and values['goal_node'] == '6'
            assert int(values['replans']) == 2
            assert node.alive()
    assert not np.array_equal(north, east)
    assert 'nearest road-graph node' in node.output   # logged as a warning too


def test_no_goal_bad_and_stale_poses(env1_graph):
    """Without a goal the map has roads and ego only; non-finite and stale poses give no map."""
    graph_file, graph = env1_graph
    with Probe('topomap_probe') as probe:
        probe.subscribe(Image, MAP, qos.SENSOR)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        poses = probe.publisher(PoseStamped, '/localization/pose', qos.SENSOR)
        with NodeProcess('topology_map', params={'graph_file': str(graph_file)}) as node:
            assert probe.wait_for(lambda: poses.get_subscription_count() > 0, 20.0), node.output
            plain, _ = _map_for(probe, poses, POSE)
            np.testing.assert_array_equal(plain, render_topology_map(POSE, graph, None))
            assert not np.any((plain[:, :, 0] > 200) & (plain[:, :, 1] < 60))   # no red
            count = len(probe.messages(MAP))
            poses.publish(_pose_msg(probe, (float('nan'), 1.0, 0.0)))
            stale = conv.pose_to_msg(*POSE, stamp_ns=probe.node.get_clock().now().nanoseconds
                                     - 60 * 10**9)
            poses.publish(stale)
            assert probe.wait_for(lambda: {'bad_poses', 'stale_poses'}
                                  <= set(_status(probe)[0]), 10.0), node.output
            assert len(probe.messages(MAP)) == count
            assert node.alive()


def test_missing_graph_file_is_one_line(tmp_path):
    """A missing graph file fails at start-up, one line naming it."""
    missing = tmp_path / 'none.yaml'
    with NodeProcess('topology_map', params={'graph_file': str(missing)}) as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(missing) in lines[0]


def test_empty_graph_file_is_one_line():
    """Without a graph file the node does not start: one line says what to give and how."""
    with NodeProcess('topology_map') as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1, node.output
    assert 'topology_map: graph_file is empty' in lines[0]
    assert 'monet-ros export-map WORLD --out DIR' in lines[0] and 'both files' in lines[0]


def _covariance_pose_msg(probe, xy_yaw, stamp_ns=None):
    """An AMCL-like /amcl_pose message (PoseWithCovarianceStamped, frame map)."""
    plain = conv.pose_to_msg(*xy_yaw, stamp_ns=probe.node.get_clock().now().nanoseconds
                             if stamp_ns is None else stamp_ns)
    msg = PoseWithCovarianceStamped()
    msg.header = plain.header
    msg.pose.pose = plain.pose
    msg.pose.covariance = [0.01 if i in (0, 7, 35) else 0.0 for i in range(36)]
    return msg


def test_external_localiser_pose_with_covariance(env1_graph):
    """On AMCL's /amcl_pose (PoseWithCovarianceStamped, latched) the node renders maps too."""
    graph_file, graph = env1_graph
    ahead = (POSE[0] + 4.0, POSE[1], 0.0)
    with Probe('topomap_probe') as probe:
        probe.subscribe(Image, MAP, qos.SENSOR)
        amcl = probe.publisher(PoseWithCovarianceStamped, '/amcl_pose', qos.LATCHED)
        # AMCL's last pose, published before the node starts: the latched QoS delivers it.
        latched = _covariance_pose_msg(probe, POSE)
        amcl.publish(latched)
        params = {'graph_file': str(graph_file), 'pose_topic': '/amcl_pose', 'pose_qos': 'latched',
                  'pose_type': 'geometry_msgs/msg/PoseWithCovarianceStamped',
                  'max_pose_age_s': 0.0}
        with NodeProcess('topology_map', params=params) as node:
            assert probe.wait_for(
                lambda: any(m.header.stamp == latched.header.stamp
                            for m in probe.messages(MAP)), 20.0), node.output
            first = next(m for m in probe.messages(MAP)
                         if m.header.stamp == latched.header.stamp)
            np.testing.assert_array_equal(
                conv.image_to_numpy(first, encoding='rgb8', height=64, width=64),
                render_topology_map(POSE, graph, None))
            # Later poses: one map each, stamped as the pose.
            msg = _covariance_pose_msg(probe, ahead)
            amcl.publish(msg)
            assert probe.wait_for(lambda: any(m.header.stamp == msg.header.stamp
                                              for m in probe.messages(MAP)), 20.0), node.output
            m = next(m for m in probe.messages(MAP) if m.header.stamp == msg.header.stamp)
            np.testing.assert_array_equal(
                conv.image_to_numpy(m, encoding='rgb8', height=64, width=64),
                render_topology_map(ahead, graph, None))
            assert node.alive()
    assert '/amcl_pose' in node.output


def test_odometry_pose_type(env1_graph):
    """nav_msgs/Odometry in the map frame (e.g. the pose node's /localization/odometry) works."""
    graph_file, graph = env1_graph
    with Probe('topomap_probe') as probe:
        probe.subscribe(Image, MAP, qos.SENSOR)
        pub = probe.publisher(Odometry, '/localization/odometry', qos.SENSOR)
        params = {'graph_file': str(graph_file), 'pose_topic': '/localization/odometry',
                  'pose_type': 'nav_msgs/Odometry'}
        with NodeProcess('topology_map', params=params) as node:
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 20.0), node.output
            deadline = time.monotonic() + 20.0
            found = None
            while found is None and time.monotonic() < deadline:
                plain = _pose_msg(probe, POSE)
                msg = Odometry(header=plain.header, child_frame_id='base_link')
                msg.pose.pose = plain.pose
                pub.publish(msg)
                time.sleep(0.1)
                found = next((m for m in probe.messages(MAP)
                              if m.header.stamp == msg.header.stamp), None)
            assert found is not None, node.output
    np.testing.assert_array_equal(
        conv.image_to_numpy(found, encoding='rgb8', height=64, width=64),
        render_topology_map(POSE, graph, None))


def test_unknown_pose_type_is_one_line():
    """An unknown pose_type fails at start-up with one line naming it and the accepted ones."""
    with NodeProcess('topology_map', params={'pose_type': 'geometry_msgs/Pose'}) as node:
        assert node.wait(20.0) == 1
    lines = [ln for ln in node.output.splitlines() if ln.strip()]
    assert len(lines) == 1, node.output
    assert "'geometry_msgs/Pose'" in lines[0] and 'PoseWithCovarianceStamped' in lines[0]


def _path_points_yaws(msg):
    points = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses])
    yaws = np.array([conv.msg_to_pose(p)[2] for p in msg.poses])
    return points, yaws


def test_route_path_is_latched_and_republished_on_every_plan(tmp_path):
    """Each (re)planned route goes out on route/path (frame map); late joiners get the last."""
    graph = load_world('env1').road_graph()
    graph_file = save_road_graph(tmp_path / 'env1_graph.yaml', graph)
    with Probe('topomap_probe') as probe:
        probe.subscribe(Path, '/route/path', qos.LATCHED)
        probe.subscribe(Image, MAP, qos.SENSOR)
        poses = probe.publisher(PoseStamped, '/localization/pose', qos.SENSOR)
        goals = probe.publisher(PoseStamped, '/route/goal', qos.LATCHED)
        goals.publish(conv.pose_to_msg(70.2, 1.1, 0.0, stamp_ns=0))   # node 5, straight ahead
        with NodeProcess('topology_map', params={'graph_file': str(graph_file)}) as node:
            assert probe.wait_for(lambda: poses.get_subscription_count() > 0, 20.0), node.output
            stamps = []
            for _ in range(100):
                msg = _pose_msg(probe, POSE)
                stamps.append(conv.stamp_to_ns(msg.header.stamp))
                poses.publish(msg)
                if probe.wait_for(lambda: probe.messages('/route/path'), 0.1):
                    break
            paths = probe.messages('/route/path')
            assert len(paths) == 1, node.output
            first = paths[0]
            assert first.header.frame_id == 'map'
            assert conv.stamp_to_ns(first.header.stamp) in stamps   # the pose it planned from
            points, yaws = _path_points_yaws(first)
            np.testing.assert_allclose(points, graph.route(POSE, 5).points, atol=1e-9)
            np.testing.assert_allclose(yaws, 0.0, atol=1e-9)          # all along +x
            assert all(p.header.frame_id == 'map' for p in first.poses)
            # More poses on the same route: no new path.
            _map_for(probe, poses, POSE)
            assert len(probe.messages('/route/path')) == 1

            # A new goal: the route is replanned and published again.
            goals.publish(conv.pose_to_msg(1.0, 14.0, 0.0, stamp_ns=0))   # node 6
            deadline = time.monotonic() + 15.0
            while len(probe.messages('/route/path')) < 2 and time.monotonic() < deadline:
                _map_for(probe, poses, POSE)
            assert len(probe.messages('/route/path')) == 2, node.output
            second, _ = _path_points_yaws(probe.messages('/route/path')[1])
            np.testing.assert_allclose(second, graph.route(POSE, 6).points, atol=1e-9)
            # Joining late: the latched last route arrives without any new pose.
            with Probe('late_probe') as late:
                late.subscribe(Path, '/route/path', qos.LATCHED)
                assert late.wait_for(lambda: late.messages('/route/path'), 15.0)
                got, _ = _path_points_yaws(late.messages('/route/path')[0])
                np.testing.assert_allclose(got, second, atol=1e-9)
            assert node.alive()

"""Topology-map node: pose + road graph + /route/goal -> /topology_map (rgb8 64x64, ego-centric).

The road graph is a graph file, ``graph_file``: a nav2_route GeoJSON or the project's YAML
(monet_ros/navigation/map_files.py). The node knows no simulator: ``monet-ros export-map WORLD
--out DIR`` writes a simulator world's graph, and ``monet-ros up sim`` does so for the world
the sim node runs.

The goal snaps to the nearest graph node and the route is planned and tracked by
navigation.route_tracker; navigation.topology_map renders one map per pose, stamped with the
pose's stamp so the inference node can pair it with the camera frame. Every (re)planned route
goes out on route/path (nav_msgs/Path, latched, frame ``map_frame``, stamped with the pose it
was planned from; each pose faces along its segment) for the controller node.

The pose comes from the pose node (localization/pose, PoseStamped) by default, or from an
external localiser: pose_topic and pose_type name it, e.g. AMCL's amcl_pose
(PoseWithCovarianceStamped, published reliable + transient local: pose_qos latched also gets
its last pose at start-up) or an Odometry in the map frame.

When the node clock jumps back (/clock of a looped replay) the route is planned again from the
next pose, with one WARN line (nodes/clock_jump.py).

The pose input is watched (nodes/input_watch.py, input ``pose``): absent for 5 s (with
pose_qos latched only before its first message: AMCL publishes on change), published as another
type than pose_type, or refused for 5 s (``pose_refused_frame`` / ``_not_finite`` / ``_stale``)
is one ERROR line and an ERROR on /diagnostics; the goal (``goal``, optional) is watched for its
type only.
"""
from dataclasses import dataclass, field
import math
import sys

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image

from monet_ros import topics
from monet_ros.navigation.map_files import load_road_graph, MapFileError
from monet_ros.navigation.route_tracker import GoalRejected, RouteTracker, RouteTrackerConfig
from monet_ros.navigation.topology_map import render_topology_map, TopologyMapConfig
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.clock_jump import ClockJumpWatch
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.input_watch import InputWatch
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

NODE_NAME = 'topology_map'
POSE_TOPIC = topics.POSE
GOAL_TOPIC = topics.GOAL
MAP_TOPIC = topics.MAP
PATH_TOPIC = topics.PATH
# pose_type -> (message type, its geometry_msgs/Pose). Both spellings of a type name are
# accepted (geometry_msgs/PoseStamped and geometry_msgs/msg/PoseStamped).
POSE_TYPES = {
    'geometry_msgs/PoseStamped': (PoseStamped, lambda m: m.pose),
    'geometry_msgs/PoseWithCovarianceStamped': (PoseWithCovarianceStamped, lambda m: m.pose.pose),
    'nav_msgs/Odometry': (Odometry, lambda m: m.pose.pose),
}
POSE_QOS = ('sensor', 'latched')


@dataclass
class TopologyMapParams:
    """Where the road graph comes from and which frames and stamps are accepted."""

    graph_file: str = field(default='', metadata=param(
        "Road graph, required: a nav2_route GeoJSON or the project's YAML (nodes, edges); "
        "monet-ros export-map writes a simulator world's"))
    pose_topic: str = field(default=POSE_TOPIC, metadata=param(
        'Pose source: localization/pose (pose node) or an external localiser, e.g. amcl_pose '
        "(relative: in the node's namespace; /name: absolute)"))
    pose_type: str = field(default='geometry_msgs/PoseStamped', metadata=param(
        'Message type of pose_topic: geometry_msgs/PoseStamped, '
        'geometry_msgs/PoseWithCovarianceStamped or nav_msgs/Odometry'))
    pose_qos: str = field(default='sensor', metadata=param(
        'sensor: best effort, matches every publisher; latched: reliable + transient local, '
        "gets a latched publisher's last pose at start-up (AMCL) but no volatile publisher"))
    map_frame: str = field(default='map', metadata=param(
        'Frame of poses and goals (an empty frame_id is taken as this one)'))
    output_frame_id: str = field(default='base_link', metadata=param(
        'frame_id of the ego-centric topology map'))
    max_pose_age_s: float = field(default=1.0, metadata=param(
        'Poses whose stamp is further than this from the node clock are skipped (0: no check)',
        range=(0.0, 3600.0)))
    use_goal: bool = field(default=False, metadata=param(
        'Route to goal_x, goal_y from the start (a later /route/goal replaces it)'))
    goal_x: float = field(default=0.0, metadata=param('Goal x in the map frame, m'))
    goal_y: float = field(default=0.0, metadata=param('Goal y in the map frame, m'))


PARAMS = (TopologyMapParams, RouteTrackerConfig, TopologyMapConfig)


def route_to_path_msg(points, *, stamp_ns, frame_id):
    """Build a nav_msgs/Path of route ``points`` (M, 2); each pose faces along its segment."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    d = np.diff(points, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
    # The last pose keeps its segment's heading.
    yaw = np.concatenate([yaw, yaw[-1:] if len(yaw) else [0.0]])
    msg = Path()
    msg.header = conv.pose_to_msg(0.0, 0.0, 0.0, stamp_ns=stamp_ns, frame_id=frame_id).header
    msg.poses = [conv.pose_to_msg(x, y, a, stamp_ns=stamp_ns, frame_id=frame_id)
                 for (x, y), a in zip(points.tolist(), yaw.tolist())]
    return msg


class TopologyMapNode(Node):
    """Renders one topology map per pose along the route to the latest accepted goal."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, TopologyMapParams)
            tracker_cfg = declare_params(self, RouteTrackerConfig)
            self._map_cfg = declare_params(self, TopologyMapConfig)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'topology_map: parameter: {exc}') from None
        pose_msg_type, self._pose_part = self._pose_type(p)
        graph, source = self._load_graph(p)
        self._graph = graph
        self._tracker = RouteTracker(graph, config=tracker_cfg)
        self._diag = Diagnostics(self)
        self._diag.set('graph', source)
        self._diag.set('goal_node', 'none')
        self._pub = self.create_publisher(Image, MAP_TOPIC, qos.SENSOR)
        # Latched: a controller started later still gets the route it must follow.
        self._path_pub = self.create_publisher(Path, PATH_TOPIC, qos.LATCHED)
        # Poses and maps are sensor-like: a late pose is worth less than the next one. One map
        # costs about 1 ms, so it is rendered in the callback (goal and pose stay serialised).
        self._clock_jumps = ClockJumpWatch(self, self._on_clock_jump, diagnostics=self._diag)
        pose_qos = qos.LATCHED if p.pose_qos == 'latched' else qos.SENSOR
        self._inputs = InputWatch(self, self._diag)
        # A latched source (AMCL) publishes on change only: silent while the car stands.
        self._inputs.subscribe('pose', pose_msg_type, p.pose_topic, self._on_pose, pose_qos,
                               latched=p.pose_qos == 'latched')
        self._pose_in = self._inputs['pose']
        # Optional: use_goal, or a goal sent at any time later.
        self._inputs.subscribe('goal', PoseStamped, GOAL_TOPIC, self._on_goal, qos.LATCHED,
                               absent_s=None)
        self._goal_in = self._inputs['goal']
        self.get_logger().info(f'road graph from {source}: {graph.num_nodes} nodes, '
                               f'{graph.num_edges} edges; poses from {p.pose_topic} '
                               f'({p.pose_type}, {p.pose_qos})')
        if p.use_goal:
            try:
                self._set_goal(p.goal_x, p.goal_y)
            except GoalRejected as exc:
                raise StartupError(f'topology_map: goal_x, goal_y: {exc}') from None
        else:
            self.get_logger().info(f'waiting for {self.resolve_topic_name(GOAL_TOPIC)}')

    @staticmethod
    def _pose_type(p):
        name = p.pose_type.strip().replace('/msg/', '/')
        if name not in POSE_TYPES:
            raise StartupError(f'topology_map: pose_type {p.pose_type!r} is not one of '
                               f'{", ".join(POSE_TYPES)}')
        if p.pose_qos not in POSE_QOS:
            raise StartupError(f'topology_map: pose_qos {p.pose_qos!r} is not one of '
                               f'{", ".join(POSE_QOS)}')
        if not p.pose_topic:
            raise StartupError('topology_map: pose_topic is empty')
        return POSE_TYPES[name]

    @staticmethod
    def _load_graph(p):
        if not p.graph_file.strip():
            raise StartupError(
                'topology_map: graph_file is empty: give the road graph (a nav2_route GeoJSON '
                "or the project's YAML), e.g. -p graph_file:=$HOME/maps/track_graph.geojson; "
                '`monet-ros export-map WORLD --out DIR` writes a simulator world as both files '
                '(DIR/WORLD_graph.geojson for graph_file, DIR/WORLD.yaml for map_file)')
        try:
            return load_road_graph(p.graph_file), f'graph file {p.graph_file}'
        except MapFileError as exc:
            raise StartupError(f'topology_map: {exc}') from None

    def _frame_ok(self, msg, what, watched):
        frame = msg.header.frame_id
        if frame not in ('', self.params.map_frame):
            text = f'{what} in frame {frame!r}, expected {self.params.map_frame!r}; ignored'
            watched.refused('frame', text)
            # The watch logs the first refusal and a lasting episode, not every message.
            self._diag.problem(text, log=False)
            return False
        return True

    def _on_goal(self, msg):
        if not self._frame_ok(msg, 'goal', self._goal_in):
            return
        self._goal_in.accepted()
        x, y, _, _ = conv.msg_to_pose(msg)
        try:
            self._set_goal(x, y)
        except GoalRejected as exc:
            self._diag.count('rejected_goals')
            self._diag.problem(str(exc))

    def _set_goal(self, x, y):
        node, distance = self._tracker.set_goal((x, y))
        self._diag.count('goals')
        self._diag.clear()
        self._diag.set('goal_node', node)
        self.get_logger().info(f'goal ({x:.2f}, {y:.2f}) -> graph node {node} '
                               f'({distance:.2f} m away)')

    def _on_clock_jump(self):
        # A looped replay starts the drive again: the route anchor's progress is the old drive's.
        if self._tracker.restart():
            return 'the route is planned again from the next pose'
        return 'no route to plan again (nothing kept by stamp)'

    def _on_pose(self, msg):
        if not self._frame_ok(msg, 'pose', self._pose_in):
            return
        pose = self._pose_part(msg)
        q = pose.orientation
        x, y = float(pose.position.x), float(pose.position.y)
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            self._diag.count('bad_poses')
            self._pose_in.refused('not_finite', 'pose is not finite')
            self._diag.problem('pose is not finite; no map', log=False)
            return
        age = abs(self.get_clock().now().nanoseconds - stamp_ns) / 1e9
        limit = self.params.max_pose_age_s
        if limit > 0 and age > limit:
            self._diag.count('stale_poses')
            text = f'pose stamp is {age:.2f} s from the node clock (limit {limit:g} s)'
            self._pose_in.refused('stale', text)
            self._diag.problem(text + '; no map', log=False)
            return
        self._pose_in.accepted()
        try:
            state = self._tracker.update((x, y, yaw))
        except GoalRejected as exc:
            self._diag.count('rejected_goals')
            self._diag.problem(str(exc))
            state = self._tracker.update((x, y, yaw))
        if state.replanned:
            self._diag.count('replans')
            self._diag.set('route_m', f'{state.route.length:.2f}')
            self._path_pub.publish(route_to_path_msg(state.route.points, stamp_ns=stamp_ns,
                                                     frame_id=self.params.map_frame))
        pixels = render_topology_map((x, y, yaw), self._graph, state.route, self._map_cfg,
                                     route_window=state.window)
        self._pub.publish(conv.numpy_to_image(pixels, stamp_ns=stamp_ns, encoding='rgb8',
                                              frame_id=self.params.output_frame_id))
        self._diag.count('maps')
        if state.route is not None:
            self._diag.set('anchor_distance_m', f'{state.anchor_distance:.2f}')


def main(args=None):
    """Entry point: ``ros2 run monet_ros topology_map``."""
    sys.exit(spin_node(TopologyMapNode, args))


if __name__ == '__main__':
    main()

"""Pose node: /scan matched against a known occupancy map -> /localization/pose (frame map).

The map is a simulator world's occupancy grid (world + seed) or a map file
(monet_ros/navigation/map_files.py); the matcher is navigation.localisation.ScanLocaliser, run
in one worker thread on the newest scan. The initial pose comes from parameters, the world's
spawn, or /initialpose.
"""
from dataclasses import dataclass, field
import math
import sys
import threading

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import LaserScan

from monet_ros.handoff import LatestWorker
from monet_ros.navigation.localisation import LocalisationConfig, OccupancyMap, ScanLocaliser
from monet_ros.navigation.map_files import load_occupancy_map, MapFileError
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError

NODE_NAME = 'pose'
SCAN_TOPIC = '/scan'
POSE_TOPIC = '/localization/pose'
INITIAL_POSE_TOPIC = '/initialpose'


@dataclass
class PoseParams:
    """Where the map and the initial pose come from (LocalisationConfig tunes the matcher)."""

    world: str = field(default='env1', metadata=param(
        'Simulator world whose occupancy grid is the map (unused with map_file)'))
    seed: int = field(default=0, metadata=param(
        "World seed (box obstacles); must equal the sim node's", range=(0, 2**31 - 1)))
    obstacle_count: int = field(default=-1, metadata=param(
        "Boxes in the world (-1: as the world file says); must equal the sim node's",
        range=(-1, 1000)))
    map_resolution: float = field(default=0.05, metadata=param(
        'Cell size of the grid rasterised from the world, metres', range=(0.005, 1.0)))
    map_file: str = field(default='', metadata=param(
        'Map YAML (grid .npy, resolution, origin); when set the world is not used'))
    spawn: str = field(default='start', metadata=param(
        'World spawn used as the initial pose (empty: none; ignored with map_file)'))
    use_initial_pose: bool = field(default=False, metadata=param(
        'Start at initial_x, initial_y, initial_yaw instead of a spawn'))
    initial_x: float = field(default=0.0, metadata=param('Initial x in the map frame, m'))
    initial_y: float = field(default=0.0, metadata=param('Initial y in the map frame, m'))
    initial_yaw: float = field(default=0.0, metadata=param('Initial yaw, rad (CCW from x)'))
    frame_id: str = field(default='map', metadata=param('frame_id of the published pose'))
    max_scan_age_s: float = field(default=1.0, metadata=param(
        'Scans whose stamp is further than this from the node clock are dropped (0: no check)',
        range=(0.0, 3600.0)))


PARAMS = (PoseParams, LocalisationConfig)


class PoseNode(Node):
    """Localises each scan in the worker and publishes the pose with the scan's stamp."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, PoseParams)
            loc_cfg = declare_params(self, LocalisationConfig)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'pose: parameter: {exc}') from None
        occupancy, initial, source = self._load_map(p)
        self._localiser = ScanLocaliser(occupancy, config=loc_cfg)
        self._lock = threading.Lock()
        self._pending_pose = None
        if initial is not None:
            try:
                self._localiser.set_pose(initial)
            except ValueError as exc:
                raise StartupError(f'pose: initial pose: {exc}') from None
        self._diag = Diagnostics(self)
        self._diag.set('map', source)
        self._pub = self.create_publisher(PoseStamped, POSE_TOPIC, qos.SENSOR)
        self._worker = LatestWorker(self._localise, name='localise',
                                    on_error=self._on_worker_error).start()
        self.create_subscription(LaserScan, SCAN_TOPIC, self._on_scan, qos.SENSOR)
        # RViz's "2D Pose Estimate" publishes reliable and volatile: a latched subscriber
        # would not match it. Only the newest estimate matters, as for commands.
        self.create_subscription(PoseWithCovarianceStamped, INITIAL_POSE_TOPIC,
                                 self._on_initial_pose, qos.COMMAND)
        state = 'at the initial pose' if initial is not None else 'waiting for /initialpose'
        self.get_logger().info(f'localising on {source}, {state}')

    def _load_map(self, p):
        if p.map_file:
            try:
                occupancy = load_occupancy_map(p.map_file)
            except MapFileError as exc:
                raise StartupError(f'pose: {exc}') from None
            initial = (p.initial_x, p.initial_y, p.initial_yaw) if p.use_initial_pose else None
            return occupancy, initial, f'map file {p.map_file}'
        from monet_ros.sim.world import load_world
        overrides = {'obstacles': {'total': p.obstacle_count}} if p.obstacle_count >= 0 else None
        try:
            world = load_world(p.world, seed=p.seed, overrides=overrides)
        except (OSError, ValueError) as exc:
            raise StartupError(f'pose: world {p.world!r}: {exc}') from None
        occupancy = OccupancyMap.from_occupancy_grid(world.occupancy_grid(p.map_resolution))
        initial = None
        if p.use_initial_pose:
            initial = (p.initial_x, p.initial_y, p.initial_yaw)
        elif p.spawn:
            try:
                initial = tuple(world.spawn_pose(p.spawn))
            except KeyError as exc:
                raise StartupError(f'pose: {exc.args[0]}') from None
        return occupancy, initial, f'world {world.name} seed {p.seed}'

    def _now_ns(self):
        return self.get_clock().now().nanoseconds

    def _on_scan(self, msg):
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
        age = abs(self._now_ns() - stamp_ns) / 1e9
        if self.params.max_scan_age_s > 0 and age > self.params.max_scan_age_s:
            self._diag.count('stale_scans')
            self._diag.problem(f'scan stamp is {age:.2f} s from the node clock '
                               f'(limit {self.params.max_scan_age_s:g} s); dropped')
            return
        if self._worker.submit(msg):
            self._diag.count('dropped_scans')

    def _on_initial_pose(self, msg):
        frame = msg.header.frame_id
        x, y = msg.pose.pose.position.x, msg.pose.pose.position.y
        q = msg.pose.pose.orientation
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        if frame not in ('', self.params.frame_id):
            self._diag.problem(f'/initialpose in frame {frame!r}, expected '
                               f'{self.params.frame_id!r}; ignored')
            return
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            self._diag.problem('/initialpose is not finite; ignored')
            return
        with self._lock:
            self._pending_pose = (x, y, yaw)
        self._diag.count('initial_poses')
        self.get_logger().info(f'initial pose ({x:.2f}, {y:.2f}, {yaw:.2f} rad)')

    def _localise(self, msg):
        with self._lock:
            pending, self._pending_pose = self._pending_pose, None
        if pending is not None:
            try:
                self._localiser.set_pose(pending)
            except ValueError as exc:
                self._diag.problem(f'/initialpose refused: {exc}')
        if self._localiser.pose is None:
            self._diag.set('state', 'waiting for /initialpose')
            self._diag.count('scans_without_pose')
            return
        ranges, geom, stamp_ns = conv.msg_to_scan(msg)
        if not (math.isfinite(geom['angle_min']) and math.isfinite(geom['angle_increment'])
                and geom['angle_increment'] != 0.0 and ranges.size > 0):
            self._diag.problem(f'malformed scan: {ranges.size} ranges, angle_min '
                               f'{geom["angle_min"]}, angle_increment {geom["angle_increment"]}')
            self._diag.count('bad_scans')
            return
        range_max = geom['range_max'] if math.isfinite(geom['range_max']) else math.inf
        result = self._localiser.update(ranges, geom['angle_min'], geom['angle_increment'],
                                        range_min=geom['range_min'], range_max=range_max,
                                        stamp=stamp_ns / 1e9)
        x, y, yaw = (float(v) for v in result.pose)
        self._pub.publish(conv.pose_to_msg(x, y, yaw, stamp_ns=stamp_ns,
                                           frame_id=self.params.frame_id))
        d = self._diag
        d.count('poses')
        d.set('state', 'localising')
        d.set('quality', f'{result.quality:.3f}')
        d.set('constraint', f'{result.constraint:.3f}')
        d.set('degenerate', result.degenerate)
        d.set('beams', result.num_beams)
        d.set('latency_ms', f'{1000.0 * self._worker.last_duration_s:.1f}')
        if result.searched:
            d.count('searches')
        if result.degenerate:
            d.count('degenerate_scans')
        if result.quality < self._localiser.config.recovery_quality:
            d.problem(f'poor scan match (quality {result.quality:.2f}); searching next scan')
        else:
            d.clear()

    def _on_worker_error(self, exc, msg):
        self._diag.problem(f'localisation failed on a scan: {exc}')

    def destroy_node(self):
        """Stop the worker, then the node."""
        self._worker.stop()
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros pose`` / ``python -m monet_ros.nodes.pose``."""
    sys.exit(spin_node(PoseNode, args))


if __name__ == '__main__':
    main()

"""Sim node: the simulated car in real time, a stand-in for the real one on the same topics.

One thread steps sim.realtime.RealtimeCar at the physics rate against the wall clock and
publishes /scan, /sim/ground_truth_pose (and /localization/pose if asked) with stamps of the
node clock; camera frames are rendered in a worker (newest pose wins) and published on
/camera/image_raw. The car follows /monet/command (stale -> neutral) or, in bridge-in-the-loop
mode, the PWM of a virtual Arduino on a pty that the serial_bridge node drives.
"""
from dataclasses import dataclass, field
import os
import pathlib
import sys
import threading
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Bool, String

from monet_ros.handoff import LatestWorker
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.sim.episode import EpisodeConfig
from monet_ros.sim.realtime import CommandHold, NEUTRAL, RealtimeCar, StepClock

NODE_NAME = 'sim'
IMAGE_TOPIC = '/camera/image_raw'
SCAN_TOPIC = '/scan'
TRUTH_TOPIC = '/sim/ground_truth_pose'
LOCALIZATION_TOPIC = '/localization/pose'
COLLISION_TOPIC = '/sim/collision'
COMMAND_TOPIC = '/monet/command'
PORT_TOPIC = '/sim/serial_port'


@dataclass
class SimParams:
    """World, start pose, rates, and where the car's commands come from."""

    world: str = field(default='env1', metadata=param('Shipped world name or a world YAML path'))
    seed: int = field(default=0, metadata=param(
        'Seeds the box obstacles and the sensor noise', range=(0, 2**31 - 1)))
    obstacle_count: int = field(default=-1, metadata=param(
        'Boxes in the world (-1: as the world file says)', range=(-1, 1000)))
    spawn: str = field(default='start', metadata=param('Named spawn pose of the world'))
    use_spawn_pose: bool = field(default=False, metadata=param(
        'Start at spawn_x, spawn_y, spawn_yaw instead of the named spawn'))
    spawn_x: float = field(default=0.0, metadata=param('Start x in the map frame, m'))
    spawn_y: float = field(default=0.0, metadata=param('Start y in the map frame, m'))
    spawn_yaw: float = field(default=0.0, metadata=param('Start yaw, rad (CCW from x)'))
    physics_hz: float = field(default=120.0, metadata=param(
        'Vehicle integration rate; the sensor rates must divide it', range=(1.0, 2000.0)))
    camera_rate_hz: float = field(default=15.0, metadata=param(
        'Camera frame rate (mono8 640x480)', range=(0.1, 240.0)))
    lidar_rate_hz: float = field(default=40.0, metadata=param(
        'LiDAR scan rate (the UST-20LX runs at 40 Hz)', range=(0.1, 240.0)))
    publish_camera: bool = field(default=True, metadata=param(
        'Render and publish camera frames (off saves a CPU core for LiDAR-only work)'))
    publish_localization: bool = field(default=False, metadata=param(
        'Also publish the true pose on /localization/pose (the stack runs without the pose '
        'node)'))
    command_timeout_s: float = field(default=0.25, metadata=param(
        'A command older than this (by arrival or by stamp) drives neutral', range=(0.01, 10.0)))
    map_frame_id: str = field(default='map', metadata=param('frame_id of the poses'))
    camera_frame_id: str = field(default='camera', metadata=param('frame_id of the images'))
    laser_frame_id: str = field(default='laser', metadata=param('frame_id of the scans'))
    bridge: bool = field(default=False, metadata=param(
        'Bridge-in-the-loop: host a virtual Arduino on a pty and drive from its PWM, not from '
        '/monet/command'))
    port_file: str = field(default='', metadata=param(
        "Bridge mode: write the virtual Arduino's port path to this file (also published "
        'latched on /sim/serial_port)'))


PARAMS = SimParams


class SimNode(Node):
    """Steps the car in real time and publishes its sensors; see the module docstring."""

    def __init__(self):
        super().__init__(NODE_NAME)
        try:
            self.params = p = declare_params(self, SimParams)
            cfg = EpisodeConfig(physics_hz=p.physics_hz, control_hz=p.camera_rate_hz,
                                lidar_hz=p.lidar_rate_hz)
        except (ParameterException, ValueError) as exc:
            raise StartupError(f'sim: parameter: {exc}') from None
        self._car = self._build_car(p, cfg)
        self._lock = threading.Lock()
        self._hold = CommandHold(p.command_timeout_s)
        self._diag = Diagnostics(self)
        self._diag.set('world', f'{self._car.world.name} seed {p.seed}')
        self._image_pub = self.create_publisher(Image, IMAGE_TOPIC, qos.SENSOR)
        self._scan_pub = self.create_publisher(LaserScan, SCAN_TOPIC, qos.SENSOR)
        self._truth_pub = self.create_publisher(PoseStamped, TRUTH_TOPIC, qos.SENSOR)
        self._loc_pub = (self.create_publisher(PoseStamped, LOCALIZATION_TOPIC, qos.SENSOR)
                         if p.publish_localization else None)
        self._collision_pub = self.create_publisher(Bool, COLLISION_TOPIC, qos.LATCHED)
        self._collision_pub.publish(Bool(data=False))
        self._arduino = None
        self._port_file = None
        if p.bridge:
            self._start_arduino(p)
        else:
            self.create_subscription(TwistStamped, COMMAND_TOPIC, self._on_command, qos.COMMAND)
        self._renderer = LatestWorker(self._render, name='sim-camera',
                                      on_error=self._on_render_error).start()
        self._stop = threading.Event()
        self._start_ns = self.get_clock().now().nanoseconds
        self._step_clock = StepClock(p.physics_hz, time.monotonic())
        self._thread = threading.Thread(target=self._run, name='sim-physics', daemon=True)
        self._thread.start()
        x, y, yaw = self._car.pose
        source = f'virtual Arduino {self._arduino.port}' if p.bridge else COMMAND_TOPIC
        self.get_logger().info(f'{self._car.world.name}: car at ({x:.2f}, {y:.2f}, '
                               f'{yaw:.2f} rad), driven by {source}')

    def _build_car(self, p, cfg):
        from monet_ros.sim.world import load_world
        overrides = {'obstacles': {'total': p.obstacle_count}} if p.obstacle_count >= 0 else None
        try:
            world = load_world(p.world, seed=p.seed, overrides=overrides)
        except (OSError, ValueError) as exc:
            raise StartupError(f'sim: world {p.world!r}: {exc}') from None
        if p.use_spawn_pose:
            pose = (p.spawn_x, p.spawn_y, p.spawn_yaw)
        else:
            try:
                pose = world.spawn_pose(p.spawn)
            except KeyError as exc:
                raise StartupError(f'sim: {exc.args[0]}') from None
        try:
            return RealtimeCar(world, start_pose=pose, cfg=cfg, seed=p.seed)
        except ValueError as exc:
            raise StartupError(f'sim: {exc}') from None

    def _start_arduino(self, p):
        from monet_ros.vehicle.virtual_arduino import VirtualArduino
        try:
            self._arduino = VirtualArduino().start()
        except OSError as exc:
            raise StartupError(f'sim: cannot create the virtual Arduino pty: {exc}') from None
        port = self._arduino.port
        if p.port_file:
            path = pathlib.Path(p.port_file)
            try:
                tmp = path.with_name(path.name + '.tmp')
                tmp.write_text(port + '\n')
                os.replace(tmp, path)   # readers never see a half-written path
            except OSError as exc:
                self._arduino.stop()
                raise StartupError(f'sim: cannot write port_file {path}: {exc}') from None
            self._port_file = path
        self._port_pub = self.create_publisher(String, PORT_TOPIC, qos.LATCHED)
        self._port_pub.publish(String(data=port))
        self._diag.set('port', port)

    # ----- commands ------------------------------------------------------------------------
    def _on_command(self, msg):
        steering, throttle, stamp_ns = conv.msg_to_command(msg)
        age = (self.get_clock().now().nanoseconds - stamp_ns) / 1e9
        if age > self.params.command_timeout_s:
            self._diag.count('stale_commands')
            self._diag.problem(f'command stamped {age:.2f} s ago (timeout '
                               f'{self.params.command_timeout_s:g} s): ignored')
            return
        with self._lock:
            valid = self._hold.update(steering, throttle, time.monotonic())
        if not valid:
            self._diag.count('invalid_commands')
            self._diag.problem(f'command ({steering}, {throttle}) is not finite or outside '
                               '[-1, 1]: neutral')
            return
        self._diag.count('commands')

    def _command(self, now_s):
        if self._arduino is not None:
            from monet_ros.vehicle.protocol import us_to_normalised
            steering_us, throttle_us = self._arduino.output_us
            fw = self._arduino.cfg
            steering = us_to_normalised(steering_us, reversed_=fw.steering_reversed)
            throttle = us_to_normalised(throttle_us, reversed_=fw.throttle_reversed)
            if steering is None or throttle is None:
                return NEUTRAL, 'no pulse'
            return (steering, throttle), 'pwm'
        with self._lock:
            return self._hold.current(now_s)

    # ----- the physics thread ------------------------------------------------------------
    def _run(self):
        car, clock = self._car, self._step_clock
        state = None
        while not self._stop.is_set():
            now = time.monotonic()
            n = clock.due(car.steps, now)
            for _ in range(n):
                command, state = self._command(now)
                tick = car.step(*command)
                if tick.scan_due or tick.frame_due or tick.collided:
                    self._publish_tick(tick)
            if n:
                self._diag.set('command_state', state)
                self._diag.set('overruns', clock.overruns)
            self._stop.wait(max(0.0, clock.next_time(car.steps) - time.monotonic()))

    def _publish_tick(self, tick):
        p = self.params
        stamp_ns = self._start_ns + self._step_clock.skipped_ns + tick.sim_ns
        pose = self._car.pose
        if tick.scan_due:
            s = self._car.scan(pose)
            self._scan_pub.publish(conv.scan_to_msg(
                s.ranges, angle_min=s.angle_min, angle_increment=s.angle_increment,
                range_min=s.range_min, range_max=s.range_max, stamp_ns=stamp_ns,
                frame_id=p.laser_frame_id, scan_time=s.scan_time))
            self._diag.count('scans')
        if tick.frame_due and p.publish_camera:
            if self._renderer.submit((pose, stamp_ns)):
                self._diag.count('dropped_frames')
        if tick.scan_due or tick.frame_due:
            # Poses at every scan and every frame: each camera frame has a pose of its stamp.
            msg = conv.pose_to_msg(*pose, stamp_ns=stamp_ns, frame_id=p.map_frame_id)
            self._truth_pub.publish(msg)
            if self._loc_pub is not None:
                self._loc_pub.publish(msg)
        if tick.collided:
            self._collision_pub.publish(Bool(data=True))
            self._diag.count('collisions')
            self._diag.problem(f'collision at ({pose[0]:.2f}, {pose[1]:.2f}); the car stays '
                               'stopped')

    def _render(self, item):
        pose, stamp_ns = item
        pixels = self._car.render(pose)
        self._image_pub.publish(conv.numpy_to_image(pixels, stamp_ns=stamp_ns,
                                                    frame_id=self.params.camera_frame_id))
        self._diag.count('frames')
        self._diag.set('render_ms', f'{1000.0 * self._renderer.last_duration_s:.1f}')

    def _on_render_error(self, exc, item):
        self._diag.problem(f'camera render failed: {exc}')

    def destroy_node(self):
        """Stop the physics thread, the renderer and the virtual Arduino, then the node."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._renderer.stop()
        if self._arduino is not None:
            self._arduino.stop()
        if self._port_file is not None:
            try:
                self._port_file.unlink()
            except OSError:
                pass
        super().destroy_node()


def main(args=None):
    """Entry point: ``ros2 run monet_ros sim`` / ``python -m monet_ros.nodes.sim``."""
    sys.exit(spin_node(SimNode, args))


if __name__ == '__main__':
    main()

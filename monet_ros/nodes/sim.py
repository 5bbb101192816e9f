"""Sim node: the simulated car in real time, a stand-in for the real one on the same topics.

One thread steps sim.realtime.RealtimeCar at the physics rate against the wall clock and
publishes /scan, /sim/ground_truth_pose (and /localization/pose if asked) with stamps of the
node clock; camera frames are rendered in a worker (newest pose wins) and published on
/camera/image_raw. The car follows /monet/command (stale -> neutral) or, in bridge-in-the-loop
mode, the PWM of a virtual Arduino on a pty that the serial_bridge node drives; there
/sim/rc_override (std_msgs/Bool, latched) flips the board's RC override switch, its receiver
reading neutral pulses, as a human taking the car with the transmitter (a test's hook).
In scenario mode (parameter ``scenarios``) sim.scenario_runner runs scripted scenarios one after
another: the start pose goes out on /initialpose, the goal on /route/goal, each outcome (judged
by the offline evaluator's rules) on /sim/outcome, and at the end a summary on /sim/summary.
With ``trace_file`` every camera frame due and every frame published is recorded (nodes/trace.py,
the camera end of monet-ros bench's per-hop latencies).
"""
from dataclasses import asdict, dataclass, field
import json
import math
import os
import pathlib
import signal
import sys
import threading
import time

from geometry_msgs.msg import (PoseStamped, PoseWithCovarianceStamped, TransformStamped,
                               TwistStamped)
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Bool, String
from tf2_msgs.msg import TFMessage

from monet_ros import topics
from monet_ros.handoff import LatestWorker
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.diagnostics import Diagnostics
from monet_ros.nodes.params import declare_params, param
from monet_ros.nodes.runner import spin_node, StartupError
from monet_ros.nodes.trace import Trace
from monet_ros.sim.episode import EpisodeConfig
from monet_ros.sim.judge import OUTCOMES
from monet_ros.sim.realtime import CommandHold, NEUTRAL, RealtimeCar, StepClock
from monet_ros.sim.scenario_runner import Event, route_goal, ScenarioRunner

NODE_NAME = 'sim'
IMAGE_TOPIC = topics.CAMERA
SCAN_TOPIC = topics.SCAN
TRUTH_TOPIC = topics.SIM_TRUTH
LOCALIZATION_TOPIC = topics.POSE
COLLISION_TOPIC = topics.SIM_COLLISION
COMMAND_TOPIC = topics.COMMAND
PORT_TOPIC = topics.SIM_PORT
RC_OVERRIDE_TOPIC = topics.SIM_RC_OVERRIDE
# The RC receiver's pulses while /sim/rc_override holds the switch: both sticks centred.
RC_NEUTRAL_US = 1500
INITIAL_POSE_TOPIC = topics.INITIAL_POSE
GOAL_TOPIC = topics.GOAL
SCENARIO_TOPIC = topics.SIM_SCENARIO
TF_STATIC_TOPIC = topics.TF_STATIC  # absolute in every namespace, as tf2 has it
OUTCOME_TOPIC = topics.SIM_OUTCOME
SUMMARY_TOPIC = topics.SIM_SUMMARY
# Scenario mode: the start pose is announced again this often while the stack settles.
ANNOUNCE_PERIOD_S = 0.5
# Start-pose covariance (x, y, yaw variances): the pose is known exactly, as RViz's estimate is.
_INITIAL_VARIANCES = (0.01, 0.01, 0.005)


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
        'A command older than this (by arrival or by stamp), or stamped further than this in '
        'the future, drives neutral', range=(0.01, 10.0)))
    map_frame_id: str = field(default='map', metadata=param('frame_id of the poses'))
    camera_frame_id: str = field(default='camera', metadata=param('frame_id of the images'))
    laser_frame_id: str = field(default='laser', metadata=param('frame_id of the scans'))
    base_frame_id: str = field(default='base_link', metadata=param(
        "The car's base frame: /tf_static base_frame_id -> laser_frame_id is the simulated "
        "LiDAR's mount, as a real car's robot_state_publisher gives it"))
    bridge: bool = field(default=False, metadata=param(
        'Bridge-in-the-loop: host a virtual Arduino on a pty and drive from its PWM, not from '
        '/monet/command'))
    port_file: str = field(default='', metadata=param(
        "Bridge mode: write the virtual Arduino's port path to this file (also published "
        'latched on /sim/serial_port)'))
    scenarios: str = field(default='', metadata=param(
        'Scenario mode: a shipped scenario file name or a YAML path (empty: free driving); its '
        'world must be the world parameter'))
    scenario_names: str = field(default='', metadata=param(
        'Scenario mode: run only these scenarios, comma-separated (empty: all)'))
    tasks: str = field(default='', metadata=param(
        'Scenario mode: run only scenarios of these tasks, comma-separated (empty: all)'))
    settle_s: float = field(default=2.0, metadata=param(
        'Scenario mode: neutral time after each reset before the scenario clock starts (the '
        'stack re-seeds its pose and plans the route)', range=(0.0, 60.0)))
    exit_when_done: bool = field(default=False, metadata=param(
        'Scenario mode: exit with status 0 after the last scenario (else keep the car parked)'))
    wait_for_stack: bool = field(default=True, metadata=param(
        'Scenario mode: start the first settle time only once /initialpose and /route/goal '
        'have subscribers and /monet/command a publisher (bridge mode: also the board armed)'))
    stack_timeout_s: float = field(default=120.0, metadata=param(
        'Scenario mode: stop waiting for the stack after this long and start anyway',
        range=(0.0, 3600.0)))
    ack_timeout_s: float = field(default=5.0, metadata=param(
        'Scenario mode, exit_when_done: wait this long for subscribers to acknowledge the '
        'outcomes and summary before exiting', range=(0.0, 60.0)))
    trace_file: str = field(default='', metadata=param(
        'Append each camera frame due and each one published (stamp, time) to this file '
        '(monet-ros bench; empty: off)'))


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
        self._trace = Trace.open(p.trace_file, NODE_NAME)
        self._runner = None
        self._car = self._build_car(p, cfg)
        self._lock = threading.Lock()
        self._invalid_pending = False
        self._hold = CommandHold(p.command_timeout_s)
        # The command topic as resolved in this node's namespace (and remapped), for the graph
        # query and the messages that name it.
        self._command_topic = self.resolve_topic_name(COMMAND_TOPIC)
        self._diag = Diagnostics(self)
        self._diag.set('world', f'{self._car.world.name} seed {p.seed}')
        self._image_pub = self.create_publisher(Image, IMAGE_TOPIC, qos.SENSOR)
        self._scan_pub = self.create_publisher(LaserScan, SCAN_TOPIC, qos.SENSOR)
        self._truth_pub = self.create_publisher(PoseStamped, TRUTH_TOPIC, qos.SENSOR)
        self._loc_pub = (self.create_publisher(PoseStamped, LOCALIZATION_TOPIC, qos.SENSOR)
                         if p.publish_localization else None)
        self._collision_pub = self.create_publisher(Bool, COLLISION_TOPIC, qos.LATCHED)
        self._collision_pub.publish(Bool(data=False))
        # The LiDAR's mount on the car, latched as robot_state_publisher does on a real car:
        # pose reads it from /tf_static (nodes/pose.py) instead of waiting for it and falling
        # back to its parameters.
        self._tf_static_pub = self.create_publisher(TFMessage, TF_STATIC_TOPIC, qos.TF_STATIC)
        self._tf_static_pub.publish(self._lidar_mount(cfg.lidar))
        if self._runner is not None:
            self._init_scenario_mode()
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
        if self._runner is not None:
            self._publish_events()     # the first scenario's reset: start pose, goal
        self._thread = threading.Thread(target=self._run, name='sim-physics', daemon=True)
        self._thread.start()
        x, y, yaw = self._car.pose
        source = f'virtual Arduino {self._arduino.port}' if p.bridge else self._command_topic
        mode = (f', {len(self._runner.scenarios)} scenario(s) of {p.scenarios}'
                if self._runner is not None else '')
        self.get_logger().info(f'{self._car.world.name}: car at ({x:.2f}, {y:.2f}, '
                               f'{yaw:.2f} rad), driven by {source}{mode}')

    def _lidar_mount(self, lidar_cfg):
        """Return the TFMessage base_frame_id -> laser_frame_id of the simulated LiDAR."""
        t = TransformStamped()
        t.header.stamp = self.get_clock().now().to_msg()
        t.header.frame_id = self.params.base_frame_id
        t.child_frame_id = self.params.laser_frame_id
        t.transform.translation.x = float(lidar_cfg.mount_x)
        t.transform.translation.y = float(lidar_cfg.mount_y)
        half = 0.5 * math.radians(lidar_cfg.mount_yaw_deg)
        t.transform.rotation.z, t.transform.rotation.w = math.sin(half), math.cos(half)
        return TFMessage(transforms=[t])

    def _build_car(self, p, cfg):
        from monet_ros.sim.world import load_world
        overrides = {'obstacles': {'total': p.obstacle_count}} if p.obstacle_count >= 0 else None
        try:
            world = load_world(p.world, seed=p.seed, overrides=overrides)
        except (OSError, ValueError) as exc:
            raise StartupError(f'sim: world {p.world!r}: {exc}') from None
        if p.scenarios:
            return self._build_runner(p, cfg, world)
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

    def _build_runner(self, p, cfg, world):
        from monet_ros.sim.scenarios import load_scenario_file, load_scenarios
        tasks = [t.upper() for t in _split(p.tasks)] or None
        try:
            written_for = load_scenario_file(p.scenarios).world
            if written_for != world.name:
                raise StartupError(
                    f'sim: scenarios {p.scenarios!r} are written for world {written_for!r}, '
                    f'not {world.name!r}: set world:={written_for} (up sim gives pose and '
                    'topology_map that world as map files)')
            scenarios = load_scenarios(p.scenarios, world, p.seed, tasks=tasks)
        except (OSError, ValueError) as exc:
            raise StartupError(f'sim: scenarios {p.scenarios!r}: {exc}') from None
        names = _split(p.scenario_names)
        if names:
            known = {sc.name: sc for sc in scenarios}
            unknown = [n for n in names if n not in known]
            if unknown:
                raise StartupError(f'sim: scenarios {p.scenarios!r}: no scenario(s) {unknown}'
                                   + (f' of tasks {tasks}' if tasks else '')
                                   + f'; there are {sorted(known)}')
            scenarios = [known[n] for n in names]
        if not scenarios:
            raise StartupError(f'sim: scenarios {p.scenarios!r}: none of tasks {tasks}')
        try:
            self._runner = ScenarioRunner(scenarios, cfg=cfg, seed=p.seed, settle_s=p.settle_s,
                                          announce_period_s=ANNOUNCE_PERIOD_S,
                                          wait=p.wait_for_stack)
        except ValueError as exc:
            raise StartupError(f'sim: scenarios {p.scenarios!r}: {exc}') from None
        return self._runner.car

    def _init_scenario_mode(self):
        self._initial_pose_pub = self.create_publisher(PoseWithCovarianceStamped,
                                                       INITIAL_POSE_TOPIC, qos.COMMAND)
        self._goal_pub = self.create_publisher(PoseStamped, GOAL_TOPIC, qos.LATCHED)
        self._scenario_pub = self.create_publisher(String, SCENARIO_TOPIC, qos.LATCHED)
        self._outcome_pub = self.create_publisher(String, OUTCOME_TOPIC, qos.DECISION)
        self._summary_pub = self.create_publisher(String, SUMMARY_TOPIC, qos.LATCHED)
        self._scenarios_started = time.monotonic()
        self._next_stack_check = 0.0
        # Every key the physics thread reports is registered here, before the diagnostics
        # timer first iterates them.
        self._diag.set('scenarios', self.params.scenarios)
        self._diag.set('scenario', 'none')
        self._diag.set('stack', 'waiting' if self._runner.waiting else 'not awaited')
        self._diag.set('success_rate', '')
        for key in (*OUTCOMES, 'scenarios_done'):
            self._diag.count(key, 0)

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
        self.create_subscription(Bool, RC_OVERRIDE_TOPIC, self._on_rc_override, qos.LATCHED)

    def _on_rc_override(self, msg):
        on = bool(msg.data)
        self._arduino.set_rc(steering_us=RC_NEUTRAL_US, throttle_us=RC_NEUTRAL_US, override=on)
        self._diag.count('rc_override_switches')
        self.get_logger().info(f'RC override switch {"on" if on else "off"} '
                               f'({RC_OVERRIDE_TOPIC})')

    # ----- commands ------------------------------------------------------------------------
    def _on_command(self, msg):
        steering, throttle, stamp_ns = conv.msg_to_command(msg)
        if self._runner is not None and not (math.isfinite(steering)
                                             and math.isfinite(throttle)):
            # The evaluator's invalid_action: a non-finite command ends a running scenario.
            with self._lock:
                self._invalid_pending = True
        age = (self.get_clock().now().nanoseconds - stamp_ns) / 1e9
        if abs(age) > self.params.command_timeout_s:
            future = age < 0
            self._diag.count('future_commands' if future else 'stale_commands')
            self._diag.problem(f'command stamped {abs(age):.2f} s '
                               f'{"in the future" if future else "ago"} (timeout '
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
            stepper = self._runner if self._runner is not None else car
            for _ in range(n):
                command, state = self._command(now)
                if self._runner is not None:
                    if self._runner.waiting:
                        self._check_stack(now)
                    if self._take_invalid():
                        self._runner.invalid_action()
                tick = stepper.step(*command)
                if tick.scan_due or tick.frame_due or tick.collided:
                    self._publish_tick(tick)
                if self._runner is not None:
                    self._publish_events()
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
            # The camera of this moment: a scenario reset swaps in the next world's camera.
            if self._trace is not None:
                self._trace.event('due', stamp_ns)
            if self._renderer.submit((self._car.camera, pose, stamp_ns)):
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
        camera, pose, stamp_ns = item
        pixels = camera.render(pose)
        msg = conv.numpy_to_image(pixels, stamp_ns=stamp_ns, frame_id=self.params.camera_frame_id)
        if self._trace is not None:
            self._trace.event('publish', stamp_ns)
        self._image_pub.publish(msg)
        self._diag.count('frames')
        self._diag.set('render_ms', f'{1000.0 * self._renderer.last_duration_s:.1f}')

    # ----- scenario mode (published from the physics thread, as the sensors are) ------------
    def _take_invalid(self):
        with self._lock:
            invalid, self._invalid_pending = self._invalid_pending, False
        return invalid

    def _check_stack(self, now):
        if now < self._next_stack_check:
            return
        self._next_stack_check = now + 0.1     # graph queries are not free: 10 Hz is enough
        missing = []
        if self._initial_pose_pub.get_subscription_count() < 1:
            missing.append(f'a subscriber of {self._initial_pose_pub.topic_name} (pose)')
        if self._goal_pub.get_subscription_count() < 1:
            missing.append(f'a subscriber of {self._goal_pub.topic_name} (topology_map)')
        if self.count_publishers(self._command_topic) < 1:
            missing.append(f'a publisher of {self._command_topic} (monet)')
        if self._arduino is not None:
            from monet_ros.vehicle.protocol import Mode
            if self._arduino.mode is not Mode.ARMED:
                missing.append('the virtual Arduino armed (serial_bridge, /vehicle/arm)')
        waited = now - self._scenarios_started
        if missing and waited < self.params.stack_timeout_s:
            self._diag.set('stack', 'waiting for ' + ', '.join(missing))
            return
        if missing:
            self._diag.problem(f'started the scenarios after {waited:.0f} s without '
                               + ', '.join(missing))
        self._diag.set('stack', 'ready' if not missing else 'timed out')
        self.get_logger().info(f'stack ready after {waited:.1f} s: the first scenario settles '
                               f'{self.params.settle_s:g} s, then its clock starts')
        self._runner.release()

    def _stamp_now(self):
        return self.get_clock().now().nanoseconds

    def _publish_events(self):
        for event in self._runner.events():
            getattr(self, f'_on_{event.kind}')(event)

    def _scenario_state(self, event, phase):
        sc = event.scenario
        gx, gy, _ = route_goal(sc)
        state = {'index': event.index, 'total': len(self._runner.scenarios), 'name': sc.name,
                 'task': sc.task, 'phase': phase, 'world': sc.world.name,
                 'start': [float(v) for v in sc.start_pose],
                 'goal': [float(v) for v in sc.goal_point], 'route_goal': [gx, gy],
                 'time_limit_s': sc.time_limit}
        self._scenario_pub.publish(String(data=json.dumps(state)))
        self._diag.set('scenario', f'{event.index + 1}/{state["total"]} {sc.name} ({phase})')

    def _publish_initial_pose(self, scenario):
        x, y, yaw = (float(v) for v in scenario.start_pose)
        pose = conv.pose_to_msg(x, y, yaw, stamp_ns=self._stamp_now(),
                                frame_id=self.params.map_frame_id)
        msg = PoseWithCovarianceStamped()
        msg.header = pose.header
        msg.pose.pose = pose.pose
        cov = [0.0] * 36
        cov[0], cov[7], cov[35] = _INITIAL_VARIANCES   # x, y, yaw on the 6x6 diagonal
        msg.pose.covariance = cov
        self._initial_pose_pub.publish(msg)

    def _on_reset(self, event):
        sc = event.scenario
        self._collision_pub.publish(Bool(data=False))
        self._publish_initial_pose(sc)
        gx, gy, gyaw = route_goal(sc)
        self._goal_pub.publish(conv.pose_to_msg(gx, gy, gyaw, stamp_ns=self._stamp_now(),
                                                frame_id=self.params.map_frame_id))
        self._scenario_state(event, 'settle')
        x, y, yaw = sc.start_pose
        self.get_logger().info(
            f'scenario {event.index + 1}/{len(self._runner.scenarios)} {sc.name} ({sc.task}): '
            f'car at ({x:.2f}, {y:.2f}, {yaw:.2f} rad), route goal ({gx:.2f}, {gy:.2f}), '
            f'goal point ({sc.goal_point[0]:.2f}, {sc.goal_point[1]:.2f}), settling '
            f'{self.params.settle_s:g} s')

    def _on_announce(self, event):
        self._publish_initial_pose(event.scenario)

    def _on_start(self, event):
        self._scenario_state(event, 'run')

    def _on_result(self, event):
        r = event.result
        row = {'index': event.index, 'total': len(self._runner.scenarios),
               'world': event.scenario.world.name, **asdict(r)}
        self._outcome_pub.publish(String(data=json.dumps(row)))
        self._diag.count(r.outcome)
        self._diag.count('scenarios_done')
        self.get_logger().info(f'scenario {r.name}: {r.outcome} after {r.time_s:.2f} s, '
                               f'{r.distance_m:.2f} m, {r.goal_m:.2f} m from the goal')

    def _on_done(self, event):
        summary = self._runner.summary(
            policy='bridge' if self.params.bridge else self._command_topic,
            wall_time_s=time.monotonic() - self._scenarios_started)
        data = summary.to_dict()
        self._summary_pub.publish(String(data=json.dumps(data)))
        self._scenario_state(Event('done', event.index, self._runner.scenario), 'done')
        rate = data['per_task']['all']['rate']
        self._diag.set('success_rate', f'{rate:.2f}')
        self.get_logger().info('all scenarios done\n' + summary.table())
        if self.params.exit_when_done:
            threading.Thread(target=self._exit_when_acknowledged, name='sim-exit',
                             daemon=True).start()

    def _exit_when_acknowledged(self):
        # The car is parked for good: stop stepping and rendering first, so nothing publishes
        # into a context that is shutting down.
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._renderer.stop()
        # The final counts go out before the wait, so they are acknowledged too.
        self._diag.publish_final()
        # Reliable subscribers acknowledge on the writer's heartbeat: one deadline for all.
        deadline = time.monotonic() + self.params.ack_timeout_s
        for pub in (self._outcome_pub, self._summary_pub, self._diag.publisher):
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(seconds=left)):
                self.get_logger().warning(f'{pub.topic_name}: not every subscriber '
                                          'acknowledged')
        self.get_logger().info('exit_when_done: exiting')
        self.context.try_shutdown()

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
        if self._trace is not None:
            self._trace.close()
        super().destroy_node()


def _split(text):
    return [s.strip() for s in text.split(',') if s.strip()]


def _hang_up(signum, frame):
    # A closed terminal ends the sim as SIGTERM does, through destroy_node, which removes the
    # virtual Arduino's port link and port_file: left behind, the link would lead a bridge to
    # whatever pty takes the number next (monet_ros/vehicle/virtual_arduino.py).
    signal.raise_signal(signal.SIGTERM)


def main(args=None):
    """Entry point: ``ros2 run monet_ros sim`` / ``python -m monet_ros.nodes.sim``."""
    # spin_node's own handlers, set after this one, take precedence if it ever handles SIGHUP.
    signal.signal(signal.SIGHUP, _hang_up)
    sys.exit(spin_node(SimNode, args))


if __name__ == '__main__':
    main()

"""Closed loop through the real stack: the sim in scenario mode drives from the virtual
Arduino's PWM, which the serial bridge sets from /monet/command; pose and topology_map run on
the sim's scans. One short straight held-out scenario must end in success.

The nodes are those of `monet-ros up sim` with its own wiring (bringup.MODE_PARAMS): the bridge
takes the virtual Arduino's pty from the latched /sim/serial_port, opens only pseudo-terminals,
and is armed from the start. Nothing here touches the port. pose and topology_map get the sim's
world as map files, as `up sim` exports them (no random boxes: the scenarios place their own).

Two drivers: the shipped reference checkpoint (monet + interpreter; skipped until
monet_ros/reference/monet_ref.pt exists), and a scripted probe that steers along the corridor
from the stack's own /localization/pose (always runs: it proves the plumbing).
"""
import io
import json
import pathlib
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import Probe
from sensor_msgs.msg import Image
from std_msgs.msg import String

from monet_ros import bringup, reference
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

ROOT = pathlib.Path(__file__).resolve().parents[1]
REFERENCE = reference.CHECKPOINT       # monet_ros/reference/monet_ref.pt
# heldout's south corridor (centre line y = 1.2, 2.4 m wide), east-bound. The model drives the
# shipped scenario from the 'start' spawn (3.5, 1.2, 0) to (15, 1.2); the scripted driver one
# that starts 0.4 m right of the centre line, turned 8 deg further away from it, so it succeeds
# only if steering reaches the wheels with the right sign through bridge, board and PWM.
SCENARIO = 'st_south_east_bound'
OFFSET_NAME = 'st_offset_start'
OFFSET_FILE = f'''world: heldout
scenarios:
  - {{name: {OFFSET_NAME}, task: ST, start: [3.5, 0.8, -8], route: [[20, 1.2]],
     goal: [13, 1.2], max_route_deviation: 0.6}}
'''
CORRIDOR_Y = 1.2
DEEP = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)


def _params(scenarios, name, extra):
    """Per-node parameters of `monet-ros up sim` for one held-out scenario over the bridge."""
    params = {
        'sim': {'world': 'heldout', 'scenarios': scenarios, 'scenario_names': name,
                'settle_s': 1.5, 'exit_when_done': True},
    }
    for node, values in (extra or {}).items():
        params.setdefault(node, {}).update(values)
    return params


def _red_pixels(msg):
    pixels = conv.image_to_numpy(msg, encoding='rgb8', height=64, width=64)
    return int(np.sum((pixels[..., 0] > 200) & (pixels[..., 1] < 60) & (pixels[..., 2] < 60)))


def run_closed_loop(tmp_path, *, nodes, scenarios='heldout', name=SCENARIO, driver=None,
                    extra=None, timeout_s=75.0):
    """Start ``nodes`` of the sim mode as `up sim` does, run until the sim exits; return a dict.

    ``driver(probe)`` is called every 50 ms while the sim runs (a scripted driver publishes
    its command there). Everything started is stopped on the way out, also on failure.
    """
    params = _params(scenarios, name, extra)
    specs = [s for s in bringup.node_specs('sim', params=params, map_dir=tmp_path / 'maps')
             if s.name in nodes]
    assert [s.name for s in specs] == [n for n in bringup.MODES['sim'] if n in nodes]
    bridge = next(s.cmd for s in specs if s.name == 'serial_bridge')
    assert 'port_topic:=/sim/serial_port' in bridge and 'require_pty:=true' in bridge
    out = io.StringIO()
    sup = bringup.Supervisor(specs, out=out)
    with Probe('closed_loop_probe') as probe:
        probe.subscribe(String, '/sim/outcome', qos.DECISION)
        probe.subscribe(String, '/sim/scenario', qos.LATCHED)
        probe.subscribe(String, '/vehicle/mode', qos.LATCHED)
        probe.subscribe(PoseStamped, '/localization/pose', DEEP)
        probe.subscribe(Image, '/topology_map', DEEP)
        probe.subscribe(String, '/monet/decision/label', qos.DECISION)
        drive = driver(probe) if driver is not None else None
        status = None
        try:
            sup.start()
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and sup.procs['sim'].poll() is None:
                if drive is not None:
                    drive(probe)
                time.sleep(0.05)
            # A finished sim is a clean end of the run (bringup.FINITE_NODES); else time is up.
            status = sup.wait(timeout_s=0.5)
            probe.wait_for(lambda: probe.messages('/sim/outcome'), 5.0)
        finally:
            sup.stop()
    outcomes = [json.loads(m.data) for m in probe.messages('/sim/outcome')]
    return {'status': status, 'ended': sup.ended, 'output': out.getvalue(),
            'outcomes': outcomes, 'modes': [m.data for m in probe.messages('/vehicle/mode')],
            'poses': probe.messages('/localization/pose'), 'maps': probe.messages('/topology_map'),
            'labels': [m.data for m in probe.messages('/monet/decision/label')]}


def _check_success(run, name, min_distance_m):
    text = run['output'][-4000:]
    assert run['ended'] == ('sim', 0) and run['status'] == 0, text
    assert 'sim finished, stopping the other nodes' in run['output'], text
    assert [(o['name'], o['outcome']) for o in run['outcomes']] == [(name, 'success')], text
    row = run['outcomes'][0]
    assert row['goal_m'] <= 0.6 and row['distance_m'] > min_distance_m, row
    assert 'armed' in run['modes']
    # The topology map showed the route to the goal the sim published (red pixels ahead).
    assert run['maps'] and max(_red_pixels(m) for m in run['maps']) > 20
    return row


class CorridorDriver:
    """Steers back to the corridor centre line from the stack's localisation; fixed throttle."""

    def __init__(self, probe, *, throttle=0.7):
        self.pub = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        self.throttle = throttle

    def __call__(self, probe):
        steering, throttle = 0.0, 0.0
        scenario = probe.messages('/sim/scenario')
        poses = probe.messages('/localization/pose')
        if scenario and json.loads(scenario[-1].data)['phase'] == 'run' and poses:
            x, y, yaw, _ = conv.msg_to_pose(poses[-1])
            # Heading east: right of the line (y too small) steers left (positive, REP-103).
            steering = max(-1.0, min(1.0, 1.5 * (CORRIDOR_Y - y) - 1.5 * yaw))
            throttle = self.throttle
        self.pub.publish(conv.command_to_msg(
            steering, throttle, stamp_ns=probe.node.get_clock().now().nanoseconds))


def test_scripted_driver_reaches_the_goal_through_the_bridge(tmp_path):
    """sim + pose + topology_map + serial_bridge, a probe driving: success, then a clean end.

    The car starts off the centre line; the driver steers from the stack's localisation.
    """
    path = tmp_path / 'offset.yaml'
    path.write_text(OFFSET_FILE)
    run = run_closed_loop(tmp_path, nodes=('sim', 'pose', 'topology_map', 'serial_bridge'),
                          scenarios=str(path), name=OFFSET_NAME, driver=CorridorDriver,
                          extra={'sim': {'publish_camera': False}})
    row = _check_success(run, OFFSET_NAME, 8.0)
    assert len(run['poses']) > 100
    ys = [conv.msg_to_pose(m)[1] for m in run['poses']]
    # It started 0.4 m off (the stack localised it there) and ended on the line.
    assert min(ys) < CORRIDOR_Y - 0.35 and abs(ys[-1] - CORRIDOR_Y) < 0.1, (min(ys), ys[-1])
    print(f'scripted closed loop: {row["time_s"]:.2f} s, {row["distance_m"]:.2f} m, max '
          f'deviation {row["max_deviation_m"]:.3f} m')


def test_reference_model_reaches_the_goal(tmp_path):
    """The whole sim stack with the shipped reference MoNet driving: success, labels published.

    With the shipped decoder this is the default `up sim` (no model or decoder parameter).
    """
    from monet_ros.hashing import file_sha256
    from monet_ros.interpret.decoder import load_decoder

    # A corrupted or swapped file fails here; so does a decoder fitted on another checkpoint
    # (no stand-in decoder: the test drives exactly what `up sim` ships).
    reference.verify([REFERENCE.name, reference.ONNX.name, reference.DECODER.name])
    load_decoder(reference.DECODER, file_sha256(REFERENCE))
    # The shipped pair as `up sim` runs it by default: monet on monet_ref.onnx, the decoder
    # fitted on monet_ref.pt. The monet node announces the checkpoint SHA-256 its export
    # records, so the interpreter's default binding check passes and labels come out.
    run = run_closed_loop(tmp_path, nodes=bringup.MODES['sim'], extra={}, timeout_s=85.0)
    row = _check_success(run, SCENARIO, 10.0)
    assert run['labels'], run['output'][-3000:]
    print(f'reference closed loop: {row["time_s"]:.2f} s, max deviation '
          f'{row["max_deviation_m"]:.3f} m')

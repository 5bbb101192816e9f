"""Sim node scenario mode: scripted runs judged by the evaluator's rules, outcomes on topics."""
import json
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import diagnostic, NodeProcess, Probe
from std_msgs.msg import String

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.sim.evaluate import run_scenario
from monet_ros.sim.scenarios import load_scenarios

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

# heldout's south corridor (2.4 m wide, centre y = 1.2) from the 'start' spawn (3.5, 1.2, 0),
# one scripted command per scenario (see COMMANDS).
SCENARIOS = '''world: heldout
scenarios:
  - {name: straight, task: ST, spawn: start, route: [[20, 1.2]], goal: [7.5, 1.2]}
  - {name: wall, task: ST, spawn: start, route: [[20, 1.2]], goal: [12, 1.2]}
  - {name: weave, task: ST, spawn: start, route: [[20, 1.2]], goal: [12, 1.2],
     max_route_deviation: 0.3}
  - {name: wait, task: ST, spawn: start, route: [[20, 1.2]], goal: [12, 1.2], time_limit: 1.5}
  - {name: nan, task: LT, spawn: start, route: [[20, 1.2]], goal: [12, 1.2]}
'''
COMMANDS = {'straight': (0.0, 0.8), 'wall': (1.0, 0.6), 'weave': (0.3, 0.6), 'wait': (0.0, 0.0),
            'nan': (math.nan, 0.5)}
EXPECTED = {'straight': 'success', 'wall': 'collision', 'weave': 'off_route', 'wait': 'timeout',
            'nan': 'invalid_action'}
DEEP = QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT)
TRUTH = '/sim/ground_truth_pose'


def _scenario_file(tmp_path):
    path = tmp_path / 'five.yaml'
    path.write_text(SCENARIOS)
    return path


def _status(probe):
    s = diagnostic(probe, 'sim')
    return {} if s is None else s.values


def _state(probe):
    msgs = probe.messages('/sim/scenario')
    return json.loads(msgs[-1].data) if msgs else None


def test_scripted_driver_gets_every_outcome_in_order(tmp_path):
    """Five scenarios, one scripted command each: the outcomes are the evaluator's, in order.

    The driver (a probe) drives only while /sim/scenario says a scenario runs; the node resets
    the car for each, publishes /initialpose and the latched /route/goal, and exits 0 at the end.
    """
    path = _scenario_file(tmp_path)
    offline = {sc.name: run_scenario(lambda car, seed, c=COMMANDS[sc.name]: _Constant(c), sc)
               for sc in load_scenarios(path)}
    assert {n: r.outcome for n, r in offline.items()} == EXPECTED
    params = {'world': 'heldout', 'scenarios': str(path), 'settle_s': 0.5,
              'exit_when_done': True, 'publish_camera': False}
    with Probe('scenario_probe') as probe:
        probe.subscribe(String, '/sim/scenario', qos.LATCHED)
        probe.subscribe(String, '/sim/outcome', qos.DECISION)
        probe.subscribe(String, '/sim/summary', qos.LATCHED)
        probe.subscribe(PoseWithCovarianceStamped, '/initialpose', qos.COMMAND)
        probe.subscribe(PoseStamped, '/route/goal', qos.LATCHED)
        probe.subscribe(PoseStamped, TRUTH, DEEP)
        probe.subscribe(DiagnosticArray, '/diagnostics', qos.DIAGNOSTICS)
        cmd = probe.publisher(TwistStamped, '/monet/command', qos.COMMAND)
        with NodeProcess('sim', params=params) as node:
            deadline = time.monotonic() + 60.0
            while node.alive() and time.monotonic() < deadline:
                state = _state(probe)
                steering, throttle = 0.0, 0.0
                if state is not None and state['phase'] == 'run':
                    steering, throttle = COMMANDS[state['name']]
                cmd.publish(conv.command_to_msg(
                    steering, throttle, stamp_ns=probe.node.get_clock().now().nanoseconds))
                time.sleep(0.04)
            code = node.wait(20.0)
            assert code == 0, node.output
            probe.wait_for(lambda: len(probe.messages('/sim/outcome')) >= 5, 5.0)
    rows = [json.loads(m.data) for m in probe.messages('/sim/outcome')]
    assert [(r['name'], r['outcome']) for r in rows] == list(EXPECTED.items()), node.output
    assert [r['index'] for r in rows] == list(range(5)) and rows[0]['world'] == 'heldout'
    got = {r['name']: r for r in rows}
    # Steps are counted in sim time: a timeout is exact; driving times differ from the
    # offline run only by the command latency over DDS.
    assert got['wait']['time_s'] == offline['wait'].time_s and got['wait']['distance_m'] == 0.0
    assert abs(got['straight']['time_s'] - offline['straight'].time_s) < 0.6
    # One task label per judged control step, as the evaluator counts them.
    assert got['straight']['goal_m'] <= 0.6 and got['straight']['label_steps'] == {
        'ST': got['straight']['steps']}
    assert got['weave']['max_deviation_m'] > 0.3 and got['wall']['max_deviation_m'] < 1.2
    summary = json.loads(probe.messages('/sim/summary')[-1].data)
    assert summary['outcomes'] == {o: 1 for o in EXPECTED.values()}
    assert summary['per_task']['ST'] == {'success': 1, 'total': 4, 'rate': 0.25}
    assert summary['per_task']['LT'] == {'success': 0, 'total': 1, 'rate': 0.0}
    assert _state(probe)['phase'] == 'done'
    # Every reset announced the start pose (also while settling) and the goal node at (20, 1.2).
    starts = [_xy_yaw(m.pose.pose) for m in probe.messages('/initialpose')]
    assert len(starts) >= 5 and all(
        abs(x - 3.5) < 1e-9 and abs(y - 1.2) < 1e-9 and abs(yaw) < 1e-9 for x, y, yaw in starts)
    assert probe.messages('/initialpose')[0].header.frame_id == 'map'
    gx, gy, gyaw, _ = conv.msg_to_pose(probe.messages('/route/goal')[-1])
    assert (gx, gy) == (20.0, 1.2) and abs(gyaw) < 1e-9
    # Time runs on across resets: ground-truth stamps only increase.
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in probe.messages(TRUTH)]
    assert len(stamps) > 100 and all(b > a for a, b in zip(stamps, stamps[1:]))
    status = _status(probe)
    assert status.get('scenarios_done') == '5' and status.get('success') == '1', status


def _xy_yaw(pose):
    q = pose.orientation
    return (pose.position.x, pose.position.y,
            math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


class _Constant:
    def __init__(self, command):
        self.command = command

    def act(self, obs):
        return self.command


def _fails_with(params, *needles):
    with NodeProcess('sim', params={'publish_camera': False, **params}) as node:
        assert node.wait(20.0) == 1, node.output
    assert 'Traceback' not in node.output, node.output
    fatal = [line for line in node.output.splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and all(n in fatal[0] for n in needles), node.output


def test_bad_scenario_parameters_are_one_line(tmp_path):
    """Unknown names, a file of another world, a missing file: exit 1 with one clear line."""
    path = _scenario_file(tmp_path)
    _fails_with({'world': 'heldout', 'scenarios': str(path), 'scenario_names': 'straight,curly'},
                'curly', 'straight')
    _fails_with({'world': 'env1', 'scenarios': str(path)}, 'heldout', 'env1')
    _fails_with({'world': 'heldout', 'scenarios': str(tmp_path / 'nope.yaml')}, 'nope.yaml')
    _fails_with({'world': 'heldout', 'scenarios': str(path), 'tasks': 'RT'}, 'RT')

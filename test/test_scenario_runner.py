"""Scenario runner and judge: the sim node's scenario mode scores runs exactly as evaluate does."""
import dataclasses
import math

import numpy as np
import pytest

from monet_ros.sim.evaluate import run_scenario, scenario_seed
from monet_ros.sim.expert import expert_factory, ExpertConfig
from monet_ros.sim.judge import OUTCOMES, ScenarioJudge
from monet_ros.sim.realtime import RealtimeCar
from monet_ros.sim.scenario_runner import route_goal, ScenarioRunner
from monet_ros.sim.scenarios import available_scenario_files, load_scenarios
from monet_ros.sim.world import load_world


@pytest.fixture(scope='module')
def heldout():
    return {sc.name: sc for sc in load_scenarios('heldout', load_world('heldout', 0))}


class Recorder:
    """Wraps a policy and keeps every command it returned, one per control step."""

    def __init__(self, policy):
        self.policy = policy
        self.commands = []

    def act(self, obs):
        command = self.policy.act(obs)
        self.commands.append(command)
        return command


def _offline(scenarios, seed, factory):
    """evaluate.run_scenario per scenario (seeds as evaluate gives them) with the commands."""
    rows = []
    for k, sc in enumerate(scenarios):
        holder = {}

        def recording(car, s):
            holder['policy'] = Recorder(factory(car, s))
            return holder['policy']
        result = run_scenario(recording, sc, scenario_seed(seed, k))
        rows.append((result, holder['policy'].commands))
    return rows


def _replay(runner, commands_per_scenario, *, max_steps=200_000):
    """Step the runner with the recorded commands, each held for its control period."""
    per = runner.cfg.substeps_per_control
    events = []
    for _ in range(max_steps):
        if runner.done:
            break
        if runner.phase == 'run':
            commands = commands_per_scenario[runner.index]
            command = commands[min(runner._phase_steps // per, len(commands) - 1)]
            if not all(math.isfinite(v) for v in command):
                runner.invalid_action()
                continue
        else:
            command = (0.3, 1.0)       # ignored: neutral while settling
        runner.step(*command)
        events += runner.events()
    assert runner.done, 'the runner did not finish'
    return events + runner.events()


class Constant:
    """Always the same command."""

    def __init__(self, steering, throttle):
        self.command = (steering, throttle)

    def act(self, obs):
        return self.command


@pytest.mark.slow
@pytest.mark.parametrize('settle_s', [0.0, 0.55])
def test_runner_results_equal_the_evaluator(heldout, settle_s):
    """The same commands give the same ScenarioResult, field for field, labels included."""
    scenarios = [heldout['ca_upper_narrow'], heldout['si_t_east'], heldout['lt_south_to_spine']]
    noisy = expert_factory(ExpertConfig(steering_noise_std=0.05, perturb_rate_hz=0.3))
    offline = _offline(scenarios, 7, noisy)
    runner = ScenarioRunner(scenarios, seed=7, settle_s=settle_s)
    _replay(runner, [commands for _, commands in offline])
    for (expected, _), got in zip(offline, runner.results):
        assert dataclasses.asdict(got) == dataclasses.asdict(expected)
    assert [r.outcome for r in runner.results] == ['success'] * 3
    assert runner.summary().per_task()['all'] == {'success': 3, 'total': 3, 'rate': 1.0}


@pytest.mark.slow
def test_every_outcome_equals_the_evaluator(heldout):
    """Collision, off_route, timeout and invalid_action: same outcome, time and distance."""
    sc = heldout['lt_south_to_spine']
    cases = [(heldout['st_link_narrow'], (1.0, 0.6)), (sc, (0.0, 0.6)),
             (dataclasses.replace(heldout['st_link_narrow'], time_limit=1.0), (0.0, 0.0)),
             (heldout['st_link_narrow'], (math.nan, 0.5))]
    offline = []
    for k, (scenario, command) in enumerate(cases):
        offline += _offline([scenario], 3 + k, lambda car, s, c=command: Constant(*c))
    outcomes = [r.outcome for r, _ in offline]
    assert outcomes == ['collision', 'off_route', 'timeout', 'invalid_action']
    runner = ScenarioRunner([c[0] for c in cases], seed=0, settle_s=0.3)
    _replay(runner, [commands for _, commands in offline])
    for (expected, _), got in zip(offline, runner.results):
        assert (got.outcome, got.steps, got.time_s, got.distance_m) == \
            (expected.outcome, expected.steps, expected.time_s, expected.distance_m)
    assert runner.results[2].time_s == pytest.approx(1.0) and runner.results[2].steps == 15
    assert set(runner.summary().outcome_counts()) == set(OUTCOMES)


def test_events_settle_and_time_that_runs_on(heldout):
    """reset -> announce... -> start -> result per scenario, then done; neutral while settling."""
    scenarios = [dataclasses.replace(heldout['st_link_narrow'], time_limit=0.5),
                 dataclasses.replace(heldout['si_t_east'], time_limit=0.5)]
    runner = ScenarioRunner(scenarios, settle_s=1.0, announce_period_s=0.25)
    hz = runner.cfg.physics_hz
    events = runner.events()
    assert [(e.kind, e.index) for e in events] == [('reset', 0)]
    steps = {}
    log = []
    while not runner.done:
        runner.step(0.0, 1.0)              # full throttle: only a running scenario obeys it
        for e in runner.events():
            log.append(e.kind)
            steps.setdefault((e.kind, e.index), runner.car.steps)
            if e.kind == 'reset':
                assert np.allclose(runner.car.pose, e.scenario.start_pose)
        if runner.phase == 'settle':
            assert np.allclose(runner.car.pose, runner.scenario.start_pose)
    # 1 s of settling = 120 steps, and a frame falls on step 120; announces every 30 steps.
    assert steps[('start', 0)] == 120
    assert log[:4] == ['announce'] * 3 + ['start']
    # Judged at the end of each 8-step control period: 0.5 s is passed after 8 periods.
    assert steps[('result', 0)] - steps[('start', 0)] == 64
    assert runner.results[0].time_s == pytest.approx(64 / hz) and runner.results[0].steps == 8
    # The reset is at the result; time runs on across it (stamps never go back).
    assert steps[('reset', 1)] == steps[('result', 0)]
    assert steps[('start', 1)] - steps[('reset', 1)] == 120
    assert log.count('reset') == 1 and log[-2:] == ['result', 'done']
    assert [r.outcome for r in runner.results] == ['timeout', 'timeout']
    assert all(r.distance_m > 0.1 for r in runner.results)    # it drove only while running


def test_waiting_holds_the_first_settle_until_release(heldout):
    """With wait=True nothing starts until release(); the start pose is still announced."""
    runner = ScenarioRunner([heldout['st_link_narrow']], settle_s=0.25, wait=True,
                            announce_period_s=0.5)
    kinds = []
    for _ in range(600):
        runner.step(0.0, 1.0)
        kinds += [e.kind for e in runner.events()]
    assert runner.phase == 'settle' and 'start' not in kinds
    assert kinds.count('announce') == 10
    runner.release()
    released = runner.car.steps
    while runner.phase == 'settle':
        runner.step(0.0, 1.0)
        kinds += [e.kind for e in runner.events()]
    # 0.25 s = 30 steps of settling, then the next camera frame (every 8 steps) starts it.
    assert kinds[-1] == 'start' and runner.phase == 'run'
    assert runner.car.steps == 8 * math.ceil((released + 30) / 8)


def test_invalid_action_only_ends_a_running_scenario(heldout):
    """A non-finite command while settling is ignored; while running it ends the scenario."""
    runner = ScenarioRunner([heldout['st_link_narrow']], settle_s=0.5)
    assert runner.invalid_action() is False and runner.phase == 'settle'
    while runner.phase == 'settle':
        runner.step(0.0, 0.0)
    assert runner.invalid_action() is True
    assert runner.done and runner.results[0].outcome == 'invalid_action'


@pytest.mark.slow
def test_shipped_routes_are_what_the_topology_map_node_plans():
    """The stack plans the shortest path to one goal node: it must be the scenario's route."""
    for name in available_scenario_files():
        for sc in load_scenarios(name):
            gx, gy, gyaw = route_goal(sc)
            graph = sc.world.road_graph()
            goal = int(np.argmin(np.hypot(graph.nodes[:, 0] - gx, graph.nodes[:, 1] - gy)))
            assert np.allclose(graph.nodes[goal], (gx, gy))
            planned = graph.route(sc.start_pose, goal)
            assert planned.points.shape == sc.route.points.shape, sc.name
            assert np.allclose(planned.points, sc.route.points), sc.name
            d = sc.route.points[-1] - sc.route.points[-2]
            assert gyaw == pytest.approx(math.atan2(d[1], d[0]))


def test_bad_runner_input_is_refused(heldout):
    """No scenarios, or scenarios of two worlds, are clear errors."""
    with pytest.raises(ValueError, match='no scenarios'):
        ScenarioRunner([])
    env1 = load_scenarios('env1')[0]
    with pytest.raises(ValueError, match='several worlds'):
        ScenarioRunner([heldout['st_link_narrow'], env1])
    with pytest.raises(ValueError, match='settle_s'):
        ScenarioRunner([env1], settle_s=-1.0)


def test_realtime_car_reset_keeps_time_and_refuses_a_colliding_pose(heldout):
    """reset() moves the car into another world at rest; steps (stamps) go on."""
    a, b = heldout['st_link_narrow'], heldout['ca_upper_narrow']
    car = RealtimeCar(a.world, start_pose=a.start_pose)
    for _ in range(50):
        car.step(0.0, 1.0)
    assert car.vehicle.speed > 0.1
    car.reset(b.world, start_pose=b.start_pose, seed=1)
    assert car.steps == 50 and car.world is b.world and car.vehicle.speed == 0.0
    assert np.allclose(car.pose, b.start_pose)
    with pytest.raises(ValueError, match='collides'):
        car.reset(a.world, start_pose=(0.0, 0.0, 0.0))
    assert car.world is b.world and np.allclose(car.pose, b.start_pose)


def test_judge_needs_an_outcome_before_a_result(heldout):
    """result() before the run ended is an error, not a half-filled row."""
    judge = ScenarioJudge(heldout['st_link_narrow'])
    with pytest.raises(ValueError, match='no outcome'):
        judge.result(pose=(0.0, 0.0, 0.0), time_s=0.0, distance_m=0.0)
    assert judge.command(0.0, math.inf) == 'invalid_action' and judge.done

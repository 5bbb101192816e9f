"""Closed-loop evaluator, episode stepper and scenario files: outcomes, determinism, CLI."""
import dataclasses
import json

import numpy as np
import pytest

from monet_ros import cli
from monet_ros.sim.episode import EpisodeConfig, SimCar
from monet_ros.sim.evaluate import (controller_factory, ControllerDriver, episode_config_for,
                                    evaluate, EvaluationResults, load_policy, NetworkDriver,
                                    run_scenario, scenario_seed, SENSOR_NOISE)
from monet_ros.sim.expert import expert_factory, ExpertConfig
from monet_ros.sim.scenarios import (build_scenario, load_scenario_file, load_scenarios,
                                     ObstacleSpec, ScenarioError, ScenarioSpec)
from monet_ros.sim.tasks import TASKS
from monet_ros.sim.world import load_world

NS = 1_000_000_000


@pytest.fixture(scope='module')
def world():
    return load_world('heldout', 0)


@pytest.fixture(scope='module')
def heldout(world):
    return {sc.name: sc for sc in load_scenarios('heldout', world)}


class Constant:
    """A policy that always sends the same command."""

    def __init__(self, steering, throttle):
        self.command = (steering, throttle)

    def act(self, obs):
        return self.command


def constant(steering, throttle):
    return lambda car, seed: Constant(steering, throttle)


def short(sc, **changes):
    return dataclasses.replace(sc, **changes)


# ----- outcomes -------------------------------------------------------------------------------
def test_driving_into_the_wall_is_a_collision(heldout):
    result = run_scenario(constant(1.0, 0.6), heldout['st_link_narrow'])
    assert result.outcome == 'collision'
    assert result.time_s < 5.0


def test_standing_still_times_out(heldout):
    sc = short(heldout['st_link_narrow'], time_limit=1.0)
    result = run_scenario(constant(0.0, 0.0), sc)
    assert result.outcome == 'timeout'
    assert result.distance_m == 0.0
    assert result.steps == 15               # 1 s at 15 Hz
    assert result.time_s == pytest.approx(1.0)


@pytest.mark.slow
def test_going_straight_where_the_route_turns_is_off_route(heldout):
    # The route turns left into the spine at x = 20; the south corridor goes on east.
    result = run_scenario(constant(0.0, 0.6), heldout['lt_south_to_spine'])
    assert result.outcome == 'off_route'
    assert result.max_deviation_m > heldout['lt_south_to_spine'].spec.max_route_deviation


def test_non_finite_command_is_invalid(heldout):
    result = run_scenario(constant(float('nan'), 0.5), heldout['st_link_narrow'])
    assert result.outcome == 'invalid_action'


@pytest.mark.slow
def test_expert_succeeds_and_results_count_per_task(world, heldout):
    scenarios = [heldout['ca_upper_narrow'], heldout['si_t_east']]
    factories = {'expert': expert_factory(), 'still': constant(0.0, 0.0)}
    res = evaluate(factories['expert'], world, scenarios, seed=0, policy_name='expert')
    assert [r.outcome for r in res.scenarios] == ['success', 'success']
    table = res.per_task()
    assert table['CA'] == {'success': 1, 'total': 1, 'rate': 1.0}
    assert table['SI'] == {'success': 1, 'total': 1, 'rate': 1.0}
    assert table['ST'] == {'success': 0, 'total': 0, 'rate': None}
    assert table['all']['total'] == 2
    for r in res.scenarios:
        assert r.goal_m <= heldout[r.name].spec.goal_radius
        assert r.distance_m > 4.0
    text = res.table()
    assert 'ca_upper_narrow' in text and 'CA' in text
    assert json.loads(json.dumps(res.to_dict()))['outcomes']['success'] == 2
    still = evaluate(factories['still'], world, [short(heldout['si_t_east'], time_limit=0.5)])
    assert still.per_task()['SI'] == {'success': 0, 'total': 1, 'rate': 0.0}
    assert isinstance(still, EvaluationResults)


def test_scenarios_from_another_world_are_refused(heldout):
    with pytest.raises(ValueError, match='heldout'):
        evaluate(expert_factory(), 'env1', [heldout['si_t_east']])


def test_evaluate_builds_a_scenario_file_by_path(tmp_path):
    path = tmp_path / 'two.yaml'
    path.write_text('world: env1\nscenarios:\n'
                    '  - {name: a, task: ST, spawn: start, route: [[15, 1]], goal: [6, 1]}\n'
                    '  - {name: b, task: ST, spawn: start, route: [[15, 1]], goal: [6, 1], '
                    'time_limit: 0.5}\n')
    res = evaluate(expert_factory(), 'env1', str(path), seed=1)
    assert res.world == 'env1'
    assert [r.outcome for r in res.scenarios] == ['success', 'timeout']
    assert res.per_task()['ST'] == {'success': 1, 'total': 2, 'rate': 0.5}
    assert res.sim_steps == sum(r.steps for r in res.scenarios)


# ----- the episode stepper --------------------------------------------------------------------
@pytest.mark.slow
def test_seeded_episode_is_deterministic(heldout):
    sc = heldout['ca_south_weave']
    noisy = expert_factory(ExpertConfig(steering_noise_std=0.05, perturb_rate_hz=0.5))

    def trace(seed):
        car = SimCar(sc.world, sc.route, start_pose=sc.start_pose, seed=seed)
        policy = noisy(car, seed)
        out = []
        for _ in range(45):
            obs = car.observe()
            command = policy.act(obs)
            car.step(*command)
            out.append((obs.stamp_ns, *obs.pose, *command, float(obs.scan.ranges[540])))
        return out
    assert trace(7) == trace(7)
    assert trace(7) != trace(8)


def test_an_evaluation_seed_changes_the_camera_only_with_sensor_noise(heldout):
    """The default camera is noiseless and MoNet reads no scan, so evaluation seeds 0 and 1
    drove every MoNet scenario the same way (2026-12-24). With --sensor-noise each seed sees
    other frames, the same seed the same ones."""
    sc = heldout['ca_south_weave']

    def frames(seed, cfg):
        car = SimCar(sc.world, sc.route, start_pose=sc.start_pose, seed=seed, cfg=cfg)
        out = []
        for _ in range(3):
            out.append(car.observe().camera.copy())
            car.step(0.0, 0.3)
        return np.stack(out)
    noisy = episode_config_for(**{'camera_noise': SENSOR_NOISE['noise_std'],
                                  'brightness_jitter': SENSOR_NOISE['brightness_jitter']})
    assert np.array_equal(frames(0, None), frames(1, None))
    a, b = frames(0, noisy), frames(1, noisy)
    assert not np.array_equal(a, b)
    assert np.array_equal(a, frames(0, noisy))
    # Noise about the sensor's size, not a different scene.
    clean = frames(0, None).astype(float)
    assert 1.0 < np.abs(a - clean).mean() < 12.0
    assert episode_config_for(0.0, 0.0) is None
    with pytest.raises(ValueError, match='must be >= 0'):
        episode_config_for(-1.0, 0.0)


def test_stamps_rates_and_scan_ticks(heldout):
    sc = heldout['st_south_east_bound']
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    scans = []
    for _ in range(15):
        car.step(0.0, 0.5, on_scan=lambda stamp, scan: scans.append((stamp, scan)))
    # One second: 15 control steps of 8 physics steps at 120 Hz, 40 scans.
    assert car.stamp_ns == NS
    assert len(scans) == 40
    assert [s for s, _ in scans[:3]] == [25_000_000, 50_000_000, 75_000_000]
    assert scans[0][1].ranges.shape == (1081,)
    with pytest.raises(ValueError, match='whole multiple'):
        EpisodeConfig(physics_hz=100.0, control_hz=15.0)


def test_observation_renders_only_what_is_read(heldout):
    sc = heldout['ca_upper_narrow']
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    obs = car.observe()
    assert car._camera is None and car._lidar is None
    assert obs.task == 'ST'
    assert car._camera is None
    frame = obs.camera
    assert frame.shape == (480, 640) and frame.dtype == np.uint8
    assert obs.camera is frame                       # rendered once
    topology_map = obs.topology_map
    assert topology_map.shape == (64, 64, 3) and topology_map.dtype == np.uint8
    # The route ahead is drawn red: many pixels with red high and green low.
    assert np.sum((topology_map[..., 0] > 200) & (topology_map[..., 1] < 60)) > 20
    assert car._lidar is None
    with pytest.raises(ValueError, match='collides'):
        SimCar(sc.world, sc.route, start_pose=(10.0, 19.7, 0.0))


# ----- scenario files -------------------------------------------------------------------------
@pytest.mark.slow
def test_shipped_scenario_files_cover_every_task():
    counts = {}
    for name, minimum in (('heldout', 5), ('env1', 2), ('env2', 2)):
        data = load_scenario_file(name)
        assert data.world == name
        per_task = {t: sum(s.task == t for s in data.scenarios) for t in TASKS}
        assert min(per_task.values()) >= minimum, (name, per_task)
        counts[name] = per_task
        for sc in load_scenarios(name):
            assert sc.goal_s > sc.spec.goal_radius
            if sc.task == 'CA':
                assert len(sc.world.boxes) == len(sc.spec.obstacles) > 0
            else:
                assert sc.world.boxes == ()


def test_bad_scenarios_fail_with_a_clear_message(world):
    good = dict(name='x', task='ST', spawn='start', route=[(20.0, 1.2)], goal=(15.0, 1.2))
    build_scenario(ScenarioSpec(**good), world)
    cases = [
        (dict(task='XX'), 'not one of'),
        (dict(start=(3.5, 1.2, 0.0)), 'exactly one of spawn and start'),
        (dict(spawn='nowhere'), 'no spawn'),
        (dict(route=[(20.0, 5.0)]), 'from the nearest road-graph node'),
        (dict(spawn='', start=(18.0, 1.2, 0.0), route=[(1.2, 1.2)], goal=(5.0, 1.2)),
         'faces'),
        (dict(goal=(15.0, 2.0)), 'off the route'),
        (dict(obstacles=[ObstacleSpec(x=9.0, y=2.5)]), 'not wholly inside'),
        (dict(obstacles=[ObstacleSpec(x=3.6, y=1.2)]), 'start pose'),
    ]
    for change, message in cases:
        with pytest.raises(ScenarioError, match=message):
            build_scenario(ScenarioSpec(**{**good, **change}), world)


def test_scenario_file_errors(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('world: heldout\nscenarios:\n  - {name: a, task: ST, spawn: start, '
                    'route: [[20, 1.2]], colour: red}\n')
    with pytest.raises(ScenarioError, match='colour'):
        load_scenario_file(path)
    path.write_text('world: env1\nscenarios:\n  - {name: a, task: ST, spawn: start, '
                    'route: [[15, 1]]}\n')
    with pytest.raises(ScenarioError, match='written for world'):
        load_scenarios(path, load_world('heldout', 0))


# ----- command line and learnt policies -------------------------------------------------------
def test_cli_evaluate_writes_results(tmp_path, capsys):
    scenarios = tmp_path / 'one.yaml'
    scenarios.write_text('world: heldout\nscenarios:\n  - {name: tiny, task: ST, spawn: start, '
                         'route: [[20, 1.2]], goal: [7, 1.2]}\n')
    out = tmp_path / 'results.json'
    code = cli.main(['evaluate', '--world', 'heldout', '--scenarios', str(scenarios),
                     '--seed', '3', '--out', str(out), '--quiet'])
    assert code == 0
    data = json.loads(out.read_text())
    assert data['per_task']['ST'] == {'success': 1, 'total': 1, 'rate': 1.0}
    assert data['seed'] == 3 and data['policy'] == 'expert'
    assert data['sensor'] == {'noise_std': 0.0, 'brightness_jitter': 0.0}
    assert 'tiny' in capsys.readouterr().out
    # --sensor-noise is recorded with the results; an option names its own value over it.
    code = cli.main(['evaluate', '--world', 'heldout', '--scenarios', str(scenarios),
                     '--sensor-noise', '--brightness-jitter', '0.1', '--out', str(out),
                     '--quiet'])
    assert code == 0
    data = json.loads(out.read_text())
    assert data['sensor'] == {'noise_std': SENSOR_NOISE['noise_std'], 'brightness_jitter': 0.1}
    assert 'camera noise 2, brightness jitter 0.1' in capsys.readouterr().out
    assert cli.main(['evaluate', '--world', 'heldout', '--camera-noise', '-1']) == 2
    assert 'must be >= 0' in capsys.readouterr().err
    assert cli.main(['evaluate', '--world', 'nowhere']) == 2
    assert cli.main(['evaluate', '--policy', str(tmp_path / 'missing.pt')]) == 2
    assert 'missing.pt' in capsys.readouterr().err


@pytest.fixture(scope='module')
def tiny_model(tmp_path_factory):
    import torch

    from monet_ros.model.checkpoint import make_checkpoint, save_checkpoint
    from monet_ros.model.config import ModelConfig
    from monet_ros.model.network import build_model
    torch.manual_seed(0)
    cfg = ModelConfig(cnn_channels=8, attn_dim=8, map_feature_dim=8, planning_token_dim=8,
                      latent_dim=4, control_pre_hidden=(16,))
    model = build_model(cfg).eval()
    path = tmp_path_factory.mktemp('model') / 'tiny.pt'
    save_checkpoint(make_checkpoint(model=model, model_cfg=cfg), path)
    return model, path


@pytest.mark.slow
def test_model_and_onnx_policies_match_the_network(tiny_model, heldout):
    import torch

    from monet_ros.training.export_onnx import export_onnx
    model, path = tiny_model
    sc = heldout['si_t_east']
    car = SimCar(sc.world, sc.route, start_pose=sc.start_pose)
    obs = car.observe()
    from monet_ros.model.inference import Policy
    from monet_ros.navigation.topology_map import to_model_input
    from monet_ros.sensors.preprocess import preprocess_image
    driver = NetworkDriver(load_policy(path), keep_trace=True)
    assert isinstance(driver.policy, Policy)  # the monet node's class: one inference path
    steering, throttle = driver.act(obs)
    # By hand: the shared preprocessing, then the network itself.
    image = preprocess_image(obs.camera)[None, None]
    topology_map = to_model_input(obs.topology_map)[None]
    assert image.shape == (1, 1, 224, 224) and topology_map.shape == (1, 3, 64, 64)
    with torch.no_grad():
        out = model(torch.from_numpy(image), torch.from_numpy(topology_map))
    assert (steering, throttle) == pytest.approx(tuple(out.action[0].tolist()), abs=1e-6)
    assert -1.0 <= steering <= 1.0 and -1.0 <= throttle <= 1.0
    assert len(driver.trace) == 1
    np.testing.assert_allclose(driver.trace[0]['latent_decision'],
                               out.latent_decision[0].numpy(), atol=1e-6)
    onnx_path = path.with_suffix('.onnx')
    export_onnx(model, onnx_path)
    onnx_driver = NetworkDriver(load_policy(onnx_path))
    assert onnx_driver.policy.backend == 'onnx'
    assert onnx_driver.act(obs) == pytest.approx((steering, throttle), abs=1e-4)
    assert onnx_driver.trace == []  # no trace unless asked for
    with pytest.raises(ValueError, match='expert, controller, a .pt checkpoint or an .onnx'):
        load_policy(path.with_suffix('.txt'))


# ----- the conventional controller ------------------------------------------------------------
class _NoGroundTruth:
    """An observation that fails the test when the simulator's ground truth is read."""

    HIDDEN = ('pose', 'route_s', 'task', 'camera', 'topology_map', '_car', '_route_window')

    def __init__(self, obs):
        self._obs = obs

    def __getattr__(self, name):
        if name in self.HIDDEN:
            raise AssertionError(f'the controller read obs.{name}')
        return getattr(self._obs, name)


def _blind(factory):
    """Wrap a policy factory so its policies see only what the car has."""
    class Blind:
        def __init__(self, policy):
            self.policy = policy

        def act(self, obs):
            return self.policy.act(_NoGroundTruth(obs))
    return lambda car, seed: Blind(factory(car, seed))


@pytest.mark.slow
def test_controller_drives_held_out_scenarios_localised_without_ground_truth(world, heldout):
    """The controller localises from the scan and passes boxes, turns and narrow corridors."""
    names = ['ca_south_weave', 'ca_link_narrow', 'ca_west_center', 'rt_east_to_link']
    res = evaluate(_blind(controller_factory()), world, [heldout[n] for n in names], seed=0,
                   policy_name='controller')
    assert [r.outcome for r in res.scenarios] == ['success'] * len(names), res.table()
    assert res.per_task()['CA'] == {'success': 3, 'total': 3, 'rate': 1.0}
    for r in res.scenarios:
        assert r.max_deviation_m < heldout[r.name].spec.max_route_deviation


@pytest.mark.slow
def test_controller_driver_localises_within_centimetres(heldout):
    """Along the weave the localised pose stays near the truth and the boxes are passed."""
    drivers = []
    factory = controller_factory(keep_trace=True)

    def keep(car, seed):
        drivers.append(factory(car, seed))
        return drivers[-1]
    result = run_scenario(keep, heldout['ca_south_weave'])
    assert result.outcome == 'success'
    (driver,) = drivers
    assert isinstance(driver, ControllerDriver)
    error = [np.hypot(*(t['pose'][:2] - t['true_pose'][:2])) for t in driver.trace]
    assert max(error) < 0.1
    offsets = [t['status'].offset_m for t in driver.trace]
    assert min(offsets) < -0.2 and max(offsets) > 0.2   # right of one box, left of the other


@pytest.mark.slow
def test_controller_passes_the_south_boxes_with_the_run_seeds(heldout):
    """ca_south_right_pass and ca_south_weave with the seeds a whole heldout run gives them.

    Without odometry and without a motion hint the localiser ran ahead along the south
    corridor (constant velocity, never corrected there), took the car for being at the goal
    and stopped it there: two timeouts. The commands' dead reckoning keeps it on the car.
    """
    names = list(heldout)
    factory = controller_factory(keep_trace=True)
    for name in ('ca_south_right_pass', 'ca_south_weave'):
        drivers = []

        def keep(car, seed):
            drivers.append(factory(car, seed))
            return drivers[-1]
        result = run_scenario(keep, heldout[name], scenario_seed(0, names.index(name)))
        assert result.outcome == 'success', (name, result)
        (driver,) = drivers
        assert driver.motion == 'command'
        error = [np.hypot(*(t['pose'][:2] - t['true_pose'][:2])) for t in driver.trace]
        assert max(error) < 0.1, name


def test_controller_driver_motion_options(heldout):
    """Only the known motion hints, and driven() needs a step to apply to."""
    factory = controller_factory()
    car = SimCar(heldout['ca_south_weave'].world, heldout['ca_south_weave'].route,
                 start_pose=heldout['ca_south_weave'].start_pose)
    driver = factory(car, 0)
    with pytest.raises(RuntimeError, match='before the first act'):
        driver.driven(0.0, 0.0)
    steering, throttle = driver.act(car.observe())
    assert -1.0 <= steering <= 1.0 and 0.0 <= throttle <= 1.0
    driver.driven(0.5, 0.2)     # the hybrid drove another command: the hint takes that one
    assert driver.command_motion._commands[-1][1] == pytest.approx(0.2 * 1.5)
    with pytest.raises(ValueError, match='motion must be one of'):
        ControllerDriver(driver.localiser.map, car.pose, motion='odometry')


@pytest.mark.slow
def test_cli_evaluates_the_controller(tmp_path):
    scenarios = tmp_path / 'one.yaml'
    scenarios.write_text('world: heldout\nscenarios:\n  - {name: box, task: CA, spawn: start, '
                         'route: [[20, 1.2]], goal: [11, 1.2], obstacles: [{x: 7, y: 1.3, '
                         'length: 0.4, width: 0.5, yaw_deg: 0, height: 0.6}]}\n')
    out = tmp_path / 'results.json'
    code = cli.main(['evaluate', '--world', 'heldout', '--policy', 'controller', '--scenarios',
                     str(scenarios), '--out', str(out), '--quiet'])
    assert code == 0
    data = json.loads(out.read_text())
    assert data['policy'] == 'controller'
    assert data['per_task']['CA'] == {'success': 1, 'total': 1, 'rate': 1.0}

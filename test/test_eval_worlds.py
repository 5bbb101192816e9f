"""Evaluation worlds: heldout2 (final test) and val1 (tuning), their CA placements, the guard.

heldout2 and val1 are driven only to be judged. Their CA scenarios must between them hold every
kind of box placement (head on, off centre on both sides, close to the start, far ahead, the
narrowest and the widest corridor, two boxes in a row, a box just after a turn), measured here
from the files, and ``monet-ros collect`` must refuse to record them.
"""
import pathlib
import re

import numpy as np
import pytest
import yaml

from monet_ros import cli
from monet_ros.sim import expert as expert_module
from monet_ros.sim.collect import collect, CollectConfig, refuse_evaluation_world
from monet_ros.sim.evaluate import run_scenario
from monet_ros.sim.expert import expert_factory, ExpertConfig
from monet_ros.sim.geometry import Footprint
from monet_ros.sim.scenarios import load_scenario_file, load_scenarios
from monet_ros.sim.tasks import box_extents, TaskLabeler, TASKS, vertex_turns
from monet_ros.sim.world import (COLLECT_ALLOWED_EVALUATION_WORLDS, EVALUATION_WORLDS,
                                 load_world, WorldError, WORLDS_DIR)
from monet_ros.training import cli_export

ROOT = pathlib.Path(__file__).resolve().parents[1]
NEW = ('heldout2', 'val1')
# At least this many scenarios per task; CA: heldout2 exactly 7, val1 7 or more.
MINIMUM = {'heldout2': 5, 'val1': 3}
CAR_HALF_WIDTH = 0.5 * Footprint().width
# The free width a box must leave on its passing side: the narrowest of heldout's CA boxes
# (0.85 m); the expert keeps clearance_m from the box and wall_margin_m from the wall.
MIN_PASSAGE_M = 0.85


@pytest.fixture(scope='module')
def built():
    return {name: load_scenarios(name) for name in NEW}


def _degrees(world):
    degree = np.zeros(len(world.graph_nodes), dtype=int)
    for i, j in world.graph_edges:
        degree[i] += 1
        degree[j] += 1
    return degree


def _corridor_of(world, point):
    """Return the one corridor (spec) whose centreline ``point`` stands beside, off junctions."""
    hits = []
    for c in world.description.corridors:
        start, end = np.asarray(c.start, float), np.asarray(c.end, float)
        axis = (end - start) / np.hypot(*(end - start))
        rel = np.asarray(point, float) - start
        along, lateral = rel @ axis, rel[0] * axis[1] - rel[1] * axis[0]
        if 0.0 <= along <= np.hypot(*(end - start)) and abs(lateral) < 0.5 * c.width:
            hits.append(c)
    assert len(hits) == 1, (point, [c.name for c in hits])
    return hits[0]


def placements(scenario):
    """Return one dict per box of a CA scenario: geometry computed from the files.

    ``ahead``: arc length from the start pose to the box centre along the route; ``lateral``:
    the box centre's offset from the corridor centreline, + = left of the car; ``width``: the
    corridor's; ``gap``: the wider free passage beside the box; ``blocks``: a car on the
    centreline would touch it; ``after_turn``: metres past the last route vertex turning
    45 deg or more before the box (None without one).
    """
    route = scenario.route
    turn_s, turn = vertex_turns(route)
    turn_s = turn_s[np.abs(turn) >= np.deg2rad(45.0)]
    out = []
    for box in scenario.world.boxes:
        (ext,) = box_extents(route, box.corners())
        corridor = _corridor_of(scenario.world, (box.x, box.y))
        half = 0.5 * corridor.width
        before = turn_s[turn_s < ext.s_center]
        out.append({
            'ahead': ext.s_center,
            'lateral': 0.5 * (ext.lat_lo + ext.lat_hi),
            'width': corridor.width,
            'corridor': corridor.name,
            'gap': max(half - ext.lat_hi, ext.lat_lo + half),
            'blocks': ext.lat_lo < CAR_HALF_WIDTH and ext.lat_hi > -CAR_HALF_WIDTH,
            'after_turn': float(ext.s_center - before[-1]) if len(before) else None,
        })
    return out


# ----- the worlds ------------------------------------------------------------------------------
@pytest.mark.parametrize('name', NEW)
def test_evaluation_world_loads_with_every_junction_kind(name):
    world = load_world(name)
    assert world.name == name and name in EVALUATION_WORLDS
    widths = [c.width for c in world.description.corridors]
    assert min(widths) == 1.5 and max(widths) == 3.0
    degree = _degrees(world)
    assert np.sum(degree == 4) >= 1 and np.sum(degree == 3) >= 2 and np.sum(degree == 1) >= 1
    # No seeded boxes: every run seed builds the same scenarios.
    assert all(load_world(name, seed).boxes == () for seed in (0, 1, 7))
    for spawn, pose in world.spawns.items():
        assert not world.collides(pose), spawn
    assert max(world.size) < 60


def test_evaluation_layouts_differ_from_every_other_world():
    layouts = {}
    for name in ('env1', 'env2', 'heldout', *NEW):
        world = load_world(name)
        layouts[name] = {(tuple(c.start), tuple(c.end)) for c in world.description.corridors}
    for name in NEW:
        for other, layout in layouts.items():
            if other != name:
                # Not one corridor in common with any other world.
                assert not layouts[name] & layout, (name, other)


@pytest.mark.parametrize('name', NEW)
def test_scenarios_follow_the_road_graph_and_exercise_their_task(name, built):
    data = load_scenario_file(name)
    per_task = {t: sum(s.task == t for s in data.scenarios) for t in TASKS}
    assert min(per_task[t] for t in ('ST', 'SI', 'LT', 'RT')) >= MINIMUM[name], per_task
    assert per_task['CA'] == 7 if name == 'heldout2' else per_task['CA'] >= 7
    for sc in built[name]:
        graph = sc.world.road_graph()
        # Past its first point (the start, projected) the route runs node to node on edges.
        ids = [int(np.argmin(np.hypot(*(graph.nodes - p).T))) for p in sc.route.points[1:]]
        assert np.allclose(graph.nodes[ids], sc.route.points[1:]), sc.name
        edges = {frozenset(e) for e in graph.edges}
        assert all(frozenset(e) in edges for e in zip(ids, ids[1:])), sc.name
        # The route is the one the topology-map node plans to its last node.
        planned = graph.route(sc.start_pose, ids[-1])
        assert np.allclose(planned.points, sc.route.points), sc.name
        labels = set(TaskLabeler(sc.route, graph, sc.world.boxes).labels_along(
            np.arange(0.0, sc.goal_s, 0.05)))
        assert sc.task in labels, (sc.name, labels)
        if sc.task == 'ST':
            assert labels == {'ST'}, sc.name
        if sc.task == 'CA':
            assert len(sc.world.boxes) == len(sc.spec.obstacles) > 0
        else:
            assert sc.world.boxes == () and 'CA' not in labels, sc.name


@pytest.mark.parametrize('name', NEW)
def test_ca_scenarios_cover_every_box_placement(name, built):
    rows = {sc.name: placements(sc) for sc in built[name] if sc.task == 'CA'}
    boxes = [b for bs in rows.values() for b in bs]
    for b in boxes:
        assert b['blocks'], b                    # in the car's way on the centreline ...
        assert b['gap'] >= MIN_PASSAGE_M, b      # ... with a passable gap beside it
    assert any(abs(b['lateral']) <= 0.05 for b in boxes)                   # head on
    assert any(b['lateral'] >= 0.15 for b in boxes)                        # off centre, left
    assert any(b['lateral'] <= -0.15 for b in boxes)                       # off centre, right
    assert any(1.2 <= b['ahead'] <= 1.8 for b in boxes)                    # close to the start
    assert sum(5.0 <= b['ahead'] <= 8.0 for b in boxes) >= 2               # far ahead
    assert min(b['width'] for b in boxes) == 1.5                           # narrowest ...
    assert max(b['width'] for b in boxes) == 3.0                           # ... to widest
    assert len({b['width'] for b in boxes}) >= 5
    assert any(len(bs) == 2 for bs in rows.values())                       # two in a row
    assert any(b['after_turn'] is not None and 1.5 <= b['after_turn'] <= 3.0
               for b in boxes)                                             # after a turn


@pytest.mark.parametrize('name', NEW)
def test_every_ca_box_needs_the_avoidance(name, built, monkeypatch):
    # Without its lateral shifts the expert drives into every box: each CA scenario blocks.
    monkeypatch.setattr(expert_module._RouteGeometry, '_shift_for', lambda self, ext: None)
    for sc in built[name]:
        if sc.task == 'CA':
            assert run_scenario(expert_factory(), sc).outcome == 'collision', sc.name


# The full tables run with `monet-ros evaluate --world heldout2|val1 --policy expert` (every
# scenario passes); here per world the hardest CA placements (closest to the start, narrowest
# corridor, two boxes, after a turn) and a narrow-corridor turn.
SAMPLE = {
    'heldout2': ['ca_mid_close_start_right', 'ca_north_narrow_left', 'ca_upper_two_boxes',
                 'ca_column_after_left_turn', 'lt_nw_corner_narrow'],
    'val1': ['ca_front_close_start_left', 'ca_rib28_narrow_right', 'ca_rib34_two_boxes',
             'ca_rib14_after_right_turn', 'si_rib28_fourway_north'],
}


@pytest.mark.parametrize('name', NEW)
def test_expert_passes_a_sample_of_each_world(name, built):
    scenarios = {sc.name: sc for sc in built[name]}
    for k, scenario_name in enumerate(SAMPLE[name]):
        sc = scenarios[scenario_name]
        result = run_scenario(expert_factory(ExpertConfig()), sc, seed=k)
        assert result.outcome == 'success', (scenario_name, result)
        assert result.label_steps.get(sc.task, 0) > 0, scenario_name


# ----- the guard -------------------------------------------------------------------------------
def test_evaluation_world_lists():
    assert set(NEW) | {'heldout'} <= set(EVALUATION_WORLDS)
    assert set(COLLECT_ALLOWED_EVALUATION_WORLDS) == {'heldout'}
    # export-onnx still checks int8 error on heldout, and calibrates on training worlds only.
    assert cli_export.SIM_EVALUATION_WORLDS == ('heldout',)
    assert not set(cli_export.SIM_CALIBRATION_WORLDS) & set(EVALUATION_WORLDS)


@pytest.mark.parametrize('name', NEW)
def test_collecting_an_evaluation_world_is_refused(name, tmp_path, capsys):
    out = tmp_path / 'bag'
    with pytest.raises(WorldError, match=f"world '{name}' is an evaluation world"):
        collect(CollectConfig(world=name, minutes=0.01), out)
    assert not out.exists()
    # A copy under another name, with boxes added (as tools/reference_worlds copies env1), too.
    data = yaml.safe_load((WORLDS_DIR / f'{name}.yaml').read_text())
    corridor = data['corridors'][0]['name']
    data.update(name=f'{name}_boxes',
                obstacle_areas=[{'corridor': corridor, 'along': [20, 24], 'count': [1, 1]}])
    copy = tmp_path / f'{name}_boxes.yaml'
    copy.write_text(yaml.safe_dump(data))
    with pytest.raises(WorldError, match=f"a copy of the evaluation world '{name}'"):
        collect(CollectConfig(world=str(copy), minutes=0.01), out)
    # The command line: exit 2 with one line, nothing written.
    assert cli.main(['collect', '--out', str(out), '--world', name, '--minutes', '0.01']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'never recorded for training' in err[0], err
    assert not out.exists()


def test_training_worlds_and_heldout_may_be_collected():
    # heldout: tools/build_study_data.sh records its frames (ds_heldout) for the analysis only.
    no_boxes = {'obstacles': {'total': 0}}   # the layout is what counts, not the boxes
    for world in ('env1', 'env2', 'heldout', *sorted((ROOT / 'tools/reference_worlds').glob(
            '*.yaml'))):
        refuse_evaluation_world(world, load_world(world, overrides=no_boxes))


def _logical_lines(path):
    # Shell continuations joined, so `collect ... \` + `--world heldout2` is one line.
    return path.read_text(encoding='utf-8', errors='replace').replace('\\\n', ' ').splitlines()


def test_nothing_records_heldout2_or_trains_on_it():
    """tools/, config/, study/*.yaml: heldout2 (and val1) only ever as an evaluation target."""
    files = [p for p in (ROOT / 'tools').rglob('*') if p.is_file()]
    files += [p for p in (ROOT / 'config').rglob('*') if p.is_file()]
    files += sorted((ROOT / 'study').glob('*.yaml'))
    assert files
    word = re.compile(r'\b(heldout2|val1)\b')
    for path in files:
        for line in _logical_lines(path):
            if word.search(line):
                assert not re.search(r'collect|build-dataset|build_dataset|\bdata\b', line), \
                    (str(path), line)
        if 'collect' in path.name and path.suffix in ('.yaml', '.yml'):
            assert not word.search(path.read_text()), path


def test_heldout_scenarios_build_for_every_world_seed():
    """A scenario's own boxes are checked against the walls, not the seed's random boxes."""
    from monet_ros.sim.scenarios import load_scenarios
    from monet_ros.sim.world import load_world
    for seed in range(40):      # 9 of these seeds failed while random boxes were in the way
        assert len(load_scenarios('heldout', load_world('heldout', seed), seed)) == 35

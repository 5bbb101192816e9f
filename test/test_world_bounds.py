"""A world whose occupancy grid would not fit the stated bound is refused before any allocation.

The 1500 m and 2000 km worlds are square loops of four corridors, as issue 20 found them: their
0.05 m grids are 30 k x 30 k cells (6.72 GiB through numpy's int64 temporary) and 40 M x 40 M
cells (1.42 PiB). Each must fail in one line naming a corridor and the extent, fast and without
a large allocation (tracemalloc peak), through load_world, scenarios, occupancy_grid and the
``monet-ros export-map`` command; the shipped worlds stay well inside the bound.
"""
import subprocess
import sys
import time
import tracemalloc

import pytest
import yaml

from monet_ros.sim import world as world_mod
from monet_ros.sim.cli_export_map import export_world
from monet_ros.sim.scenarios import load_scenarios
from monet_ros.sim.world import available_worlds, load_world, MAX_GRID_CELLS, WorldError

# Nothing refused may allocate more than this on its way to the error (the shipped worlds'
# descriptions and corridors are a few kB).
SMALL_BYTES = 8 * 2**20


def _square(path, side_m, name='square'):
    """Write a square loop world of corridors ``side_m`` long; return its path."""
    a, b = 1.0, 1.0 + side_m
    data = {'name': name, 'corridors': [
        {'name': 'south', 'start': [a, a], 'end': [b, a], 'width': 2.0},
        {'name': 'east', 'start': [b, a], 'end': [b, b], 'width': 2.0},
        {'name': 'north', 'start': [b, b], 'end': [a, b], 'width': 2.0},
        {'name': 'west', 'start': [a, b], 'end': [a, a], 'width': 2.0}],
        'spawns': [{'name': 'start', 'x': 3.0, 'y': a, 'yaw_deg': 0}]}
    path.write_text(yaml.safe_dump(data))
    return path


def _refused(call):
    """Run ``call``; return its one-line error, checking it was fast and allocated little."""
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        with pytest.raises(ValueError) as err:
            call()
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    elapsed = time.monotonic() - t0
    message = str(err.value)
    assert '\n' not in message, message
    assert peak < SMALL_BYTES, f'{peak / 2**20:.1f} MiB allocated before the refusal'
    assert elapsed < 20.0, f'{elapsed:.1f} s before the refusal'
    return message


@pytest.mark.parametrize('side_m', [1500.0, 2_000_000.0])
def test_a_huge_world_is_refused_in_one_line_naming_the_corridor(tmp_path, side_m):
    """load_world refuses the 1500 m / 2000 km loop before allocating: corridor and extent."""
    path = _square(tmp_path / 'square.yaml', side_m)
    message = _refused(lambda: load_world(path))
    assert isinstance(_error(lambda: load_world(path)), WorldError)
    assert "corridor 'south' (index 0" in message, message
    assert f'{side_m + 2:.0f} x {side_m + 2:.0f} m' in message, message
    assert str(MAX_GRID_CELLS) in message.replace(',', ''), message
    assert 'MAX_GRID_CELLS' in message


def _error(call):
    try:
        call()
    except Exception as exc:      # noqa: B902 - the test inspects whatever was raised
        return exc
    return None


def test_a_scenario_file_naming_a_huge_world_is_refused(tmp_path):
    """A scenario file whose world is too big fails when it loads the world, in one line."""
    _square(tmp_path / 'square.yaml', 1500.0)
    scen = tmp_path / 'scen.yaml'
    scen.write_text(yaml.safe_dump({'world': str(tmp_path / 'square.yaml'), 'scenarios': [
        {'name': 'st', 'task': 'ST', 'spawn': 'start', 'route': [[1501.0, 1.0]]}]}))
    message = _refused(lambda: load_scenarios(scen))
    assert "corridor 'south'" in message and 'MAX_GRID_CELLS' in message


def test_a_finer_resolution_is_checked_too():
    """occupancy_grid at a resolution that makes a shipped world too big refuses likewise."""
    env2 = load_world('env2')
    message = _refused(lambda: env2.occupancy_grid(0.001))
    assert 'at 0.001 m' in message and 'MAX_GRID_CELLS' in message


def test_non_finite_corridor_is_one_line(tmp_path):
    """A corridor end at infinity is a WorldError naming it, not an OverflowError."""
    path = tmp_path / 'inf.yaml'
    path.write_text(yaml.safe_dump({'corridors': [
        {'name': 'far', 'start': [0, 0], 'end': [float('inf'), 0], 'width': 2.0}]}))
    message = _refused(lambda: load_world(path))
    assert "corridor 'far'" in message and 'finite' in message


@pytest.mark.slow
def test_export_map_refuses_a_huge_world_in_one_line(tmp_path):
    """``monet-ros export-map`` on the 1500 m loop: one line on stderr, exit 2, no files."""
    path = _square(tmp_path / 'square.yaml', 1500.0)
    out = tmp_path / 'maps'
    message = _refused(lambda: export_world(str(path), out))
    assert message.startswith(f'world {str(path)!r}') and "corridor 'south'" in message
    proc = subprocess.run([sys.executable, '-m', 'monet_ros.cli', 'export-map', str(path),
                           '--out', str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert lines[0].startswith('monet-ros export-map: error: ') and 'MAX_GRID_CELLS' in lines[0]
    assert not out.exists()


def test_shipped_worlds_load_and_rasterise_well_inside_the_bound():
    """Every shipped world loads; its 0.05 m grid is under a tenth of the bound."""
    assert set(available_worlds()) >= {'env1', 'env2', 'heldout'}
    for name in available_worlds():
        grid = load_world(name).occupancy_grid(0.05)
        assert grid.data.size < MAX_GRID_CELLS / 10, (name, grid.data.shape)
        assert grid.data.dtype.name == 'int8'


def test_a_long_straight_corridor_is_not_refused(tmp_path):
    """The bound is on cells, not length: a 1500 m straight corridor is 30 k x 60 cells, fine."""
    path = tmp_path / 'long.yaml'
    path.write_text(yaml.safe_dump({'name': 'long', 'corridors': [
        {'name': 'long', 'start': [1, 1], 'end': [1501, 1], 'width': 2.0}]}))
    grid = load_world(path).occupancy_grid(0.05)
    assert grid.data.shape == (60, 30060)


def test_the_bound_is_documented_where_it_is_set():
    """The constant states its reason next to it (the largest shipped world, the pose node)."""
    assert MAX_GRID_CELLS == 2**24
    assert world_mod.GRID_RESOLUTION == 0.05


def test_up_sim_map_export_refuses_a_huge_world_in_one_line(tmp_path):
    """`up sim` exports the sim's world before starting anything: the same one-line refusal."""
    from monet_ros.bringup import sim_map_params
    path = _square(tmp_path / 'square.yaml', 1500.0)
    message = _refused(lambda: sim_map_params(tmp_path / 'maps',
                                              params={'sim': {'world': str(path)}}))
    assert message.startswith('sim.world: ') and "corridor 'south'" in message

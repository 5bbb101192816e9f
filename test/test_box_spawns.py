"""Box spawns (issue 22): collect can start the car close before a box, facing it."""
import numpy as np
import pytest

from monet_ros.sim.collect import box_spawn, collect, CollectConfig, turn_box_spawn
from monet_ros.sim.world import load_world

BOX_WORLD = 'tools/reference_worlds/env1_boxes.yaml'


def _ahead(world, pose):
    """Distances along the car's heading to the boxes it faces (within 1.5 m across)."""
    heading = np.array([np.cos(pose[2]), np.sin(pose[2])])
    out = []
    for box in world.boxes:
        rel = np.array([box.x, box.y]) - pose[:2]
        along = rel @ heading
        if along > 0 and abs(heading[0] * rel[1] - heading[1] * rel[0]) < 1.5:
            out.append(along)
    return out


def test_a_box_spawn_faces_a_box_at_the_chosen_distance():
    """Every spawn is clear, in a corridor, and has a box 0.8-3 m ahead (box centre).

    Along the car's heading, which is within a few degrees of the corridor's: 0.75 m, not 0.8.
    """
    world = load_world(BOX_WORLD, 3)
    rng = np.random.default_rng(0)
    poses = [box_spawn(world, rng, 0.8, 3.0) for _ in range(40)]
    assert all(p is not None for p in poses)
    for pose in poses:
        assert world.is_free(pose[None, :2])[0] and not world.collides(pose)
        assert any(0.75 <= d <= 3.0 + 0.35 for d in _ahead(world, pose)), pose


def test_a_world_without_boxes_has_no_box_spawn():
    """No box, no box spawn: collect falls back to the named spawns."""
    world = load_world('heldout', 0)
    from monet_ros.sim.scenarios import with_boxes
    assert box_spawn(with_boxes(world, []), np.random.default_rng(0), 0.8, 3.0) is None


def test_a_turn_spawn_faces_a_junction_onto_the_box_corridor():
    """One box in cross15 (x = 15), 3 m north of the south corridor and 4 m south of the middle.

    Every spawn stands 2-5 m before one of those two junctions, on the south corridor (either
    side of x = 15, facing it) or on the middle one (it starts at x = 15: from the east only),
    never in the box's own corridor.
    """
    from monet_ros.sim.scenarios import with_boxes
    from monet_ros.sim.world import Box
    world = with_boxes(load_world(BOX_WORLD, 3), [Box(15.0, 4.0, 0.5, 0.5, 0.0, 0.6)])
    rng = np.random.default_rng(0)
    poses = [turn_box_spawn(world, rng, 2.0, 5.0) for _ in range(60)]
    assert all(p is not None for p in poses)
    places = set()
    for x, y, yaw in poses:
        assert world.is_free(np.array([[x, y]]))[0] and not world.collides(np.array([x, y, yaw]))
        heading = np.array([np.cos(yaw), np.sin(yaw)])
        if abs(y - 1.0) < 0.6:      # the south corridor, facing (15, 1)
            assert 2.0 - 0.05 <= abs(15.0 - x) <= 5.0 + 0.05, (x, y)
            assert heading @ np.array([np.sign(15.0 - x), 0.0]) > 0.99
            places.add('south west' if x < 15 else 'south east')
        else:                       # the middle corridor, from the east, facing (15, 8)
            assert abs(y - 8.0) < 0.6 and 17.0 - 0.05 <= x <= 20.0 + 0.05, (x, y)
            assert heading @ np.array([-1.0, 0.0]) > 0.99
            places.add('middle')
    assert places == {'south west', 'south east', 'middle'}


def test_no_junction_near_a_box_is_no_turn_spawn():
    """A box far from every junction (30 m along the south corridor's 69 m) gives none."""
    from monet_ros.sim.scenarios import with_boxes
    from monet_ros.sim.world import Box
    world = with_boxes(load_world(BOX_WORLD, 3), [Box(35.0, 1.0, 0.5, 0.5, 0.0, 0.6)])
    assert turn_box_spawn(world, np.random.default_rng(0), 2.0, 5.0) is None


@pytest.mark.slow
def test_box_spawns_and_respawns_recur_in_a_recording(tmp_path):
    """share 1 and respawn_every_s 4: a box spawn every drive, most frames avoidance."""
    cfg = CollectConfig(world=BOX_WORLD, seed=3, minutes=0.25, box_spawn_share=1.0,
                        respawn_every_s=4.0, fsync=False)
    summary = collect(cfg, tmp_path / 'bag')
    assert summary.box_spawns >= 3 and summary.respawns >= 2
    assert summary.tasks.get('CA', 0) > summary.frames / 2, summary.tasks
    # Turn spawns recur the same way.
    cfg = CollectConfig(world=BOX_WORLD, seed=3, minutes=0.25, box_turn_share=1.0,
                        respawn_every_s=4.0, fsync=False)
    assert collect(cfg, tmp_path / 'turns').box_spawns >= 3


@pytest.mark.parametrize('bad', [{'box_spawn_share': 1.5}, {'box_spawn_min_m': 0.0},
                                 {'box_spawn_min_m': 3.0, 'box_spawn_max_m': 1.0},
                                 {'respawn_every_s': -1.0}, {'box_turn_share': -0.1},
                                 {'box_turn_min_m': 6.0, 'box_turn_max_m': 5.0}])
def test_bad_box_spawn_settings_are_refused(bad):
    """Out-of-range settings are a ValueError naming the field."""
    with pytest.raises(ValueError, match=next(iter(bad))):
        CollectConfig(**bad)


def test_a_crossing_beyond_the_box_corridors_end_is_no_junction():
    """A line that crosses the box corridor's extension 1.5 m past its end meets no corridor."""
    from types import SimpleNamespace as NS

    class Plain:
        def __init__(self, corridors, box):
            self.boxes, self.description = [box], NS(corridors=corridors)

        def is_free(self, xy):
            return np.ones(len(xy), bool)

        def collides(self, pose):
            return False

    box = NS(x=9.5, y=0.0)
    home = NS(start=(0.0, 0.0), end=(10.0, 0.0), width=2.0)
    for x, expected in ((7.0, True), (12.0, False)):
        cross = NS(start=(x, -6.0), end=(x, 6.0), width=2.0)
        pose = turn_box_spawn(Plain([home, cross], box), np.random.default_rng(0), 2.0, 5.0)
        assert (pose is not None) == expected, x
        if expected:
            assert abs(pose[0] - x) < 0.5 and 2.0 - 0.01 <= abs(pose[1]) <= 5.0 + 0.01

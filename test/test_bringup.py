"""monet-ros up's supervisor: command lines per mode, and how a run ends and is reported."""
import io
import os
import pathlib
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pytest
import yaml

from monet_ros import bringup
from monet_ros.bags import messages as m
from monet_ros.bags.writer import BagWriter
from monet_ros.navigation.map_files import load_map_server_map, load_road_graph
from monet_ros.sim.world import load_world


def _spec(name, code, finite=False):
    return bringup.NodeSpec(name=name, cmd=[sys.executable, '-c', code], finite=finite)


SLEEPER = 'import time\nwhile True: time.sleep(0.1)'


def _stopped_once_ready(sup, out):
    """Start ``sup``, wait until a node printed 'ready', stop it (status 0); return the output."""
    sup.start()
    deadline = time.monotonic() + 60.0
    while 'ready' not in out.getvalue() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sup.wait(timeout_s=0.1) == 0
    return out.getvalue()


@pytest.mark.slow
def test_a_dying_node_stops_the_others_and_is_named():
    """When one node exits with an error, the rest are stopped and the message names it."""
    out = io.StringIO()
    specs = [_spec('alpha', SLEEPER),
             _spec('beta', 'import sys, time; time.sleep(0.5); print("model file missing");'
                           ' sys.exit(3)')]
    sup = bringup.Supervisor(specs, out=out, env={'PATH': ''})
    sup.start()
    status = sup.wait(timeout_s=30)
    text = out.getvalue()
    assert status == 1
    assert sup.ended == ('beta', 3)
    assert 'node beta exited with status 3' in text and 'model file missing' in text
    assert 'while stopping' not in text, text   # beta had ended before the stop
    assert all(p.poll() is not None for p in sup.procs.values())


@pytest.mark.slow
def test_a_node_that_fails_its_stop_is_named():
    """A node that ends with an error status on SIGTERM (its stop watchdog gives 1,
    nodes/runner.py) is named: an orderly stop ends with 0."""
    failing = ('import signal, sys, time\n'
               'signal.signal(signal.SIGTERM, lambda *a: sys.exit(1))\n'
               'print("ready", flush=True)\n'
               'while True: time.sleep(0.1)')
    out = io.StringIO()
    sup = bringup.Supervisor([_spec('failing', failing), _spec('fine', SLEEPER)], out=out,
                             env={})
    text = _stopped_once_ready(sup, out)
    assert 'monet-ros up: failing ended with status 1 while stopping' in text, text
    assert 'fine ended' not in text, text


@pytest.mark.slow
def test_finite_node_finishing_is_a_clean_end():
    """Replay reaching the end of its bag ends the run with status 0."""
    out = io.StringIO()
    sup = bringup.Supervisor([_spec('replay', 'print("done")', finite=True),
                              _spec('pose', SLEEPER)], out=out, env={})
    sup.start()
    assert sup.wait(timeout_s=30) == 0
    assert 'replay finished' in out.getvalue()
    assert all(p.poll() is not None for p in sup.procs.values())


@pytest.mark.slow
def test_time_limit_stops_everything_even_a_node_ignoring_sigint():
    """A node that ignores SIGINT and SIGTERM is killed after the stop timeout, and first
    says where its threads are (monet_ros/stackdump.py, registered as every node does)."""
    stubborn = ('import signal, time\nfrom monet_ros import stackdump\nstackdump.enable()\n'
                'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
                'signal.signal(signal.SIGTERM, signal.SIG_IGN)\n'
                'def stuck_in_its_shutdown():\n'
                '    print("ready", flush=True)\n'
                '    while True: time.sleep(0.1)\n'
                'stuck_in_its_shutdown()')
    out = io.StringIO()
    sup = bringup.Supervisor([_spec('stubborn', stubborn)], out=out, env={},
                             stop_timeout_s=1.0)
    text = _stopped_once_ready(sup, out)
    assert 'stubborn ignored SIGTERM for 1 s; where its threads are:' in text, text
    assert 'in stuck_in_its_shutdown' in text, text
    assert text.index('in stuck_in_its_shutdown') < text.index('killing stubborn'), text
    assert sup.procs['stubborn'].poll() is not None


def test_stopping_a_node_that_is_still_starting_prints_no_traceback():
    """Stopped while it imports (no handler of its own yet), a node ends quietly."""
    out = io.StringIO()
    starting = 'print("importing", flush=True)\nimport time\ntime.sleep(60)'
    sup = bringup.Supervisor([_spec('slow', starting)], out=out, env={})
    sup.start()
    deadline = time.monotonic() + 30.0
    while 'importing' not in out.getvalue() and time.monotonic() < deadline:
        time.sleep(0.05)
    sup.stop()
    assert 'importing' in out.getvalue()
    assert 'Traceback' not in out.getvalue() and 'KeyboardInterrupt' not in out.getvalue()
    assert sup.procs['slow'].poll() is not None


# A supervisor as `up` runs it (SIGTERM and SIGHUP stop it as Ctrl-C), in a process of its own.
# With "fork", the first fork's hook (os.register_at_fork, as logging has one) is where the
# SIGTERM handler runs, and Python drops the exception it raises there.
SUPERVISE = ('import os, signal, sys\n'
             'from monet_ros import bringup\n'
             'code = "import time\\nwhile True: time.sleep(0.1)"\n'
             'specs = [bringup.NodeSpec(name=n, cmd=[sys.executable, "-c", code])\n'
             '         for n in ("alpha", "beta")]\n'
             'hits = []\n'
             'def hook():\n'
             '    if not hits:\n'
             '        hits.append(1)\n'
             '        os.kill(os.getpid(), signal.SIGTERM)\n'
             '        sum(range(100000))\n'
             'if sys.argv[1:] == ["fork"]:\n'
             '    os.register_at_fork(before=hook)\n'
             'with bringup.stop_on_signals():\n'
             '    sys.exit(bringup.Supervisor(specs).run())\n')


def _supervise(*argv, signum=None, started=2):
    """Run SUPERVISE; send ``signum`` once ``started`` nodes run; return (status, out, pids)."""
    proc = subprocess.Popen([sys.executable, '-c', SUPERVISE, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            env=dict(os.environ, PYTHONUNBUFFERED='1'))
    lines, born = [], {}
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()

    def pids():
        found = [int(p) for p in re.findall(r'started \w+ \(pid (\d+)\)', ''.join(lines))]
        for pid in found:
            born.setdefault(pid, _start_time(pid))
        return found
    try:
        deadline = time.monotonic() + 60.0
        while len(pids()) < started and time.monotonic() < deadline:
            time.sleep(0.05)
        if signum is not None:
            proc.send_signal(signum)
        proc.wait(timeout=30)
        reader.join(timeout=5.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in pids():      # only what is still the node it started (not a reused pid)
            if born[pid] is not None and _start_time(pid) == born[pid]:
                os.killpg(pid, signal.SIGKILL)
    return proc.returncode, ''.join(lines), pids()


def _start_time(pid):
    """The process's start time (/proc/PID/stat), None once it is gone."""
    try:
        return int(pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def _gone(pid):
    """The supervisor reaped it: no such process any more."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGHUP],
                         ids=lambda s: signal.Signals(s).name)
def test_sigterm_and_sighup_stop_up_as_ctrl_c_does(signum):
    """timeout/systemd/docker stop (SIGTERM) and a closed terminal (SIGHUP): the nodes are
    stopped in order, with the Ctrl-C message naming the signal, and the status is 0."""
    status, out, pids = _supervise(signum=signum)
    assert status == 0, out
    assert f'{signal.Signals(signum).name}, stopping all nodes' in out and 'Traceback' not in out
    assert len(pids) == 2 and all(_gone(pid) for pid in pids), out


def test_a_stop_signal_whose_exception_python_drops_still_stops_up():
    """A SIGTERM whose handler runs inside a fork hook (Python reports the exception there as
    ignored) still stops the run: the supervisor also looks at the signals' requests."""
    status, out, pids = _supervise('fork', started=1)
    assert 'Exception ignored' in out, out
    assert status == 0 and 'SIGTERM, stopping all nodes' in out, out
    assert pids and all(_gone(pid) for pid in pids), out


@pytest.mark.slow
def test_the_bridge_stops_first_and_alone(tmp_path):
    """The serial bridge gets SIGTERM first and the others only once it has ended: its DISARM
    reaches a board that still runs (up sim's virtual Arduino lives in the sim node)."""
    log = tmp_path / 'log'
    stub = ('import os, signal, sys, time\n'
            'def stop(*_):\n'
            '    with open(sys.argv[1], "a") as f: f.write(sys.argv[2] + " term\\n")\n'
            '    time.sleep(0.5)\n'
            '    with open(sys.argv[1], "a") as f: f.write(sys.argv[2] + " exit\\n")\n'
            '    os._exit(0)\n'
            'signal.signal(signal.SIGTERM, stop)\n'
            'print("ready", flush=True)\n'
            'while True: time.sleep(0.05)\n')
    names = ('sim', 'monet', 'serial_bridge', 'foxglove_server')
    out = io.StringIO()
    specs = [bringup.NodeSpec(name=n, cmd=[sys.executable, '-c', stub, str(log), n])
             for n in names]
    sup = bringup.Supervisor(specs, out=out, env={})
    sup.start()
    try:
        deadline = time.monotonic() + 60.0
        while out.getvalue().count('ready') < len(names) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sup.stop()
    lines = log.read_text().splitlines()
    bridge_exit = lines.index('serial_bridge exit')
    assert lines[0] == 'serial_bridge term', lines
    others = ('sim', 'monet', 'foxglove_server')
    assert all(lines.index(f'{n} term') > bridge_exit for n in others), lines


REAP = ('import sys, time\n'
        'from monet_ros import bringup\n'
        'reaper = bringup.folder_reaper(sys.argv[1])\n'
        'if sys.argv[2] == "keep":\n'
        '    bringup.release_reaper(reaper, keep=True)\n'
        'print("ready", flush=True)\n'
        'time.sleep(60)\n')


@pytest.mark.parametrize('keep', [False, True], ids=['killed', 'kept'])
def test_the_temporary_folder_goes_even_when_up_is_killed(tmp_path, keep):
    """The folder reaper removes up's folder once up has ended, SIGKILL included; told to
    keep it (up --print), it ends and leaves the folder."""
    folder = tmp_path / 'monet-ros-up-sim-x'
    (folder / 'params').mkdir(parents=True)
    (folder / 'env1.yaml').write_text('image: env1.pgm\n')
    proc = subprocess.Popen([sys.executable, '-c', REAP, str(folder), 'keep' if keep else ''],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == 'ready'
        assert folder.is_dir()
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 10.0
    while folder.exists() and not keep and time.monotonic() < deadline:
        time.sleep(0.05)
    assert folder.is_dir() == keep


def test_one_up_per_domain_and_namespace_on_this_host(monkeypatch, tmp_path):
    """take_domain: a second holder of (domain, namespace) is refused in one line naming the
    first; another namespace or domain is free; the kernel drops the lock with its process."""
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))
    env = {'ROS_DOMAIN_ID': '77'}
    first = bringup.take_domain(env)
    try:
        with pytest.raises(bringup.DomainBusy) as refused:
            bringup.take_domain(env)
        text = str(refused.value)
        assert 'ROS domain 77 already runs a stack in namespace /' in text
        assert f'pid {os.getpid()}' in text and 'ROS_DOMAIN_ID' in text and '\n' not in text
        for other in (bringup.take_domain(env, '/car1'),
                      bringup.take_domain({'ROS_DOMAIN_ID': '78'})):
            os.close(other)
    finally:
        os.close(first)
    # A holder that is SIGKILLed leaves no stale lock.
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, tempfile, time\n'
         'from monet_ros import bringup\n'
         f'tempfile.tempdir = {str(tmp_path)!r}\n'
         'bringup.take_domain({"ROS_DOMAIN_ID": "77"})\n'
         'print("held", flush=True)\n'
         'time.sleep(60)\n'], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == 'held'
        with pytest.raises(bringup.DomainBusy, match=f'pid {holder.pid}'):
            bringup.take_domain(env)
    finally:
        holder.kill()
        holder.wait()
    os.close(bringup.take_domain(env))


def test_environment_is_loopback_with_a_domain_id():
    """DDS stays on loopback; an existing domain id is kept, a missing one is chosen."""
    env = bringup.ros_environment({'ROS_DOMAIN_ID': '42'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_DOMAIN_ID'] == '42'
    assert 0 <= int(bringup.ros_environment({})['ROS_DOMAIN_ID']) <= 101


def test_node_specs_per_mode(tmp_path):
    """Each mode runs its nodes with their params files; replay mode has no serial bridge."""
    for name in ('sim', 'pose', 'serial_bridge', 'replay'):
        (tmp_path / f'{name}.yaml').write_text(
            f'{name}:\n  ros__parameters: {{world: env1, seed: 0, bridge: false}}\n')
    specs = bringup.node_specs('sim', params={'sim': {'world': 'heldout', 'seed': 3}},
                               cfg_dir=tmp_path, map_dir=tmp_path / 'maps')
    names = [s.name for s in specs]
    assert names == list(bringup.MODES['sim'])
    sim = specs[0].cmd
    assert sim[1:3] == ['-m', 'monet_ros.nodes.sim']
    assert ['--params-file', str(tmp_path / 'sim.yaml')] == sim[4:6]
    assert 'world:=heldout' in sim and 'seed:=3' in sim
    assert f'map_file:={tmp_path / "maps" / "heldout.yaml"}' in specs[1].cmd
    with pytest.raises(ValueError, match='map_dir'):
        bringup.node_specs('sim', cfg_dir=tmp_path)
    assert 'serial_bridge' not in [s.name for s in bringup.node_specs('replay', cfg_dir=tmp_path)]
    with pytest.raises(ValueError, match='serial_bridge'):
        bringup.node_specs('replay', params={'serial_bridge': {'dry_run': False}},
                           cfg_dir=tmp_path)
    with pytest.raises(ValueError, match='unknown mode'):
        bringup.node_specs('car', cfg_dir=tmp_path)


def test_parse_param():
    """node.key=value parses the value as YAML."""
    assert bringup.parse_param('sim.seed=3') == ('sim', 'seed', 3)
    assert bringup.parse_param('monet.model=/a/b.pt') == ('monet', 'model', '/a/b.pt')
    with pytest.raises(ValueError):
        bringup.parse_param('seed=3')


def _args(spec):
    """The ``-p key:=value`` overrides of a NodeSpec, {key: value text} (the last one wins)."""
    cmd = spec.cmd
    return dict(cmd[k + 1].split(':=', 1) for k in range(len(cmd) - 1) if cmd[k] == '-p')


def _sim_maps(map_dir, **kwargs):
    """{node: its -p overrides} of `up sim`, its map files written into ``map_dir``."""
    return {s.name: _args(s) for s in bringup.node_specs('sim', map_dir=map_dir, **kwargs)}


def _check_map(map_file, world):
    """The exported map is the world's grid: same size, origin, cells (boxes included)."""
    grid = world.occupancy_grid(0.05)
    loaded = load_map_server_map(map_file)
    assert loaded.data.shape == grid.data.shape and loaded.resolution == grid.resolution
    assert loaded.origin[:2] == (grid.origin_x, grid.origin_y)
    np.testing.assert_array_equal(loaded.data >= 50, grid.data >= 50)
    return loaded


def _cell(loaded, x, y):
    """The map value of the cell holding map point (x, y)."""
    col = int((x - loaded.origin[0]) / loaded.resolution)
    row = int((y - loaded.origin[1]) / loaded.resolution)
    return int(loaded.data[row, col])


@pytest.mark.slow
def test_up_sim_gives_the_car_nodes_the_simulated_world_as_files(tmp_path):
    """pose gets the sim world's map (its seed's boxes) and spawn, topology_map its road graph."""
    args = _sim_maps(tmp_path, params={'sim': {'world': 'heldout', 'seed': 0}})
    world = load_world('heldout', seed=0)
    assert args['pose']['map_file'] == str(tmp_path / 'heldout.yaml')
    loaded = _check_map(args['pose']['map_file'], world)
    x, y, yaw = world.spawn_pose('start')
    assert _cell(loaded, x, y) == 0                      # the spawn is free
    assert _cell(loaded, loaded.origin[0] + 0.01, loaded.origin[1] + 0.01) == 100  # border
    box = world.boxes[0]
    assert _cell(loaded, box.x, box.y) == 100            # the seed's boxes are in the map
    assert args['pose']['use_initial_pose'] == 'true'
    assert [float(args['pose'][f'initial_{k}']) for k in 'xy'] == [x, y]
    assert float(args['pose']['initial_yaw']) == yaw
    graph = load_road_graph(args['topology_map']['graph_file'])
    truth = world.road_graph()
    assert graph.num_nodes == truth.num_nodes and graph.num_edges == truth.num_edges
    np.testing.assert_allclose(graph.nodes, truth.nodes)
    # The sim's own start pose, when it has one.
    args = _sim_maps(tmp_path, params={'sim': {'use_spawn_pose': True, 'spawn_x': 20.0,
                                               'spawn_y': 1.0, 'spawn_yaw': 3.1}})
    assert (args['pose']['initial_x'], args['pose']['initial_yaw']) == ('20.0', '3.1')
    args = _sim_maps(tmp_path, params={'sim': {'spawn': 'west'}})
    assert float(args['pose']['initial_x']) == load_world('env1').spawn_pose('west')[0]


@pytest.mark.slow
def test_up_sim_maps_follow_config_overlay_and_param(tmp_path):
    """The sim's world, seed and obstacle_count: config/sim.yaml, then --overlay, then --param."""
    default = _sim_maps(tmp_path / 'a')
    _check_map(default['pose']['map_file'], load_world('env1', seed=0))
    overlay = tmp_path / 'overlay.yaml'
    overlay.write_text('sim:\n  ros__parameters:\n    world: heldout\n    seed: 3\n')
    args = _sim_maps(tmp_path / 'b', overlay=overlay)
    _check_map(args['pose']['map_file'], load_world('heldout', seed=3))
    args = _sim_maps(tmp_path / 'c', overlay=overlay,
                     params={'sim': {'world': 'env1', 'obstacle_count': 0}})
    loaded = _check_map(args['pose']['map_file'], load_world(
        'env1', seed=3, overrides={'obstacles': {'total': 0}}))
    box = load_world('env1', seed=3).boxes[0]
    assert _cell(loaded, box.x, box.y) == 0              # no boxes asked for: none in the map


@pytest.mark.slow
def test_up_sim_with_scenarios_maps_no_random_boxes(tmp_path):
    """Scenarios place their own boxes: the map has none, pose waits for their /initialpose."""
    args = _sim_maps(tmp_path, params={'sim': {'world': 'heldout', 'scenarios': 'heldout'}})
    loaded = _check_map(args['pose']['map_file'], load_world(
        'heldout', seed=0, overrides={'obstacles': {'total': 0}}))
    assert all(_cell(loaded, b.x, b.y) == 0 for b in load_world('heldout', seed=0).boxes)
    assert args['pose']['use_initial_pose'] == 'false' and 'initial_x' not in args['pose']
    assert load_road_graph(args['topology_map']['graph_file']).num_nodes == \
        load_world('heldout').road_graph().num_nodes


@pytest.mark.slow
def test_up_sim_refuses_other_maps_and_start_poses_with_the_reason(capsys, tmp_path):
    """pose.map_file, its initial pose and topology_map.graph_file are up sim's: one line why."""
    for key, reason in (('pose.map_file=/maps/track.yaml', 'set sim.world'),
                        ('topology_map.graph_file=/maps/g.geojson', 'set sim.world'),
                        ('pose.use_initial_pose=false', 'set sim.spawn'),
                        ('pose.initial_x=4.0', 'set sim.spawn')):
        code, _, err = _up(capsys, 'sim', '--param', key)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        name = key.split('=')[0]
        assert code == 2 and len(lines) == 1, err
        assert f"{name} is set by mode 'sim'" in lines[0] and reason in lines[0], err
    overlay = tmp_path / 'car.yaml'
    overlay.write_text('pose:\n  ros__parameters:\n    map_file: /maps/track.yaml\n')
    code, _, err = _up(capsys, 'sim', '--overlay', overlay)
    assert code == 2 and f'--overlay {overlay}: pose.map_file is set by mode' in err
    code, _, err = _up(capsys, 'sim', '--param', 'sim.world=atlantis')
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "sim.world: world 'atlantis'" in lines[0], err
    code, _, err = _up(capsys, 'sim', '--param', 'sim.spawn=nowhere')
    assert code == 2 and "sim.spawn: world 'env1' has no spawn 'nowhere'" in err


@pytest.mark.slow
def test_up_sim_keeps_map_files_only_as_long_as_the_run(capsys, monkeypatch):
    """Without --map-dir the files live in a temporary folder removed when up ends."""
    from monet_ros import cli
    seen = {}

    class FakeSupervisor:
        def __init__(self, specs, env=None, stop_timeout_s=None):
            seen['domain'] = (env or {}).get('ROS_DOMAIN_ID')
            pose = _args(next(s for s in specs if s.name == 'pose'))
            seen['map_file'] = pathlib.Path(pose['map_file'])
            seen['existed'] = seen['map_file'].is_file()

        def run(self, timeout_s=None):
            seen['during'] = seen['map_file'].is_file()
            return 0
    monkeypatch.setattr(bringup.up, 'Supervisor', FakeSupervisor)
    assert cli.main(['up', 'sim']) == 0
    assert seen['existed'] and seen['during'] and seen['domain']
    assert not seen['map_file'].parent.exists()
    # --print names the files, so it keeps them and says where.
    monkeypatch.undo()
    assert cli.main(['up', 'sim', '--print']) == 0
    out = capsys.readouterr()
    kept = pathlib.Path(_printed_args(out.out, 'pose')['map_file']).parent
    try:
        assert kept.is_dir() and f'kept in {kept}' in out.err
    finally:
        import shutil
        shutil.rmtree(kept, ignore_errors=True)


def _printed_args(text, node):
    """The -p overrides of ``node``'s printed command line."""
    line = next(ln for ln in text.splitlines() if ln.startswith(f'{node}: '))
    words = line.split()
    return dict(words[k + 1].split(':=', 1) for k in range(len(words) - 1)
                if words[k] == '-p')


def _bag(path, topics, *, n=3, t0=0, header_offset_ns=0):
    """A small bag holding ``topics`` (names the stack knows), ``n`` messages each."""
    kinds = {
        bringup.CAMERA: (m.IMAGE, 'sensor', lambda t: m.numpy_to_image(
            np.zeros((4, 4), np.uint8), stamp_ns=t + header_offset_ns, frame_id='camera')),
        bringup.SCAN: (m.LASER_SCAN, 'sensor', lambda t: m.scan_to_msg(
            np.ones(8, np.float32), angle_min=-1.0, angle_increment=0.25, range_min=0.1,
            range_max=20.0, stamp_ns=t, frame_id='laser')),
        bringup.POSE: (m.POSE_STAMPED, 'sensor', lambda t: m.pose_to_msg(
            1.5 + t * 1e-9, -2.0, 0.25, stamp_ns=t)),
        bringup.GOAL: (m.POSE_STAMPED, 'latched', lambda t: m.pose_to_msg(
            40.0, 10.0, 0.0, stamp_ns=t)),
        '/rc/command': (m.TWIST_STAMPED, 'command', lambda t: m.command_to_msg(
            0.1, 0.2, stamp_ns=t)),
    }
    with BagWriter(path) as w:
        for name in topics:
            w.add_topic(name, kinds[name][0], kinds[name][1])
        for k in range(n):
            t = t0 + k * 100_000_000
            for name in topics:
                w.write(name, t, kinds[name][2](t))
    return path


def _printed(capsys, *argv, map_dir=None):
    """`up replay ARGV --print`: (exit code, {node: line}, stdout, stderr)."""
    from monet_ros import cli
    with tempfile.TemporaryDirectory() as scratch:
        code = cli.main(['up', 'replay', *map(str, argv), '--print',
                         '--map-dir', str(map_dir or scratch)])
    out = capsys.readouterr()
    lines = {ln.split(':', 1)[0]: ln for ln in out.out.splitlines() if ': ' in ln}
    return code, lines, out.out, out.err


# The car's map files, as a user gives them (`up replay` does not open them: the nodes do).
CAR_MAPS = ('--param', 'pose.map_file=/maps/track.yaml',
            '--param', 'topology_map.graph_file=/maps/track_graph.geojson')


def _recording(bag, world='env1', seed=0):
    """The collect.yaml `monet-ros collect` writes beside its bag (the part up replay reads)."""
    boxes = len(load_world(world, seed=seed).boxes)
    (bag / 'collect.yaml').write_text(yaml.safe_dump(
        {'world': {'name': world, 'seed': seed, 'boxes': boxes}, 'config': {'world': world}}))
    return bag


@pytest.mark.slow
def test_replay_of_a_collected_bag_needs_no_parameters(tmp_path, capsys):
    """A sim recording (time from 0, no goal): sensors, pose seeded, bag time, no command.

    Its collect.yaml names the world (env1, the boxes of seed 3): pose and topology_map get it
    as map files.
    """
    bag = _recording(_bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.POSE,
                                             '/rc/command']), seed=3)
    code, lines, out, err = _printed(capsys, bag, map_dir=tmp_path / 'maps')
    assert code == 0, err
    replay = lines['replay']
    assert f'bag:={bag}' in replay and f'topics:={bringup.CAMERA},{bringup.SCAN}' in replay
    assert 'publish_clock:=true' in replay and 'wait_for_subscribers:=1' in replay
    assert 'wait_for_topics:=/monet/latent_decision,/localization/pose,/topology_map' in replay
    for node in ('pose', 'topology_map', 'monet', 'interpreter'):
        assert 'use_sim_time:=true' in lines[node], node
    assert 'use_initial_pose:=true' in lines['pose'] and 'initial_x:=1.5' in lines['pose']
    assert 'serial_bridge' not in out and '/rc/command' not in replay
    warnings = [ln for ln in err.splitlines() if 'warning' in ln]
    assert len(warnings) == 1 and bringup.GOAL in warnings[0]
    pose, topology_map = _printed_args(out, 'pose'), _printed_args(out, 'topology_map')
    assert pose['map_file'] == str(tmp_path / 'maps' / 'env1.yaml')
    _check_map(pose['map_file'], load_world('env1', seed=3))
    assert load_road_graph(topology_map['graph_file']).num_nodes == \
        load_world('env1').road_graph().num_nodes
    assert 'recorded world env1 seed 3' in out
    # A map file the user gives wins; the other one still comes from the recording.
    code, lines, out, err = _printed(capsys, bag, '--param', 'pose.map_file=/maps/track.yaml',
                                     map_dir=tmp_path / 'maps2')
    assert code == 0 and _printed_args(out, 'pose')['map_file'] == '/maps/track.yaml', err
    assert _printed_args(out, 'topology_map')['graph_file'] == str(
        tmp_path / 'maps2' / 'env1_graph.geojson')
    # Recorded without /scan: only topology_map runs, on the recorded world's graph.
    bag = _recording(_bag(tmp_path / 'no_scan', [bringup.CAMERA, bringup.POSE]))
    code, lines, out, err = _printed(capsys, bag, map_dir=tmp_path / 'maps3')
    assert code == 0 and 'pose' not in lines, err
    assert _printed_args(out, 'topology_map')['graph_file'] == str(
        tmp_path / 'maps3' / 'env1_graph.geojson')


@pytest.mark.slow
def test_replay_without_a_recorded_world_needs_the_map_files(tmp_path, capsys):
    """A bag that names no world: the car's files by --param, or the recorded outputs played."""
    bag = _bag(tmp_path / 'scan', [bringup.CAMERA, bringup.SCAN])
    code, _, _, err = _printed(capsys, bag)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    for text in ('--param pose.map_file=', '--param topology_map.graph_file=', 'collect.yaml',
                 'monet-ros export-map WORLD --out DIR', str(bag)):
        assert text in lines[0], (text, err)
    code, lines, _, err = _printed(capsys, bag, *CAR_MAPS)
    assert code == 0 and 'map_file:=/maps/track.yaml' in lines['pose'], err
    # No recorded pose or /initialpose: pose waits for one, and says so.
    assert any('warning' in ln and bringup.INITIAL_POSE in ln for ln in err.splitlines())
    # Scan and pose, a graph but no map: the recorded pose is played instead of localising.
    bag = _bag(tmp_path / 'pose', [bringup.CAMERA, bringup.SCAN, bringup.POSE])
    code, lines, _, err = _printed(capsys, bag, *CAR_MAPS[2:])
    assert code == 0 and 'pose' not in lines and 'topology_map' in lines, err
    assert f'topics:={bringup.CAMERA},{bringup.POSE}' in lines['replay']
    assert 'pose.map_file' in err
    # Without the graph either, nothing left to render maps from.
    code, _, _, err = _printed(capsys, bag)
    assert code == 2 and 'topology_map.graph_file' in err and 'pose.map_file' in err


@pytest.mark.slow
def test_replay_goal_from_the_bag_or_the_command_line(tmp_path, capsys):
    """A recorded goal is played; --goal X,Y replaces it with the topology map's own goal."""
    bag = _bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.GOAL])
    code, lines, _, err = _printed(capsys, bag, *CAR_MAPS)
    warnings = [ln for ln in err.splitlines() if 'warning' in ln]
    assert code == 0 and bringup.GOAL in lines['replay'], err
    assert len(warnings) == 1 and bringup.INITIAL_POSE in warnings[0], err   # only the start
    assert 'use_initial_pose' not in lines['pose']   # no recorded pose: pose's own default
    code, lines, _, err = _printed(capsys, bag, '--goal', '12.5,-3', *CAR_MAPS)
    assert code == 0 and bringup.GOAL not in lines['replay'].split('topics:=')[1].split()[0]
    assert 'use_goal:=true' in lines['topology_map'] and 'goal_x:=12.5' in lines['topology_map']
    from monet_ros import cli
    with pytest.raises(SystemExit):
        cli.main(['up', 'replay', str(bag), '--goal', 'north'])


def test_replay_plays_recorded_outputs_where_an_input_is_missing(tmp_path, capsys):
    """Camera + pose (no scan): the pose node is left out and the recorded pose played."""
    bag = _bag(tmp_path / 'bag', [bringup.CAMERA, bringup.POSE])
    code, lines, _, err = _printed(capsys, bag, *CAR_MAPS[2:])
    assert code == 0 and 'pose' not in lines and 'topology_map' in lines
    assert f'topics:={bringup.CAMERA},{bringup.POSE}' in lines['replay']
    assert bringup.SCAN in err


def test_replay_refuses_a_bag_without_camera_in_one_line(tmp_path, capsys):
    """No camera frames: exit 2 and one line naming the bag and the topic."""
    bag = _bag(tmp_path / 'bag', [bringup.SCAN])
    code, _, _, err = _printed(capsys, bag)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and bringup.CAMERA in lines[0] and str(bag) in lines[0]
    (tmp_path / 'empty').mkdir()
    code, _, _, err = _printed(capsys, tmp_path / 'empty')
    assert code == 2 and 'not a bag' in err
    code, _, _, err = _printed(capsys, tmp_path / 'absent')
    assert code == 2


def test_replay_warns_when_header_stamps_and_bag_time_disagree(tmp_path, capsys):
    """Stamps an hour from the receive times (recorded without sim time): one warning."""
    bag = _bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.GOAL],
               t0=10**18, header_offset_ns=-3600 * 10**9)
    code, _, _, err = _printed(capsys, bag, *CAR_MAPS)
    assert code == 0 and '-3600.0 s' in err


def test_replay_user_parameters_win(tmp_path, capsys):
    """--param replay.topics=... and pose parameters override the plan."""
    bag = _bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.POSE])
    code, lines, _, _ = _printed(capsys, bag, '--param', 'replay.topics=/scan',
                                 '--param', 'pose.use_initial_pose=false', *CAR_MAPS)
    assert code == 0 and 'topics:=/scan ' in lines['replay'] + ' '
    assert 'use_initial_pose:=false' in lines['pose'] and 'initial_x' not in lines['pose']


def _up(capsys, mode, *argv):
    """`up MODE ARGV --print`: (exit code, {node: line}, stderr); sim's map files go away."""
    from monet_ros import cli
    with tempfile.TemporaryDirectory() as scratch:
        code = cli.main(['up', mode, *map(str, argv), '--print', '--map-dir', scratch])
    out = capsys.readouterr()
    lines = {ln.split(':', 1)[0]: ln for ln in out.out.splitlines() if ': ' in ln}
    return code, lines, out.err


ROBOT_MAPS = ('--param', 'pose.map_file=/maps/track.yaml',
              '--param', 'topology_map.graph_file=/maps/track_graph.geojson')


def test_up_robot_has_no_simulator_default(capsys, tmp_path):
    """Without the car's map and graph, up robot stops in one line naming both parameters."""
    code, _, err = _up(capsys, 'robot')
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert 'pose.map_file' in lines[0] and 'topology_map.graph_file' in lines[0]
    code, _, err = _up(capsys, 'robot', '--param', 'pose.map_file=/maps/track.yaml')
    assert code == 2 and 'topology_map.graph_file (' in err and 'pose.map_file (' not in err
    overlay = tmp_path / 'car.yaml'
    overlay.write_text('pose:\n  ros__parameters:\n    map_file: /maps/track.yaml\n'
                       'topology_map:\n  ros__parameters:\n'
                       '    graph_file: /maps/track_graph.geojson\n')
    code, lines, err = _up(capsys, 'robot', '--overlay', overlay)
    assert code == 0, err
    code, lines, err = _up(capsys, 'robot', *ROBOT_MAPS)
    assert code == 0 and 'map_file:=/maps/track.yaml' in lines['pose'], err


def test_up_robot_puts_the_control_path_on_fifo_and_sim_leaves_it(capsys, tmp_path):
    """robot: monet and serial_bridge ask for SCHED_FIFO ROBOT_PRIORITY; sim asks for nothing.

    A user setting (--param or an overlay) wins: it is a platform setting, not a safety one.
    """
    from monet_ros import realtime
    rt = f'realtime_priority:={realtime.ROBOT_PRIORITY}'
    code, lines, err = _up(capsys, 'robot', *ROBOT_MAPS)
    assert code == 0, err
    assert rt in lines['monet'].split() and rt in lines['serial_bridge'].split(), lines
    assert not any('realtime_priority' in lines[n] for n in ('camera', 'pose', 'topology_map'))
    code, lines, err = _up(capsys, 'sim')
    assert code == 0 and not any('realtime_priority' in ln for ln in lines.values()), lines
    code, lines, err = _up(capsys, 'robot', *ROBOT_MAPS, '--param',
                           'serial_bridge.realtime_priority=0')
    assert code == 0 and 'realtime_priority:=0' in lines['serial_bridge'].split(), err
    assert rt in lines['monet'].split()
    overlay = tmp_path / 'car.yaml'
    overlay.write_text('monet:\n  ros__parameters:\n    realtime_priority: 20\n')
    code, lines, err = _up(capsys, 'robot', *ROBOT_MAPS, '--overlay', overlay)
    assert code == 0 and rt not in lines['monet'].split(), err     # the overlay's 20 holds
    assert str(overlay) in lines['monet'] and rt in lines['serial_bridge'].split()


@pytest.mark.slow
def test_up_sim_wires_the_bridge_to_the_virtual_arduino_and_robot_to_its_port(capsys):
    """sim: the sim hosts the board, the bridge takes its pty from /sim/serial_port, ptys only.

    robot: the bridge opens its configured port and never one a topic announces. Neither the
    port wiring nor the pty guard can be changed by --param or --overlay in sim mode.
    """
    code, lines, err = _up(capsys, 'sim')
    assert code == 0, err
    assert 'bridge:=true' in lines['sim']
    bridge = lines['serial_bridge'].split()
    for arg in ('port_topic:=/sim/serial_port', 'require_pty:=true', 'arm_on_start:=true'):
        assert arg in bridge, bridge
    assert not any(a.startswith('port:=') for a in bridge)
    code, lines, err = _up(capsys, 'robot', *ROBOT_MAPS)
    assert code == 0, err
    bridge = lines['serial_bridge'].split()
    assert "port_topic:=''" in bridge and 'require_pty:=false' in bridge, bridge
    # A user setting wins where it is not a safety setting.
    code, lines, err = _up(capsys, 'sim', '--param', 'serial_bridge.arm_on_start=false')
    assert code == 0 and 'arm_on_start:=false' in lines['serial_bridge'].split(), err
    for key, value in (('port', '/dev/ttyACM0'), ('require_pty', 'false'),
                       ('port_topic', '/other')):
        code, _, err = _up(capsys, 'sim', '--param', f'serial_bridge.{key}={value}')
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and f'serial_bridge.{key}' in lines[0], err
    code, _, err = _up(capsys, 'robot', '--param', 'serial_bridge.port_topic=/sim/serial_port')
    assert code == 2 and 'port_topic' in err


@pytest.mark.slow
def test_misspelt_parameters_and_bad_overlays_are_one_line(capsys, tmp_path):
    """--param sim.wrold, an overlay key misspelt, missing, not YAML, not a params file: exit 2.

    Each gives one line naming the problem (and the closest real name) before anything starts.
    """
    good = tmp_path / 'good.yaml'
    good.write_text('sim:\n  ros__parameters:\n    world: heldout\n'
                    'camera:\n  ros__parameters:\n    rate_hz: 15.0\n')
    code, lines, err = _up(capsys, 'sim', '--overlay', good)
    assert code == 0 and f'--params-file {good}' in lines['sim'], err
    cases = []
    misspelt = tmp_path / 'misspelt.yaml'
    misspelt.write_text('sim:\n  ros__parameters:\n    obstacle_cuont: 0\n')
    cases.append((['--overlay', misspelt], "unknown parameter 'obstacle_cuont' (did you mean "
                                           "'obstacle_count'?)"))
    wildcard = tmp_path / 'wildcard.yaml'
    wildcard.write_text('/**:\n  ros__parameters:\n    use_sim_tme: true\n')
    cases.append((['--overlay', wildcard], "did you mean 'use_sim_time'?"))
    cases.append((['--overlay', tmp_path / 'absent.yaml'], 'no such file'))
    broken = tmp_path / 'broken.yaml'
    broken.write_text('sim:\n  ros__parameters:\n    world: [heldout\n')
    cases.append((['--overlay', broken], 'not valid YAML'))
    flat = tmp_path / 'flat.yaml'
    flat.write_text('world: heldout\n')
    cases.append((['--overlay', flat], 'ros__parameters'))
    cases.append((['--param', 'sim.wrold=heldout'],
                  "--param sim.wrold: sim: unknown parameter 'wrold' (did you mean 'world'?)"))
    cases.append((['--param', 'monet.model_pth=x.pt'], "did you mean 'model_path'?"))
    for argv, expect in cases:
        code, _, err = _up(capsys, 'sim', *argv)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and expect in lines[0], (argv, err)
        assert 'Traceback' not in err


@pytest.mark.slow
def test_namespace_remaps_every_node_and_namespaces_its_params_files(tmp_path):
    """--namespace car1: each node gets ``-r __ns:=/car1`` and params files under /car1.

    A params file section names a node in full, so config/<node>.yaml and the overlay go in as
    copies whose sections are /car1/<node> (``/**`` kept); the bridge looks for the sim's port
    in the namespace. Without a namespace the command lines are as they always were.
    """
    overlay = tmp_path / 'overlay.yaml'
    overlay.write_text('sim:\n  ros__parameters:\n    seed: 3\n'
                       '/**:\n  ros__parameters:\n    use_sim_time: false\n')
    specs = bringup.node_specs('sim', overlay=overlay, map_dir=tmp_path / 'maps',
                               namespace='car1', params_dir=tmp_path / 'params')
    assert [s.name for s in specs] == list(bringup.MODES['sim'])
    for spec in specs:
        cmd = spec.cmd
        assert cmd[cmd.index('--ros-args') + 1:][:2] == ['-r', '__ns:=/car1'], cmd
        files = [cmd[k + 1] for k in range(len(cmd) - 1) if cmd[k] == '--params-file']
        assert len(files) == 2 and all(f.startswith(str(tmp_path / 'params')) for f in files)
        base = yaml.safe_load(pathlib.Path(files[0]).read_text())
        assert list(base) == [f'/car1/{spec.name}']
        config = yaml.safe_load((bringup.config_dir() / f'{spec.name}.yaml').read_text())
        assert base[f'/car1/{spec.name}'] == config[spec.name]
    assert yaml.safe_load(pathlib.Path(files[1]).read_text()) == {
        '/car1/sim': {'ros__parameters': {'seed': 3}},
        '/**': {'ros__parameters': {'use_sim_time': False}}}
    assert 'port_topic:=sim/serial_port' in specs[-1].cmd
    plain = bringup.node_specs('sim', overlay=overlay, map_dir=tmp_path / 'maps')
    assert all('__ns:=/car1' not in s.cmd and '-r' not in s.cmd for s in plain)
    assert 'port_topic:=/sim/serial_port' in plain[-1].cmd
    assert f'--params-file {bringup.config_dir() / "sim.yaml"}' in ' '.join(plain[0].cmd)
    for ns in ('/car1', 'fleet/car_2'):
        spec = bringup.node_specs('replay', namespace=ns, params_dir=tmp_path / 'p2')[0]
        assert f'__ns:=/{ns.lstrip("/")}' in spec.cmd
    with pytest.raises(ValueError, match='params_dir'):
        bringup.node_specs('replay', namespace='car1')


@pytest.mark.slow
def test_a_bad_namespace_is_refused_in_one_line(capsys):
    """ROS names: letters, digits, underscores, single slashes; no token starts with a digit."""
    for bad in ('1car', 'car-1', 'car1/', 'car//1', 'car1/2x', 'car 1'):
        with pytest.raises(ValueError, match='not a ROS namespace'):
            bringup.ros_namespace(bad)
        code, lines, err = _up(capsys, 'sim', '--namespace', bad)
        err_lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(err_lines) == 1 and repr(bad) in err_lines[0], err
        assert not lines
    assert bringup.ros_namespace('car1') == bringup.ros_namespace('/car1') == '/car1'
    assert bringup.ros_namespace('') is bringup.ros_namespace('/') is None


def test_up_print_shows_the_namespace(capsys):
    """`up sim --namespace car1 --print`: a line naming it, and the remap on every node."""
    import shutil
    code, lines, err = _up(capsys, 'sim', '--namespace', 'car1')
    kept = err.split('kept in ', 1)[1].split()[0] if 'kept in ' in err else None
    try:
        assert code == 0, err
        assert 'namespace /car1' in lines['monet-ros up']
        for node in bringup.MODES['sim']:
            assert '-r __ns:=/car1' in lines[node], lines[node]
    finally:
        if kept:
            shutil.rmtree(kept, ignore_errors=True)


@pytest.mark.slow
def test_replay_in_a_namespace_waits_for_the_stack_there(tmp_path, capsys):
    """The bag's names stay as recorded; the stack topics waited for are namespace-relative."""
    bag = _recording(_bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.POSE]))
    setup = bringup.replay_setup(bag, map_dir=tmp_path / 'maps', namespace='car1')
    replay = setup.params['replay']
    assert replay['topics'] == f'{bringup.CAMERA},{bringup.SCAN}'
    assert replay['wait_for_topics'] == 'monet/latent_decision,localization/pose,topology_map'


HYBRID_SIM = ('sim', 'pose', 'topology_map', 'monet', 'interpreter', 'controller', 'arbiter',
              'serial_bridge')


def _remaps(spec):
    """The ``-r`` rules of a NodeSpec, in order."""
    cmd = spec.cmd
    return [cmd[k + 1] for k in range(len(cmd) - 1) if cmd[k] == '-r']


@pytest.mark.slow
def test_hybrid_inserts_controller_and_arbiter_and_remaps_the_bridge_alone(tmp_path):
    """--hybrid: controller and arbiter before the bridge; the bridge drives hybrid/command.

    Every other node keeps its topics (no remap on any of them) except that pose, whose
    motion hint is the command that drives the car, follows the bridge to hybrid/command; in a
    namespace the rule follows the namespace remap, relative, so it resolves under /car1.
    """
    specs = bringup.node_specs('sim', hybrid=True, map_dir=tmp_path / 'maps')
    assert tuple(s.name for s in specs) == HYBRID_SIM
    assert bringup.mode_nodes('sim', hybrid=True) == HYBRID_SIM
    bridge = specs[-1].cmd
    assert bridge[bridge.index('--ros-args') + 1:][:2] == ['-r', 'monet/command:=hybrid/command']
    remapped = {s.name for s in specs if _remaps(s)}
    assert remapped == {'serial_bridge', 'pose'}
    assert _remaps(next(s for s in specs if s.name == 'pose')) == ['monet/command:=hybrid/command']
    assert [s.cmd[2] for s in specs[5:7]] == ['monet_ros.nodes.controller',
                                              'monet_ros.nodes.arbiter']
    assert f'--params-file {bringup.config_dir() / "arbiter.yaml"}' in ' '.join(specs[6].cmd)
    # The mode's own bridge wiring is unchanged.
    assert 'port_topic:=/sim/serial_port' in bridge and 'require_pty:=true' in bridge
    robot = bringup.node_specs('robot', hybrid=True)
    assert [s.name for s in robot] == ['camera', *HYBRID_SIM[1:]]
    assert _remaps(robot[-1]) == ['monet/command:=hybrid/command']
    spaced = bringup.node_specs('sim', hybrid=True, map_dir=tmp_path / 'maps',
                                namespace='car1', params_dir=tmp_path / 'params')
    assert _remaps(spaced[-1]) == ['__ns:=/car1', 'monet/command:=hybrid/command']
    assert all(_remaps(s) == ['__ns:=/car1'] for s in spaced[:-1] if s.name != 'pose')
    # Without --hybrid: the stack as always, the bridge on monet/command.
    plain = bringup.node_specs('sim', map_dir=tmp_path / 'maps')
    assert [s.name for s in plain] == list(bringup.MODES['sim'])
    assert all(_remaps(s) == [] for s in plain)


@pytest.mark.slow
def test_replay_hybrid_is_refused_in_one_line_and_foxglove_joins_any_mode(capsys, tmp_path):
    """Replay runs no bridge, so --hybrid has nothing to drive; --foxglove adds its server."""
    bag = _recording(_bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.POSE]))
    code, lines, _, err = _printed(capsys, bag, '--hybrid', map_dir=tmp_path / 'maps')
    err_lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(err_lines) == 1 and not lines, err
    assert '--hybrid' in err_lines[0] and 'replay runs no bridge' in err_lines[0], err
    with pytest.raises(ValueError, match='runs no bridge'):
        bringup.node_specs('replay', hybrid=True)
    code, lines, _, err = _printed(capsys, bag, '--foxglove', map_dir=tmp_path / 'maps')
    assert code == 0 and 'monet_ros.nodes.foxglove_server' in lines['foxglove_server'], err
    assert 'serial_bridge' not in lines
    for mode, argv in (('sim', ()), ('robot', ROBOT_MAPS)):
        code, lines, err = _up(capsys, mode, '--foxglove', '--hybrid', *argv)
        assert code == 0, err
        assert list(lines)[-2:] == ['serial_bridge', 'foxglove_server'], lines
        assert 'monet/command:=hybrid/command' in lines['serial_bridge']
        assert 'hybrid/command' not in lines['foxglove_server']
    code, lines, err = _up(capsys, 'sim')
    assert code == 0 and 'foxglove_server' not in lines and 'arbiter' not in lines, err


@pytest.mark.slow
def test_hybrid_parameters_are_checked_and_the_sim_drives_through_the_bridge(capsys, tmp_path):
    """arbiter parameters: misspelt ones are refused; sim.bridge is --hybrid's own setting.

    An overlay may hold sections for the hybrid nodes also when they do not run.
    """
    code, lines, err = _up(capsys, 'sim', '--hybrid', '--param', 'arbiter.entropy_high=1.2')
    assert code == 0 and 'entropy_high:=1.2' in lines['arbiter'], err
    code, _, err = _up(capsys, 'sim', '--hybrid', '--param', 'arbiter.entropy_hihg=1.2')
    assert code == 2 and "did you mean 'entropy_high'?" in err, err
    code, _, err = _up(capsys, 'sim', '--param', 'arbiter.entropy_high=1.2')
    assert code == 2 and "node(s) ['arbiter'] that mode 'sim' does not run" in err, err
    code, _, err = _up(capsys, 'sim', '--hybrid', '--param', 'sim.bridge=false')
    err_lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(err_lines) == 1, err
    assert "sim.bridge is set by mode 'sim'" in err_lines[0] and 'hybrid' in err_lines[0]
    code, lines, err = _up(capsys, 'sim', '--param', 'sim.bridge=false')
    assert code == 0 and 'bridge:=false' in lines['sim'], err
    overlay = tmp_path / 'hybrid.yaml'
    overlay.write_text('arbiter:\n  ros__parameters:\n    min_hold_s: 2.0\n')
    code, lines, err = _up(capsys, 'sim', '--overlay', overlay)
    assert code == 0 and 'arbiter' not in lines, err
    code, lines, err = _up(capsys, 'sim', '--hybrid', '--overlay', overlay)
    assert code == 0 and f'--params-file {overlay}' in lines['arbiter'], err


def test_up_help_names_hybrid_and_foxglove(capsys):
    """`monet-ros up --help` documents both options."""
    from monet_ros import cli
    with pytest.raises(SystemExit) as done:
        cli.main(['up', '--help'])
    assert done.value.code == 0
    text = ' '.join(capsys.readouterr().out.split())
    assert '--hybrid' in text and 'hybrid/command' in text and 'docs/hybrid.md' in text
    assert '--foxglove' in text and 'foxglove_server' in text


def _launch_module(monkeypatch):
    """launch/monet.launch.py with stand-ins for launch, launch_ros and ament_index_python.

    They are not on the package index; the stand-ins record what the file asks of them, so the
    node list and the remaps it builds are checked without a ROS install.
    """
    import importlib.util
    import types
    root = pathlib.Path(__file__).resolve().parents[1]

    class Config:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context.get(self.name, '')

    class Node:
        def __init__(self, **kwargs):
            self.kwargs = kwargs
    stubs = {
        'ament_index_python': {}, 'launch_ros': {},
        'ament_index_python.packages': {'get_package_share_directory': lambda name: str(root)},
        'launch': {'LaunchDescription': list},
        'launch.actions': {'DeclareLaunchArgument': lambda *a, **k: None,
                           'OpaqueFunction': lambda **k: None,
                           'RegisterEventHandler': lambda *a, **k: None},
        'launch.event_handlers': {'OnShutdown': lambda **k: None},
        'launch.substitutions': {'LaunchConfiguration': Config},
        'launch_ros.actions': {'Node': Node},
    }
    for name, attrs in stubs.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attrs))
    spec = importlib.util.spec_from_file_location('monet_launch', root / 'launch'
                                                  / 'monet.launch.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_the_launch_file_has_hybrid_and_foxglove_arguments(monkeypatch, tmp_path):
    """hybrid:=true: controller and arbiter, the bridge and pose remapped; foxglove:=true too."""
    launch = _launch_module(monkeypatch)
    nodes = launch._mode_nodes({'mode': 'sim', 'hybrid': 'true', 'foxglove': 'true'},
                               str(tmp_path))
    names = [n.kwargs['name'] for n in nodes]
    assert names == [*HYBRID_SIM, 'foxglove_server']
    remaps = {n.kwargs['name']: n.kwargs['remappings'] for n in nodes}
    assert remaps.pop('serial_bridge') == [('monet/command', 'hybrid/command')]
    assert remaps.pop('pose') == [('monet/command', 'hybrid/command')]   # its motion hint
    assert all(r == [] for r in remaps.values()), remaps
    plain = launch._mode_nodes({'mode': 'sim'}, str(tmp_path / 'plain'))
    assert [n.kwargs['name'] for n in plain] == list(bringup.MODES['sim'])
    assert all(n.kwargs['remappings'] == [] for n in plain)
    bag = _recording(_bag(tmp_path / 'bag', [bringup.CAMERA, bringup.SCAN, bringup.POSE]))
    with pytest.raises(RuntimeError, match='hybrid:=true chooses the command'):
        launch._mode_nodes({'mode': 'replay', 'bag': str(bag), 'hybrid': 'true'},
                           str(tmp_path / 'r'))


def test_sigterm_timeout_is_checked_and_reaches_the_supervisor(capsys, monkeypatch):
    """`--sigterm-timeout S`: S > 0 seconds, refused otherwise in argparse's one line; the
    supervisor's stop waits that long (10 s when not given)."""
    from monet_ros import cli
    for bad in ('0', '-1', 'nan', 'soon'):
        with pytest.raises(SystemExit) as done:
            cli.main(['up', 'sim', '--sigterm-timeout', bad, '--print'])
        assert done.value.code == 2
        assert 'expected seconds > 0' in capsys.readouterr().err
    seen = []

    class Recording(bringup.Supervisor):
        def __init__(self, specs, **kwargs):
            seen.append(kwargs['stop_timeout_s'])
            raise SystemExit(0)     # stop before any node starts

    import monet_ros.bringup.up as up_module
    monkeypatch.setattr(up_module, 'Supervisor', Recording)
    for argv, want in (([], 10.0), (['--sigterm-timeout', '2.5'], 2.5)):
        with pytest.raises(SystemExit):
            cli.main(['up', 'sim', *argv, '--duration', '1'])
        assert seen[-1] == want

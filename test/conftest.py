"""Shared test set-up: DDS on loopback with a domain id of this run's own, one per xdist worker.

The run's base domain is ROS_DOMAIN_ID when the run was started with it (the Makefile always sets
one), else one from the pid as before. Serially every test uses the base. Under pytest-xdist
(``make test``) worker i of n uses ``domain_for_worker(base, i, n)``: the base for worker 0 and
then steps of 100 // n through 1..100, so that the workers of one run never share a domain, and
two runs whose bases differ by less than the step (71 and 72, say) share none either. Each test
process of a worker, and every node it starts, inherits the worker's domain through os.environ;
the host-wide lock of `monet-ros up` (bringup.take_domain) is per domain, so workers never
contend for it.
"""
import contextlib
import os
import pathlib
import signal
import sys
import time

import pytest

# The lowest and highest domain the workers use: 0 is left alone (the default of every other
# ROS 2 process on the host), and Fast DDS on loopback takes 0..101.
DOMAIN_MIN, DOMAIN_MAX = 1, 100


def domain_for_worker(base, index, count):
    """The ROS domain of xdist worker ``index`` of ``count`` in a run whose base is ``base``."""
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    step = max(1, span // max(1, count))
    return DOMAIN_MIN + (int(base) - DOMAIN_MIN + index * step) % span


def _worker_index():
    """This process's xdist worker number (gw3 -> 3), or None outside xdist."""
    name = os.environ.get('PYTEST_XDIST_WORKER', '')
    return int(name[2:]) if name.startswith('gw') and name[2:].isdigit() else None


os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 90 + 5))
# The run's base, kept once (the controller's, inherited by the workers) so that the worker's
# own domain is derived from it exactly once, whatever imports this again.
os.environ.setdefault('MONET_TEST_DOMAIN_BASE', os.environ['ROS_DOMAIN_ID'])
if _worker_index() is not None and os.environ['MONET_TEST_DOMAIN_BASE'].isdigit():
    os.environ['ROS_DOMAIN_ID'] = str(domain_for_worker(
        os.environ['MONET_TEST_DOMAIN_BASE'], _worker_index(),
        int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))))

# The node-test harness (test/ros_harness.py) is imported by the node tests as a plain module.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


# Under xdist the files go to the workers one at a time (``--dist loadfile``) in collection
# order, so the longest start first and the short ones fill in at the end. Seconds per file
# with 2 workers on the 2-core machine (2026-12-23); a file not listed counts as short. Only
# the order changes (tests keep their order within a file), and only on xdist workers.
FILE_SECONDS = {
    'test_up_replay_stack.py': 247, 'test_stack_replay.py': 300, 'test_study.py': 239,
    'test_up_replay_done.py': 175, 'test_pose_global.py': 150, 'test_up_sim.py': 97,
    'test_input_watch.py': 88, 'test_code_style.py': 63, 'test_node_monet.py': 59,
    'test_pose_odometry.py': 59, 'test_node_pose.py': 56, 'test_stack_closed_loop.py': 46,
    'test_pose_tf_bags.py': 44, 'test_node_serial_bridge.py': 41, 'test_bridge_node_rules.py': 39,
    'test_replay_never_drives.py': 35, 'test_up_replay_bags.py': 35, 'test_firmware_core.py': 35,
    'test_node_interpreter.py': 33, 'test_node_sim.py': 32, 'test_eval_worlds.py': 30,
    'test_node_pose_tf.py': 30, 'test_bench.py': 28, 'test_node_monet_cameras.py': 28,
    'test_bringup.py': 27, 'test_firmware_sim.py': 26, 'test_node_replay.py': 26,
    'test_global_localisation.py': 26, 'test_evaluate.py': 25, 'test_pose_tf_live.py': 22,
    'test_node_topology_map.py': 22, 'test_collect.py': 20, 'test_node_sim_scenarios.py': 19,
    'test_scenario_runner.py': 18, 'test_node_controller.py': 16,
    'test_node_foxglove_server.py': 16, 'test_pose_mount_core.py': 16, 'test_bags_rosbag2.py': 16,
    'test_hybrid_trouble_label.py': 15, 'test_node_record.py': 14,
    # measured alone, 2026-12-23 (issue 24 and 25 files)
    'test_promote.py': 100, 'test_up_sim_flight_recorder.py': 45, 'test_backend_choice.py': 30,
    'test_bench_camera_forms.py': 30, 'test_node_flight_recorder.py': 20,
    # measured alone on a shared machine, 2026-12-24 (issue 25's loop files)
    'test_bench_flight_recorder.py': 25, 'test_safety_driver.py': 20,
}


def pytest_collection_modifyitems(config, items):
    """On an xdist worker, order the files longest first (stable: tests keep their order)."""
    if _worker_index() is None:
        return
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))


# Every process a test starts carries this worker's pid in MONET_TEST_OWNER (children inherit
# os.environ), so what a test leaves running can be found by its tag, even once reparented. A
# leftover node keeps publishing on the worker's domain and breaks a later test that shares it
# (a sim left at x 4.26 m answered another test's ground-truth probe): the leak is reported at
# the test that caused it instead (README, Environment and tests).
OWNER_TAG = f'MONET_TEST_OWNER={os.getpid()}'
os.environ['MONET_TEST_OWNER'] = str(os.getpid())
LEAK_GRACE_S = 15.0        # a node stopping by itself (its parent gone) takes a few seconds


def owned_processes():
    """{pid: command line} of every live process tagged with this worker's owner tag."""
    tag, found = (OWNER_TAG + '\0').encode(), {}
    for name in os.listdir('/proc'):
        if not name.isdigit() or int(name) == os.getpid():
            continue
        try:
            with open(f'/proc/{name}/environ', 'rb') as f:
                if tag not in b'\0' + f.read():
                    continue
            with open(f'/proc/{name}/cmdline', 'rb') as f:
                found[int(name)] = f.read().replace(b'\0', b' ').decode(errors='replace')
        except OSError:      # gone meanwhile, or a zombie (no environ to read)
            continue
    return found


def _reap_leftovers(before, grace_s=LEAK_GRACE_S):
    """Wait for processes started since ``before`` to end; kill and name the ones that do not."""
    deadline = time.monotonic() + grace_s
    while True:
        left = {p: c for p, c in owned_processes().items() if p not in before}
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)   # ours by its tag, by its id
        except ProcessLookupError:
            pass
    return left


# MONET_TEST_CPU_LOG=FILE: each test and each module appends "kind<TAB>id<TAB>cpu s<TAB>wall s"
# to FILE, the CPU counting every process it started and waited for (children's times reach
# their parent when it reaps them): where the suite's CPU goes (issue 23).
CPU_LOG = os.environ.get('MONET_TEST_CPU_LOG')


def _cpu_s():
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _log_cpu(kind, name, cpu0, wall0):
    if CPU_LOG:
        with open(CPU_LOG, 'a') as f:
            f.write(f'{kind}\t{name}\t{_cpu_s() - cpu0:.2f}\t{time.monotonic() - wall0:.2f}\n')


@contextlib.contextmanager
def _guarded(kind, name):
    """Log the CPU of what runs inside (CPU_LOG), then fail if a process it started is left."""
    before = set(owned_processes())
    cpu0, wall0 = _cpu_s(), time.monotonic()
    yield
    _log_cpu(kind, name, cpu0, wall0)
    left = _reap_leftovers(before)
    assert not left, ('still running %.0f s after the %s (killed now): %s'
                      % (LEAK_GRACE_S, kind, '; '.join(f'{p}: {c}' for p, c in left.items())))


@pytest.fixture(autouse=True)
def _no_process_outlives_its_test(request):
    """A test stops every process it started, even when it fails."""
    with _guarded('test', request.node.nodeid):
        yield


@pytest.fixture(autouse=True, scope='module')
def _no_process_outlives_its_module(request):
    """The same for processes a module's fixtures started."""
    with _guarded('module', request.node.nodeid):
        yield


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Tell ros_harness whether the test being set up is marked slow (make test-fast skips those).

    A node process belongs to the slow tier; NodeProcess refuses to start one for a test outside
    it (a module fixture first set up for an unmarked test put a 68 s bag replay in test-fast).
    """
    os.environ['MONET_TEST_SLOW'] = '1' if item.get_closest_marker('slow') else '0'

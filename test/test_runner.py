"""spin_node (nodes/runner.py): how a node process ends on SIGTERM, starting and running.

A start-up step marked ``interruptible`` (the monet node's model loading, backend auto timing its
exports on a starved machine) ends at once on SIGTERM instead of finishing first: `up`
SIGKILLed in CI left a monet node alive past the 30 s its parent-death SIGTERM allows
(test_up_sim.py). Any other step finishes, and the node is then destroyed, which undoes what it
announced (the sim's port file). A running node takes SIGTERM as a stop request and is
destroyed before the context goes.

Each case runs spin_node in a python process of its own, on this run's ROS domain; every process
is killed on the way out, also on failure.
"""
import signal
import sys
import time

import pytest
from ros_harness import NodeProcess

# Every test here starts a node process: not in make test-fast.
pytestmark = pytest.mark.slow

# A node class whose constructor does what the case asks; each prints a marker when it begins,
# and a running node prints 'destroyed' from destroy_node.
NODE = '''
import sys, threading, time
from rclpy.node import Node
from monet_ros.nodes.runner import interruptible, spin_node

CASE = sys.argv[1]
NODE_NAME = 'runner_case'


class Case(Node):
    def __init__(self):
        super().__init__('runner_case')
        print('building', flush=True)
        if CASE == 'python_work':      # a start-up in Python (between bytecodes)
            with interruptible():
                deadline = time.monotonic() + 300.0
                while time.monotonic() < deadline:
                    sum(range(1000))
        elif CASE == 'sleep':          # a start-up blocked in a C call
            with interruptible():
                time.sleep(300.0)
        elif CASE == 'thread':         # a half-built node that started a non-daemon thread
            threading.Thread(target=time.sleep, args=(300.0,)).start()
            with interruptible():
                time.sleep(300.0)
        elif CASE == 'announced':      # a step outside interruptible (the sim's port file)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                sum(range(1000))
            print('announced', flush=True)
        elif CASE == 'running':        # says so from a timer: the spin loop runs it
            self._timer = self.create_timer(0.05, self._spinning)
        elif CASE == 'stuck':          # its stop never ends: a lock nobody releases
            self.stop_grace_s = 2.0
            self._lock = threading.Lock()
            self._lock.acquire()
            self._timer = self.create_timer(0.05, self._spinning)

    def _spinning(self):
        print('spinning', flush=True)
        self._timer.cancel()

    def destroy_node(self):
        if CASE == 'stuck':
            self.stuck_in_destroy_node()
        print('destroyed', flush=True)
        return super().destroy_node()

    def stuck_in_destroy_node(self):
        self._lock.acquire()


sys.exit(spin_node(Case))
'''
# Generous for a loaded CI machine: the cases end in well under a second when quiet, against
# the 300 s their start-ups would take.
END_S = 60.0


def _started(case):
    """The case's process (ros_harness.NodeProcess: output collected, stopped on the way out)."""
    return NodeProcess('runner_case', cmd=[sys.executable, '-c', NODE, case])


def _wait_for(node, text, timeout):
    """Wait until ``node`` printed ``text`` (False if it ended or ``timeout`` passed first)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and node.alive():
        if text in node.output:
            return True
        time.sleep(0.05)
    return text in node.output


def _sigterm(node):
    """SIGTERM ``node``; return (its exit status, seconds to end, all it printed)."""
    sent = time.monotonic()
    node.proc.send_signal(signal.SIGTERM)
    status = node.wait(END_S)
    took = time.monotonic() - sent
    node.stop()     # joins the output reader
    assert 'Traceback' not in node.output, node.output
    return status, took, node.output


@pytest.mark.parametrize('case', ['python_work', 'sleep', 'thread'])
def test_sigterm_while_the_node_is_built_ends_the_start_up(case):
    """SIGTERM inside an interruptible start-up step: the process ends with status 0, one line
    says it stopped while starting, no traceback; the step's 300 s are not waited for."""
    with _started(case) as node:
        assert _wait_for(node, 'building', 120.0), node.output
        status, took, output = _sigterm(node)
        assert status == 0, output
        assert 'runner_case: stopped while starting' in output, output
        assert took < END_S


def test_sigterm_outside_an_interruptible_step_lets_the_node_finish_building():
    """SIGTERM during a start-up step not marked interruptible: the node is built, then
    destroyed (what it announced is undone), status 0; the stop is not lost."""
    with _started('announced') as node:
        assert _wait_for(node, 'building', 120.0), node.output
        status, _, output = _sigterm(node)
        assert status == 0, output
        assert output.index('announced') < output.index('destroyed'), output
        assert 'stopped while starting' not in output, output


def test_sigterm_while_running_destroys_the_node():
    """SIGTERM to a running node: the spin loop stops, destroy_node runs, status 0."""
    with _started('running') as node:
        assert _wait_for(node, 'spinning', 120.0), node.output
        status, _, output = _sigterm(node)
        assert status == 0, output
        assert 'destroyed' in output and 'stopped while starting' not in output, output


def test_a_node_whose_stop_is_stuck_says_where_and_ends():
    """SIGTERM to a node whose destroy_node never returns: after its stop grace
    (``stop_grace_s``, runner.STOP_GRACE_S by default) it prints every thread's stack and
    ends with status 1 by itself, with no supervisor left to kill it (``up`` SIGKILLed: its
    nodes get the parent-death SIGTERM). One interpreter ignored SIGTERM for 45 s in CI."""
    with _started('stuck') as node:
        assert _wait_for(node, 'spinning', 120.0), node.output
        sent = time.monotonic()
        node.proc.send_signal(signal.SIGTERM)
        status = node.wait(END_S)
        took = time.monotonic() - sent
        node.stop()
        assert status == 1, node.output
        assert took >= 2.0, (took, node.output)
        assert 'Timeout (0:00:02)!' in node.output, node.output
        assert 'in stuck_in_destroy_node' in node.output, node.output
        assert 'destroyed' not in node.output, node.output

"""`monet-ros up` looks on its ROS domain for a running stack before it starts a node.

``bringup.look_for_stack`` runs nodes/domain_check.py, which joins the domain and looks, in the
namespace ``up`` would use, for nodes of the stack's names and publishers of its command topics;
``bringup.stack_found`` turns a finding into the one-line refusal. Here the "other stack" is a
node of this process, in a private context, on the test run's domain (conftest).
"""
import os
import time

from geometry_msgs.msg import TwistStamped
import pytest
import rclpy

from monet_ros import bringup
from monet_ros.nodes import qos

# Long enough for loopback discovery on a loaded host; the check returns when it sees one.
FIND_S = 30.0


class Graph:
    """Nodes (and publishers) of this process on the domain, until closed."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.nodes = []

    def node(self, name, namespace='/', publishes=None):
        node = rclpy.create_node(name, namespace=namespace, context=self.context)
        if publishes:
            node.create_publisher(TwistStamped, publishes, qos.COMMAND)
        self.nodes.append(node)
        return node

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        return False


def _check(namespace, wait_s):
    env = bringup.ros_environment(os.environ)
    t0 = time.monotonic()
    try:
        bringup.stack_found(bringup.look_for_stack(env, namespace, wait_s=wait_s), env,
                            namespace)
    except bringup.DomainBusy as exc:
        return str(exc), time.monotonic() - t0
    return None, time.monotonic() - t0


@pytest.mark.slow
def test_a_stack_in_the_namespace_is_found_and_named_in_one_line():
    """A serial_bridge in /car1: up --namespace car1 is refused, naming the node; up in the
    root namespace is not (another namespace is another stack's, by design)."""
    with Graph() as graph:
        graph.node('serial_bridge', '/car1')
        refusal, took = _check('/car1', FIND_S)
        domain = os.environ['ROS_DOMAIN_ID']
        assert refusal is not None and '\n' not in refusal
        assert refusal.startswith(f'ROS domain {domain} already runs a stack in namespace '
                                  '/car1: nodes /car1/serial_bridge')
        assert 'ROS_DOMAIN_ID' in refusal
        print(f'\nfound /car1/serial_bridge in {took:.2f} s')
        refusal, _ = _check(None, bringup.DOMAIN_CHECK_S)
        assert refusal is None


@pytest.mark.slow
def test_a_publisher_of_the_command_topic_is_a_stack():
    """Anything publishing /monet/command (a script, a launch file's node) counts, whatever its
    name; the check's own node never does."""
    with Graph() as graph:
        graph.node('teleop_script', publishes='/monet/command')
        refusal, _ = _check(None, FIND_S)
        assert refusal is not None and 'publishers of /monet/command' in refusal, refusal


@pytest.mark.slow
def test_an_empty_domain_costs_the_stated_wait():
    """Nothing to find: the check answers after DOMAIN_CHECK_S of discovery (plus its start)."""
    refusal, took = _check('/nobody_here', bringup.DOMAIN_CHECK_S)
    assert refusal is None
    print(f'\nempty domain: the check took {took:.2f} s (wait {bringup.DOMAIN_CHECK_S} s)')
    assert took >= bringup.DOMAIN_CHECK_S


def test_a_check_that_cannot_join_the_domain_warns_and_lets_up_start(capsys):
    """rclpy refusing the domain (an invalid id) is a warning, not a refusal: the nodes say why."""
    env = dict(bringup.ros_environment(os.environ), ROS_DOMAIN_ID='300')
    check = bringup.look_for_stack(env, None, wait_s=0.5)
    assert bringup.stack_found(check, env) is None
    err = capsys.readouterr().err
    assert 'warning: could not look for another stack on ROS domain 300' in err, err

"""Backward jumps of /clock (issue 20, item 6): detected, cleared, one line, and carry on.

rclpy's jump callback on ROS time set from /clock (nodes/clock_jump.py) in-process; the
controller and the arbiter as processes on sim time (the stack replay's four nodes are
test_stack_replay.py's loop test); the ROS-free pieces that a jump clears.
"""
import threading

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from ros_harness import NodeProcess, Probe
from rosgraph_msgs.msg import Clock

from monet_ros.model.inference import MapBuffer
from monet_ros.navigation.road_graph import RoadGraph
from monet_ros.navigation.route_tracker import RouteTracker
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos
from monet_ros.nodes.clock_jump import ClockJumpWatch, MIN_BACKWARD_S

S = 10**9


def _clock(seconds):
    return Clock(clock=Time(sec=int(seconds), nanosec=int(round(seconds % 1 * 1e9))))


def test_watch_fires_once_per_backward_jump_of_clock():
    """Forward steps and a step back under MIN_BACKWARD_S are no jump; each real one is one."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('jump_watch', context=context, parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        source = rclpy.create_node('jump_clock', context=context)
        pub = source.create_publisher(Clock, '/clock', 10)
        cleared = []
        watch = ClockJumpWatch(node, lambda: cleared.append(node.get_clock().now()) or 'x')
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.add_node(source)
        steps = [100.0, 101.0, 160.0, 160.0 - MIN_BACKWARD_S / 2, 20.0, 21.0, 5.0, 6.0]
        for t in steps:
            pub.publish(_clock(t))
            deadline = t * S
            # Reliable on one process: each /clock arrives; wait for the node to take it.
            for _ in range(400):
                executor.spin_once(timeout_sec=0.01)
                if node.get_clock().now().nanoseconds == int(round(deadline)):
                    break
            assert node.get_clock().now().nanoseconds == int(round(deadline)), t
        # The clear runs after the new time is set: the two jumps, at 20 s and at 5 s.
        assert [c.nanoseconds for c in cleared] == [20 * S, 5 * S]
        assert watch.jumps == 2
        watch.destroy()
        executor.shutdown()
        node.destroy_node()
        source.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_map_buffer_clear_lets_the_new_timeline_in():
    """A full buffer of later stamps drops every earlier map; cleared, it keeps them again."""
    maps = MapBuffer(capacity=3)
    for stamp in (18, 19, 20):
        maps.add(stamp * S, stamp)
    maps.add(1 * S, 1)
    assert maps.nearest(1 * S, S // 10) is None      # dropped at once as the oldest
    assert maps.clear() == 3 and len(maps) == 0
    maps.add(1 * S, 1)
    assert maps.nearest(1 * S, S // 10) == (1 * S, 1)


def test_route_tracker_restart_plans_again_from_the_next_pose():
    """restart(): the anchor's progress is forgotten and the route planned from the new pose."""
    tracker = RouteTracker(RoadGraph([(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)], [(0, 1), (1, 2)]))
    assert not tracker.restart()                     # no goal: nothing to plan
    tracker.set_goal((20.0, 0.0))
    assert tracker.update((0.0, 0.0, 0.0)).replanned
    for x in np.arange(0.0, 19.0, 1.0):
        state = tracker.update((x, 0.0, 0.0))
    assert not state.replanned and state.anchor_s == pytest.approx(18.0)
    assert tracker.restart()
    state = tracker.update((0.5, 0.0, 0.0))
    assert state.replanned and state.anchor_s == pytest.approx(0.0)
    assert state.route.length == pytest.approx(19.5)    # planned from where the car is now


def _pump_clock(pub, stop, times):
    """Publish /clock at ``times[0]`` onwards, 10 ms apart; jump to the next start on request."""
    k = 0
    t = times[0]
    while not stop['done'].wait(0.01):
        if stop['jump'] > k:
            k += 1
            t = times[k]
        pub.publish(_clock(t))
        t += 0.01


@pytest.mark.slow
@pytest.mark.parametrize('name', ['controller', 'arbiter'])
def test_node_on_sim_time_logs_one_line_per_jump(name):
    """controller / arbiter on use_sim_time: two jumps back of /clock, two lines, still alive."""
    with Probe(f'jump_probe_{name}') as probe:
        pub = probe.publisher(Clock, '/clock', qos.SENSOR)
        pose = probe.publisher(PoseStamped, '/localization/pose', qos.SENSOR)
        stop = {'done': threading.Event(), 'jump': 0}
        pump = threading.Thread(target=_pump_clock, args=(pub, stop, (500.0, 100.0, 10.0)),
                                daemon=True)
        pump.start()
        try:
            with NodeProcess(name, params={'use_sim_time': True}) as node:
                assert probe.wait_for(lambda: 'waiting for' in node.output
                                      or 'hand over' in node.output, 60.0), node.output
                # The node sees /clock before the first jump (it is subscribed and matched).
                assert probe.wait_for(lambda: probe.node.count_subscribers('/clock') > 0, 30.0)
                probe.wait_for(lambda: False, 1.0)
                for k in (1, 2):
                    pose.publish(conv.pose_to_msg(0.0, 0.0, 0.0, stamp_ns=400 * S))
                    stop['jump'] = k
                    assert probe.wait_for(
                        lambda: node.output.count('clock jumped back') >= k, 30.0), node.output
                probe.wait_for(lambda: False, 1.0)
                lines = [ln for ln in node.output.splitlines() if 'clock jumped back' in ln]
                alive = node.alive()
        finally:
            stop['done'].set()
            pump.join(timeout=2.0)
    assert alive and len(lines) == 2, node.output
    assert all(f'[{name}]:' in ln and 'carrying on' in ln for ln in lines), lines
    if name == 'controller':
        assert all('dropped the last pose' in ln for ln in lines), lines

"""``monet-ros up replay BAG`` on a car's bags, the whole stack as real processes (issue 21).

The bags (test/test_up_replay_bags.py, written with rosbags) are 3 s of a drive in env1 as a
car with a RealSense D435i and a Hokuyo UST-20LX records it: the camera under realsense-ros's
names (infra1 848x480 mono8, colour 1280x720 rgb8, or image_transport's jpeg
``<base>/compressed``) with its CameraInfo, urg_node's /scan from a LiDAR mounted at yaw +90
deg in /tf_static, the wheel driver's /odom and odom -> base_link, and the car's localiser's
map -> odom on /tf. They are played with env1's map files (``monet-ros export-map env1``) and a
start pose, and nothing else: ``up replay`` finds the topics itself.

Before issue 21 ``up replay`` refused every one of these bags ("no /camera/image_raw messages
in this bag"); a CompressedImage recorded under /camera/image_raw waited 120 s, then ran with
no frame while every diagnostic said OK, and ``up`` exited 0; a replay that decided nothing
ended with status 0 and no word about it.
"""
import math
import re
import time

from geometry_msgs.msg import PoseStamped, TwistStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import NodeProcess, Probe
import test_up_replay_bags as bags
from tf2_msgs.msg import TFMessage

from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

SECONDS = 3.0
COMMAND, POSE = '/monet/command', '/localization/pose'
DEEP_RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
DEEP_BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
# (cameras, frames a second) of each bag; colour raw at 5 Hz keeps its 2.6 MiB frames to 40 MB.
LAYOUTS = {'infra1': (('infra1',), 15), 'color': (('color',), 5),
           'compressed': (('color/compressed',), 15), 'as_stack_raw': (('as_stack_raw',), 15)}


@pytest.fixture(scope='module')
def car(tmp_path_factory):
    """{'maps': --param arguments of env1's map files and the start pose, 'bags': {...}}."""
    root = tmp_path_factory.mktemp('up_replay_stack')
    args = bags.export_env1(root / 'maps') + bags.start_params()
    made = {}

    def bag(name):
        if name not in made:
            if name == 'camera_only':
                made[name] = bags.car_bag(root / name, cameras=('infra1',), seconds=SECONDS,
                                          lidar=False, tf=False, odom=False)
            else:
                cameras, hz = LAYOUTS[name]
                made[name] = bags.car_bag(root / name, cameras=cameras, seconds=SECONDS,
                                          camera_hz=hz)
        return made[name]
    return {'maps': args, 'bag': bag}


# Replay rate of test_up_replay_finds_a_realsense_camera_and_decides.
LAYOUT_RATE = 0.5


def run_up(bag, *argv, timeout=240.0):
    """Run ``monet-ros up replay BAG ARGV`` to its end: (exit status, output, wall s, probe)."""
    probe = Probe('up_replay_probe')
    try:
        probe.subscribe(TwistStamped, COMMAND, DEEP_RELIABLE)
        probe.subscribe(PoseStamped, POSE, DEEP_BEST_EFFORT)
        probe.subscribe(TFMessage, '/tf', qos.TF)
        start = time.monotonic()
        with NodeProcess('up', cmd=[*bags.monet_ros(), 'up', 'replay', str(bag), *argv]) as up:
            code = up.wait(timeout)
        wall = time.monotonic() - start
        # The last commands were sent before the supervisor stopped the stack; let them land.
        probe.wait_quiet(COMMAND, 1.0)
    finally:
        probe.close()
    return code, up.output, wall, probe


def summary(text):
    """{node: its summary line} of up's closing summary."""
    lines = text.split('monet-ros up: summary', 1)[1].splitlines()[1:]
    return {ln.strip().split(':', 1)[0]: ln.strip() for ln in lines if ln.startswith('    ')}


def _commands(probe):
    return [conv.stamp_to_ns(m.header.stamp) for m in probe.messages(COMMAND)]


@pytest.mark.parametrize('layout', ['infra1', 'color', 'compressed'])
def test_up_replay_finds_a_realsense_camera_and_decides(car, layout):
    """infra1 mono8, colour rgb8 and jpeg: found, remapped, localised, decided; status 0.

    The pose follows the drive with the LiDAR's mount from the bag's /tf_static and /odom as its
    prior, and the car's own map -> odom never reaches /tf (the stack's pose owns it).
    """
    # At half the recorded pace: what is checked is that the camera is found and the stack
    # localises and decides, not its pace; a fresh-clone CI run starved pose at rate 1 (54 of
    # its 120 scans got a pose there, against the half asked).
    code, text, wall, probe = run_up(car['bag'](layout), *car['maps'], '--param',
                                     f'replay.rate={LAYOUT_RATE}')
    print(f'{layout}: up replay took {wall:.1f} s')
    print(text[text.find('monet-ros up: summary'):])
    assert code == 0, text[-4000:]
    frames = round(SECONDS * LAYOUTS[layout][1])
    commands = _commands(probe)
    # Frames before pose's first localisation have no topology map (no_map); a loaded host
    # drops some in the worker (newest first): most, not all, get a command.
    assert 0.5 * frames <= len(commands) <= frames, (len(commands), frames, text[-4000:])
    lines = summary(text)
    assert set(lines) == {'replay', 'pose', 'topology_map', 'monet', 'interpreter'}, lines
    assert f'out commands {len(commands)}' in lines['monet'], lines['monet']
    # pose took the wheel odometry in (its counter, or an input watch's odom_in).
    assert 'odom' in lines['pose'].split('; out')[0], lines['pose']
    assert 'dropped_transforms' in lines['replay'], lines['replay']
    truth = bags.drive(SECONDS, bags.SCAN_HZ)
    errors = [math.hypot(x - truth[s][0], y - truth[s][1]) for x, y, _, s in
              (conv.msg_to_pose(m) for m in probe.messages(POSE)) if s in truth]
    assert len(errors) >= 0.5 * len(truth), (len(errors), text[-4000:])
    assert float(np.median(errors)) < 0.2, (np.median(errors), text[-4000:])
    theirs = [t for m in probe.messages('/tf') for t in m.transforms
              if t.child_frame_id == 'odom' and abs(t.transform.translation.x
                                                    - bags.MAP_ODOM_XY[0]) < 1.0]
    ours = [t for m in probe.messages('/tf') for t in m.transforms if t.child_frame_id == 'odom']
    assert ours and not theirs, (len(ours), len(theirs))


def test_a_compressed_image_under_the_stacks_raw_topic_plays_at_once_and_decides(car):
    """A CompressedImage recorded under /camera/image_raw: found by its type before the start.

    Before issue 21 the monet node subscribed a raw Image there and never matched it: the
    replay waited its 120 s for a subscriber, then played every frame to nobody, and up
    exited 0.
    """
    code, text, wall, probe = run_up(car['bag']('as_stack_raw'), *car['maps'])
    print(f'as_stack_raw: up replay took {wall:.1f} s')
    assert code == 0, text[-4000:]
    assert 'replaying without' not in text and wall < 100.0, (wall, text[-4000:])
    assert f'{bags.STACK_CAMERA} as {bags.STACK_CAMERA}/compressed' in text, text[-4000:]
    frames = round(SECONDS * LAYOUTS['as_stack_raw'][1])
    assert 0.5 * frames <= len(_commands(probe)) <= frames, text[-4000:]


def test_a_replay_that_decides_nothing_says_so_and_exits_3(car):
    """Camera frames, no scan and no map: monet decides nothing, and up says why.

    ``--param replay.rate=2`` (a whole number for a float parameter) passes up's checks and
    the node (before issue 21 the replay node died: expecting type 'DOUBLE').
    """
    code, text, wall, probe = run_up(car['bag']('camera_only'), '--param', 'replay.rate=2')
    print(f'camera_only: up replay took {wall:.1f} s')
    print(text[text.find('monet-ros up: summary'):])
    assert code == 3, text[-4000:]
    assert 'replay finished' in text and 'at rate 2' in text, text[-4000:]
    lines = summary(text)
    assert set(lines) == {'replay', 'monet', 'interpreter'}, lines
    assert 'out commands 0' in lines['monet'] and 'no_map' in lines['monet'], lines
    verdict = [ln for ln in text.splitlines() if 'the replay made no decision' in ln]
    assert len(verdict) == 1 and 'no_map' in verdict[0], text[-4000:]
    assert _commands(probe) == []


def test_the_replay_node_takes_a_whole_number_rate(tmp_path):
    """The README's ``-p rate:=0`` (an integer for a DOUBLE): the node plays and exits 0."""
    bag = bags.tiny_bag(tmp_path / 'bag', {bags.INFRA1: bags.IMAGE}, n=3)
    with NodeProcess('replay', params={'bag': str(bag), 'rate': 0}) as node:
        code = node.wait(60.0)
    assert code == 0 and 'at rate 0' in node.output, node.output


@pytest.mark.parametrize('tail_s', [0.0, 1.0])
def test_the_clock_runs_on_past_the_end_only_with_a_tail(tmp_path, tail_s):
    """clock_tail_s: /clock passes the bag's end by that much (never more), else stops there.

    Nodes on bag time run their /diagnostics timers on /clock: with the clock stopped at the
    last message they never reported the bag's last second, and up's summary undercounted it
    (monet: 27 of 44 commands on a 3 s bag).
    """
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image
    bag = bags.tiny_bag(tmp_path / 'bag', {bags.INFRA1: bags.IMAGE}, n=3)
    end_ns = bags.T0 + 2 * bags.NS // 10
    with Probe('clock_tail_probe') as probe:
        probe.subscribe(Clock, '/clock', qos.SENSOR)
        probe.subscribe(Image, bags.INFRA1, qos.SENSOR)
        params = {'bag': str(bag), 'publish_clock': True, 'clock_tail_s': tail_s,
                  'wait_for_subscribers': 1, 'wait_for_topics': '/clock'}
        with NodeProcess('replay', params=params) as node:
            code = node.wait(60.0)
        # The replay has ended: wait (not a fixed 0.5 s) for the probe to take the last clocks
        # it sent (a loaded host is slow to spin the probe), up to what the test asks of them.
        if tail_s:
            probe.wait_for(lambda: max((conv.stamp_to_ns(m.clock) for m in probe.messages(
                '/clock')), default=0) >= end_ns + int(0.5 * tail_s * bags.NS), 20.0)
        clocks = [conv.stamp_to_ns(m.clock) for m in probe.messages('/clock')]
    assert code == 0, node.output
    # Whatever reached the probe never passed the bag's end plus the tail.
    assert clocks and max(clocks) <= end_ns + int(tail_s * bags.NS), node.output
    # Where the clock stopped, as the replay sent it. /clock is best effort (as ros2 bag
    # play's is), and the shared-memory samples of a process that has ended can be gone
    # before a starved subscriber reads them: one loaded CI run's probe had nothing after
    # 49 of the 200 ms; so the end is read from the replay's own last line.
    stopped = re.search(r'end of bag after 3 messages; /clock stopped at (\d+)\.(\d{9}) s',
                        node.output)
    assert stopped, node.output
    stopped_ns = int(stopped.group(1)) * bags.NS + int(stopped.group(2))
    if tail_s:
        assert end_ns + int(0.5 * tail_s * bags.NS) <= stopped_ns <= end_ns + int(
            tail_s * bags.NS), stopped_ns - end_ns
        assert max(clocks) >= end_ns + int(0.5 * tail_s * bags.NS), (max(clocks) - end_ns)
    else:
        assert stopped_ns == end_ns, stopped_ns - end_ns

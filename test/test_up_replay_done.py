"""Issue 21's done-when, as the issue words it: a car's bag through `up replay` with no help.

The bag is what a car with a RealSense D435i (infra1 848x480 mono8 with its CameraInfo, under
realsense-ros's names), a Hokuyo UST-20LX on /scan mounted at yaw +90 deg in /tf_static, and
wheel odometry on /odom records, written with the independent rosbags library
(test/test_up_replay_bags.py). It plays through

    monet-ros up replay BAG --param pose.map_file=MAP --param topology_map.graph_file=GRAPH \
        --goal X,Y

with no other parameter: no initial pose, no topic names. The stack must find the car on the
map, follow the bag's odometry within 1 m and 15 deg over 15 s, decide at least 95% of the camera
frames after it localised, and end with its summary and exit status 0.
"""
import math

import pytest
import test_up_replay_bags as bags
from test_up_replay_stack import COMMAND, POSE, run_up, summary

from monet_ros.nodes import conversions as conv

# Every test here starts nodes or processes, or takes seconds: not in make test-fast.
pytestmark = pytest.mark.slow

# 30 s straight along env1's south corridor at 0.6 m/s: the search needs the T junction in
# range (found after about 13 s of scans here), then 15 s of tracking are left.
SECONDS, CAMERA_HZ = 30.0, 10
GOAL = '--goal=63,1'


@pytest.fixture(scope='module')
def car_run(tmp_path_factory):
    root = tmp_path_factory.mktemp('done_when')
    bag = bags.car_bag(root / 'car', cameras=('infra1',), seconds=SECONDS, camera_hz=CAMERA_HZ,
                       turn_rate=0.0)
    maps = bags.export_env1(root / 'maps')
    return run_up(bag, *maps, GOAL, timeout=400.0)


# Its fixture runs the whole stack (about 90 s of CPU; run_up allows 400 s): on 4 workers sharing
# the 2 cores that came to 300 s, pytest.ini's limit; 600 s is still a hang's limit.
@pytest.mark.timeout(600)
def test_a_car_bag_plays_through_up_replay_with_no_other_parameter(car_run):
    """Localised without an initial pose, on the odometry, 95% decided, summary, status 0."""
    code, text, wall, probe = car_run
    print(f'up replay took {wall:.1f} s')
    print(text[text.find('monet-ros up: summary'):])
    assert code == 0, text[-4000:]
    lines = summary(text)
    assert {'replay', 'pose', 'topology_map', 'monet', 'interpreter'} <= set(lines), lines
    found = [line for line in text.splitlines() if 'global localisation found the car' in line]
    assert len(found) == 1, text[-4000:]

    poses = [conv.msg_to_pose(m) for m in probe.messages(POSE)]
    assert poses, text[-4000:]
    first_ns = min(stamp for _, _, _, stamp in poses)
    # The bag's wheel odometry is the true drive in the odometry's frame (no drift here): the
    # pose must follow it from the moment it localised, for at least 15 s.
    truth = bags.drive(SECONDS, bags.SCAN_HZ, turn_rate=0.0)
    tracked = [(stamp, x, y, yaw) for x, y, yaw, stamp in poses if stamp in truth]
    span_s = (max(s for s, *_ in tracked) - first_ns) / 1e9
    assert span_s >= 15.0, (span_s, text[-4000:])
    worst_m = max(math.hypot(x - truth[s][0], y - truth[s][1]) for s, x, y, _ in tracked)
    worst_deg = max(abs(math.degrees(math.remainder(yaw - truth[s][2], math.tau)))
                    for s, _, _, yaw in tracked)
    print(f'localised {(first_ns - bags.T0) / 1e9:.1f} s into the bag; tracked {span_s:.1f} s, '
          f'worst {worst_m:.2f} m / {worst_deg:.1f} deg over {len(tracked)} poses')
    assert worst_m <= 1.0 and worst_deg <= 15.0, (worst_m, worst_deg)

    frames = sorted(bags.drive(SECONDS, CAMERA_HZ, turn_rate=0.0))
    after = [t for t in frames if t >= first_ns]
    decided = {conv.stamp_to_ns(m.header.stamp) for m in probe.messages(COMMAND)}
    share = sum(1 for t in after if t in decided) / len(after)
    # Where the undecided frames are, s after the first pose, should it fail (a start-up
    # hop, or a starved stretch mid-bag).
    missed = [round((t - first_ns) / 1e9, 1) for t in after if t not in decided]
    print(f'{share:.1%} of the {len(after)} frames after localisation decided; undecided at '
          f'{missed} s after it')
    assert share >= 0.95, (share, missed, text[-4000:])

"""The demo reports its latency hop by hop from the nodes' trace files, as the bench does.

Trace files are written by hand (nodes/trace.py's line format) for a run with one frame the
sim did not render, one monet superseded and one it found stale; the report must count every
frame due after the first decision once, as decided or with its reason, and time every hop.
"""
from monet_ros import demo
from monet_ros.bench.stack import STACK_HOPS

MS = 1_000_000


def _write(paths, events):
    for role, lines in events.items():
        paths[role].write_text(''.join(f'{kind} {stamp} {t}\n' for kind, stamp, t in lines),
                               encoding='ascii')


def test_stack_hops_counts_every_frame_and_times_every_hop(tmp_path):
    paths = demo.trace_paths(tmp_path)
    assert set(paths) == {'camera', 'monet', 'serial_bridge'}
    sim, monet, bridge = [], [], []
    for k in range(100):
        stamp, t = 10_000 + k, (1000 + 66 * k) * MS
        sim.append(('due', stamp, t))
        if k == 40:
            continue                                 # the renderer was busy
        sim.append(('publish', stamp, t + 20 * MS))
        monet.append(('receive', stamp, t + 21 * MS))
        if k == 0:
            monet.append(('no_map', stamp, t + 22 * MS))   # before the first decision
            continue
        if k in (50, 60):
            monet.append(('superseded' if k == 50 else 'stale', stamp, t + 22 * MS))
            continue
        monet += [('take', stamp, t + 22 * MS), ('inferred', stamp, t + 29 * MS),
                  ('command', stamp, t + 30 * MS)]
        bridge += [('receive', stamp, t + 31 * MS), ('write', stamp, t + 32 * MS)]
    _write(paths, {'camera': sim, 'monet': monet, 'serial_bridge': bridge})
    hops = demo.stack_hops(paths)
    # From the first command's frame (k = 1) to 1 s before the last frame due.
    due = hops['due']
    assert due == sum(1 for k in range(1, 100) if 1066 + 66 * (k - 1) <= 1000 + 66 * 99 - 1000)
    assert hops['decided'] + sum(hops['not_decided'].values()) == due
    assert hops['not_decided'] == {
        'not rendered by the sim (its renderer was still busy)': 1,
        'monet: superseded': 1, 'monet: stale': 1}
    assert 0 < hops['decided_share'] < 1 and hops['decided'] == due - 3
    keys = {r['key']: r for r in hops['rows']}
    assert list(keys) == [key for key, *_ in STACK_HOPS]
    assert all(keys[k]['samples'] > 0 for k in keys)
    lines = demo.hop_lines(hops)
    assert lines[0].startswith('latency hop by hop')
    assert any('sim render' in line for line in lines)
    assert lines[-1].startswith(f'decided after the first decision: {due - 3} of {due}')
    assert 'monet: superseded 1' in lines[-1]


def test_no_command_is_said_in_one_line(tmp_path):
    paths = demo.trace_paths(tmp_path, 'hybrid_')
    _write(paths, {'camera': [('due', 1, 5), ('publish', 1, 6)], 'monet': [('receive', 1, 7)],
                   'serial_bridge': []})
    assert demo.stack_hops(paths) is None
    assert demo.hop_lines(None) == ['latency hop by hop: no frame was commanded']

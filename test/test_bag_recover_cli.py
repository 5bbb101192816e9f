"""``monet-ros recover-bag BAG``: an interrupted bag becomes a closed one, said in one line.

The bags are a real record node killed with SIGKILL and a writer that flushed but never closed
(mcap and sqlite3); a complete bag is left alone, and a bag that cannot be recovered or an
output that exists is one line on stderr with exit status 2.
"""
import os
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from ros_harness import diagnostic_count, NodeProcess, Probe

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags.reader import BagError, open_bag
from monet_ros.bags.writer import BagWriter, WriterConfig
from monet_ros.nodes import conversions as conv
from monet_ros.nodes import qos

CMD = '/recover_cli/command'


def _cli(*args):
    proc = subprocess.run([sys.executable, '-m', 'monet_ros.cli', 'recover-bag', *map(str, args)],
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout.strip().splitlines(), proc.stderr.strip().splitlines()


@pytest.mark.slow
def test_a_record_node_killed_by_sigkill_is_recovered(tmp_path):
    """SIGKILL after 10 flushed messages: the CLI writes BAG_recovered, closed, with all 10."""
    out = tmp_path / 'bag'
    with Probe('recover_cli_probe') as probe:
        pub = probe.publisher(TwistStamped, CMD, qos.COMMAND)
        probe.subscribe_diagnostics()
        params = {'output': str(out), 'topics': CMD, 'flush_period_s': 0.1}
        with NodeProcess('record', params=params) as node:
            assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 30.0), node.output
            for k in range(10):
                stamp = probe.node.get_clock().now().nanoseconds
                pub.publish(conv.command_to_msg(0.01 * k, 0.5, stamp_ns=stamp))
                time.sleep(0.02)
            # All 10 flushed, as the recorder reports it (not a fixed sleep), then SIGKILL.
            probe.wait_for(lambda: diagnostic_count(probe, 'record', 'flushed') >= 10, 30.0)
            os.killpg(node.proc.pid, signal.SIGKILL)
            node.proc.wait(10.0)
    with pytest.raises(BagError, match='never closed'):
        open_bag(out)
    code, stdout, stderr = _cli(out)
    assert code == 0 and len(stdout) == 1 and not stderr, (code, stdout, stderr)
    fixed = tmp_path / 'bag_recovered'
    assert stdout[0].startswith(f'{fixed}: recovered 10 messages on 1 topic'), stdout
    assert 'never closed' in stdout[0]
    with open_bag(fixed) as bag:                 # strict: the copy is complete
        assert bag.complete and bag.topics[CMD].count == 10
        assert bag.topics[CMD].msgtype == m.TWIST_STAMPED
    assert not (out / 'metadata.yaml').exists()  # the source is left as it was


def _unfinished(path, storage, flushed=5, unflushed=3):
    """A writer that flushed ``flushed`` images, wrote ``unflushed`` more and never closed."""
    cfg = WriterConfig(storage=storage, flush_period_s=1e9)
    writer = BagWriter(path, config=cfg).open()
    writer.add_topic('/camera/image_raw', m.IMAGE, 'sensor')
    for k in range(flushed + unflushed):
        writer.write('/camera/image_raw', k, m.numpy_to_image(
            np.full((4, 6), k, np.uint8), stamp_ns=k, frame_id='cam'))
        if k == flushed - 1:
            writer.flush()
    return writer


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_an_unfinished_writer_is_recovered_in_process(tmp_path, capsys, storage):
    """Through cli.main: every flushed message, one stdout line, the given --out."""
    writer = _unfinished(tmp_path / 'bag', storage)
    out = tmp_path / 'fixed'
    assert cli.main(['recover-bag', str(tmp_path / 'bag'), '--out', str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'{out}: recovered '), lines
    with open_bag(out) as bag:
        assert bag.complete and bag.storage == storage
        n = bag.message_count
        assert n >= 5 and [msg.stamp_ns for msg in bag] == list(range(n))
    assert f'recovered {n} messages on 1 topic' in lines[0]
    del writer


@pytest.mark.slow
def test_a_complete_bag_is_left_alone(tmp_path):
    """A closed bag: 'nothing to recover', exit 0, nothing written."""
    _unfinished(tmp_path / 'bag', 'mcap').close()
    code, stdout, stderr = _cli(tmp_path / 'bag')
    assert code == 0 and len(stdout) == 1 and 'nothing to recover' in stdout[0], stdout
    assert 'complete already (8 messages on 1 topic' in stdout[0]
    assert not (tmp_path / 'bag_recovered').exists()


@pytest.mark.slow
def test_what_cannot_be_recovered_is_one_line_and_exit_2(tmp_path):
    """No such bag; an --out that exists: one stderr line naming it, exit 2."""
    code, stdout, stderr = _cli(tmp_path / 'nothing')
    assert code == 2 and not stdout and len(stderr) == 1, (stdout, stderr)
    assert stderr[0].startswith('monet-ros recover-bag: error: ') and 'no such bag' in stderr[0]
    _unfinished(tmp_path / 'bag', 'mcap')
    (tmp_path / 'taken').mkdir()
    code, stdout, stderr = _cli(tmp_path / 'bag', '--out', tmp_path / 'taken')
    assert code == 2 and len(stderr) == 1 and 'exists already' in stderr[0], stderr
    assert 'Traceback' not in ''.join(stderr)

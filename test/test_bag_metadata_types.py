"""A bag whose metadata.yaml names another type than its storage is refused, naming both.

The storage (an MCAP channel's schema, a sqlite3 topics row) is what the messages were written
with; metadata.yaml is a summary beside it. A disagreement means the bag was modified, so the
reader refuses it in one line naming the topic and both types, as it refuses counts that
disagree; with recover=True (and ``monet-ros recover-bag``) it trusts the storage, says so in
``problems``, and the rewritten bag agrees with itself again. The replay node therefore stops
at start-up instead of playing messages under a type the bag's summary does not name.
"""
import pytest
from ros_harness import NodeProcess
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
import yaml

from monet_ros import cli
from monet_ros.bags import messages as m
from monet_ros.bags.reader import BagError, open_bag, recover_bag
from monet_ros.bags.writer import BagWriter, WriterConfig

LABEL, COMMAND = '/task/label', '/monet/command'


def _project_bag(path, storage):
    with BagWriter(path, config=WriterConfig(storage=storage)) as w:
        w.add_topic(LABEL, m.STRING, 'latched')
        w.add_topic(COMMAND, m.TWIST_STAMPED, 'command')
        for k in range(3):
            w.write(LABEL, 10 + k, m.string_to_msg(f'L{k}'))
            w.write(COMMAND, 20 + k, m.command_to_msg(0.1, 0.5, stamp_ns=20 + k))


def _rosbags_bag(path, storage):
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    with RosbagsWriter(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(LABEL, m.STRING, typestore=m.typestore())
        for k in range(3):
            w.write(conn, 10 + k, m.serialize(m.string_to_msg(f'L{k}')))


def _retype(path, topic, msgtype):
    """Edit metadata.yaml so that ``topic`` is listed as ``msgtype``."""
    meta_path = path / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    for entry in meta['rosbag2_bagfile_information']['topics_with_message_count']:
        if entry['topic_metadata']['name'] == topic:
            entry['topic_metadata']['type'] = msgtype
    meta_path.write_text(yaml.safe_dump(meta))


@pytest.mark.parametrize('make', [_project_bag, _rosbags_bag], ids=['writer', 'rosbags'])
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_metadata_naming_another_type_is_refused_naming_both(tmp_path, capsys, make, storage):
    """metadata.yaml says TwistStamped for a String topic: one line, topic and both types."""
    bag = tmp_path / 'bag'
    make(bag, storage)
    with open_bag(bag) as ok:                 # as written, the two agree
        assert ok.complete and ok.topics[LABEL].msgtype == m.STRING
    _retype(bag, LABEL, m.TWIST_STAMPED)
    with pytest.raises(BagError) as err:
        open_bag(bag)
    message = str(err.value)
    assert '\n' not in message
    assert LABEL in message and m.TWIST_STAMPED in message and m.STRING in message, message
    assert 'metadata.yaml' in message and 'recover' in message
    # Recover trusts the storage: the messages decode as what they were written as.
    with open_bag(bag, recover=True) as rec:
        assert not rec.complete and any(LABEL in p and m.TWIST_STAMPED in p for p in rec.problems)
        assert rec.topics[LABEL].msgtype == m.STRING
        assert [x.decode().data for x in rec.messages(LABEL)] == ['L0', 'L1', 'L2']
    assert recover_bag(bag, tmp_path / 'fixed') == rec.message_count
    with open_bag(tmp_path / 'fixed') as fixed:
        assert fixed.complete and fixed.topics[LABEL].msgtype == m.STRING
    # The command the refusal names does the same, in one line naming what was wrong.
    assert cli.main(['recover-bag', str(bag), '--out', str(tmp_path / 'fixed2')]) == 0
    line = capsys.readouterr().out.strip()
    assert '\n' not in line and f'lists topic {LABEL} as {m.TWIST_STAMPED}' in line, line


@pytest.mark.slow
def test_replay_node_refuses_such_a_bag_in_one_line(tmp_path):
    """The replay node does not play it: exit 1, one FATAL line naming the topic."""
    bag = tmp_path / 'bag'
    _project_bag(bag, 'mcap')
    _retype(bag, COMMAND, m.STRING)
    with NodeProcess('replay', params={'bag': str(bag), 'rate': 0.0}) as node:
        code = node.wait(60.0)
    fatal = [ln for ln in node.output.splitlines() if ln.startswith('[FATAL]')]
    assert code == 1 and len(fatal) == 1 and 'Traceback' not in node.output, node.output
    assert COMMAND in fatal[0] and m.STRING in fatal[0] and m.TWIST_STAMPED in fatal[0]

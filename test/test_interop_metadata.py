"""A bag directory whose metadata.yaml does not describe its storage files (another tool
rewrote one and not the other, a file copied in by hand): one line naming what metadata.yaml
gets wrong, where rosbags' own error called the intact file damaged and suggested a repair, or
the bag lost a topic without a word.  The bags are written by rosbags' Writer."""
import os
import shutil
import subprocess
import sys

import pytest
from rosbags_copy import rosbags_copy

from dmf_cpva_ros.bag.reader import BagReader, read_speed_topic
from dmf_cpva_ros.errors import BagError

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _edit(bag, old, new):
    meta = os.path.join(bag, 'metadata.yaml')
    with open(meta, encoding='utf-8') as fh:
        text = fh.read()
    assert old in text
    with open(meta, 'w', encoding='utf-8') as fh:
        fh.write(text.replace(old, new))
    return meta


def _refused(bag):
    """The line BagReader refuses ``bag`` with."""
    with pytest.raises(BagError) as err:
        BagReader(bag)
    return str(err.value)


def _track(bag):
    p = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'track', bag, '--out',
                        os.path.join(os.path.dirname(bag), 'o.csv')], capture_output=True,
                       text=True, timeout=120, env={**os.environ, 'PYTHONPATH': ROOT})
    assert 'Traceback' not in p.stderr, p.stderr
    return p


def test_a_topic_metadata_yaml_renamed_is_named_not_lost(tmp_path):
    """metadata.yaml names /dmf/speedz, the MCAP file's channel is /dmf/speeds: the bag said
    'no topic /dmf/speeds; the bag has ... /dmf/speedz' and --topic /dmf/speedz 'has no
    messages', the 40 batches in the file unread."""
    bag = rosbags_copy(tmp_path / 'b')
    meta = _edit(bag, 'name: /dmf/speeds', 'name: /dmf/speedz')
    line = _refused(bag)
    assert line == (
        f'{meta}: does not list /dmf/speeds (40 messages), which the storage files hold (it '
        f'lists /dmf/speedz, which they do not); move metadata.yaml aside and they are read '
        f'by their own summary')
    p = _track(bag)
    assert p.returncode == 2 and p.stderr.strip() == f'dmf-cpva: error: {line}'
    os.rename(meta, meta + '.aside')              # what the line says: then it reads
    t, _, _ = read_speed_topic(bag, '/dmf/speeds')
    assert len(t) == 40 * 100


def test_an_empty_relative_file_paths_is_named_not_a_damaged_file(tmp_path):
    bag = rosbags_copy(tmp_path / 'b')
    meta = _edit(bag, 'relative_file_paths:\n  - b.mcap\n', 'relative_file_paths:\n')
    said = _refused(bag)
    assert said == (
        f'{meta}: relative_file_paths lists no storage file, but the directory holds b.mcap; '
        f'move metadata.yaml aside and they are read by their own summary')
    assert 'damaged' not in said and 'repair' not in said


@pytest.mark.parametrize('written, said', [('mcap', 'sqlite3'), ('sqlite3', 'mcap')])
def test_a_storage_identifier_other_than_the_files_is_named(tmp_path, written, said):
    """storage_identifier sqlite3 over an MCAP file: 'damaged sqlite3 bag (Cannot open
    database ...: file is not a database); ... salvage ... with "dmf-cpva bag repair"'."""
    bag = rosbags_copy(tmp_path / 'b', storage=written)
    meta = _edit(bag, f'storage_identifier: {written}', f'storage_identifier: {said}')
    name, kind = ('b.mcap', 'MCAP') if written == 'mcap' else ('b.db3', 'SQLite')
    line = _refused(bag)
    assert line == (f'{meta}: storage_identifier {said}, but {name} is an {kind} '
                    f'file; move metadata.yaml aside and it is read by its content')
    p = _track(bag)
    assert p.returncode == 2 and p.stderr.strip() == f'dmf-cpva: error: {line}'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_consistent_bags_read_as_before(tmp_path, storage):
    bag = rosbags_copy(tmp_path / 'b', storage=storage)
    with BagReader(bag) as r:
        assert r.topic_info['/dmf/speeds'].count == 40
    shutil.rmtree(bag)


def test_a_damaged_sqlite3_bag_does_not_suggest_the_mcap_only_repair(tmp_path):
    """A .db3 cut short: the line said 'salvage the intact messages with "dmf-cpva bag repair
    BAG"', which then refused it ('bag repair rebuilds MCAP files only')."""
    bag = rosbags_copy(tmp_path / 'b', storage='sqlite3')
    db = os.path.join(bag, 'b.db3')
    with open(db, 'rb') as fh:
        data = fh.read()
    with open(db, 'wb') as fh:
        fh.write(data[:len(data) * 55 // 100])
    p = _track(bag)
    assert p.returncode == 2
    line = p.stderr.strip()
    assert line.startswith(f'dmf-cpva: error: {bag}: damaged sqlite3 bag (') and '\n' not in line
    assert line.endswith('); it cannot be salvaged here ("dmf-cpva bag repair" rebuilds '
                         'MCAP files only)'), line

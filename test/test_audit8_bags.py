"""Interoperability audit 8 of the bag side, as an independent ROS 2 engineer tests it.

1. Our bags read by independent readers: ``rosbags`` (Reader + its own CDR deserializer) and the
   ``mcap`` + ``mcap_ros2`` decoder (which parses the schema text we store) give every message
   with the values our reader gives; metadata.yaml follows rosbag2 Jazzy's conventions and its
   counts and time ranges are those of the file.
2. Bags written by other tools read by ours: rosbags' Writer (mcap, sqlite3, message and file
   compression, a bag split in two files, extra topics of unknown types, a topic with no
   messages), mcap_ros2's writer (no metadata.yaml, no QoS metadata), messages written out of
   log-time order, Float64MultiArray layouts other writers fill (no labels, strides 0,
   ``data_offset``, padded rows, an empty ``layout.dim``), Humble / Iron's ``ROS_DISTRO``
   metadata key, split files without metadata.yaml, an unindexed MCAP out of order.
3. Live subscribers that are not ours (plain rclpy, another process, QoS other than ours) on the
   powertrain_sim and bag_player topics: the compatible ones receive, the incompatible ones
   are named by the publishing node.
"""
import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dmf_cpva_ros import pipeline
from dmf_cpva_ros.bag.cdr import decode_f64_array, decode_rows
from dmf_cpva_ros.bag.reader import BagReader, read_speed_topic
from dmf_cpva_ros.bag.writer import BagWriter
from dmf_cpva_ros.errors import BagError

from conftest import config_path
import procs

HERE = os.path.dirname(os.path.abspath(__file__))
BAGS = os.path.join(HERE, '..', 'bags')
F64 = 'std_msgs/msg/Float64MultiArray'
T0 = 1_700_000_000_000_000_000
INF = {'sec': 9223372036, 'nsec': 854775807}


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg('int32 a\nstring label\n', 'my_pkg/msg/Foo'))
    return ts


def cli(*args):
    res = subprocess.run(pipeline.executable('dmf-cpva') + list(args), capture_output=True,
                         text=True, timeout=300)
    assert 'Traceback' not in res.stdout + res.stderr, res.stderr
    return res


# -- 1. our bags, independent readers ---------------------------------------------------------
@pytest.mark.parametrize('name', ['idle_dmf', 'runup_bifilar'])
def test_shipped_bags_read_the_same_by_rosbags_and_mcap_ros2(name):
    from mcap.reader import make_reader
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.rosbag2 import Reader
    bag = os.path.join(BAGS, name)
    ts = typestore()
    with BagReader(bag) as ours:
        mine = [(t, ns, bytes(raw)) for t, _, raw, ns, _ in ours.messages()]
    with Reader(bag) as rb:
        theirs = [(c.topic, ns, ts.deserialize_cdr(raw, c.msgtype))
                  for c, ns, raw in rb.messages()]
        for c in rb.connections:                 # the hash is the type's, as rosbags computes
            assert c.digest == ts.hash_rihs01(c.msgtype), c.topic
    mcap_file = os.path.join(bag, f'{name}_0.mcap')
    with open(mcap_file, 'rb') as fh:
        decoded = [(m.channel.topic, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(fh)]
    assert len(mine) == len(theirs) == len(decoded) > 1000
    for (topic, ns, raw), (t2, ns2, m2), (t3, ns3, m3) in zip(mine, theirs, decoded):
        assert topic == t2 == t3 and ns == ns2 == ns3
        if topic == '/clock':
            sec, nsec = np.frombuffer(raw[4:12], '<i4')[0], np.frombuffer(raw[8:12], '<u4')[0]
            assert (m2.clock.sec, m2.clock.nanosec) == (m3.clock.sec, m3.clock.nanosec) == \
                (sec, nsec)
            continue
        data, dims = decode_f64_array(raw)
        for m in (m2, m3):
            np.testing.assert_array_equal(np.asarray(m.data, dtype=float), data)
            assert [(d.label, d.size, d.stride) for d in m.layout.dim] == dims
            assert m.layout.data_offset == 0

    # metadata.yaml as rosbag2 Jazzy writes it, its numbers those of the file
    with open(os.path.join(bag, 'metadata.yaml')) as fh:
        info = yaml.safe_load(fh)['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == [f'{name}_0.mcap']
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert isinstance(info['ros_distro'], str) and info['ros_distro']
    assert 'custom_data' in info
    times = [ns for _, ns, _ in mine]
    assert info['message_count'] == len(mine)
    assert info['starting_time']['nanoseconds_since_epoch'] == min(times)
    assert info['duration']['nanoseconds'] == max(times) - min(times)
    assert info['files'] == [{'path': f'{name}_0.mcap',
                              'starting_time': info['starting_time'],
                              'duration': info['duration'],
                              'message_count': len(mine)}]
    with open(mcap_file, 'rb') as fh:
        reader = make_reader(fh)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == 'ros2'
    stats = summary.statistics
    assert (stats.message_count, stats.message_start_time, stats.message_end_time) == \
        (len(mine), min(times), max(times))
    channels = {c.topic: c for c in summary.channels.values()}
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        topic = meta['name']
        assert entry['message_count'] == sum(t == topic for t, _, _ in mine), topic
        assert meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'] == ts.hash_rihs01(meta['type'])
        qos = meta['offered_qos_profiles']
        assert isinstance(qos, list) and qos, topic                 # v9: a sequence
        for p in qos:
            assert p['reliability'] in ('reliable', 'best_effort')
            assert p['durability'] in ('volatile', 'transient_local')
            assert p['deadline'] == p['lifespan'] == p['liveliness_lease_duration'] == INF
        ch = channels[topic]
        assert ch.message_encoding == 'cdr'
        assert summary.schemas[ch.schema_id].name == meta['type']
        assert summary.schemas[ch.schema_id].encoding == 'ros2msg'
        assert yaml.safe_load(ch.metadata['offered_qos_profiles']) == qos
        assert ch.metadata['topic_type_hash'] == meta['type_description_hash']
        assert stats.channel_message_counts[ch.id] == entry['message_count']


def test_an_lz4_bag_of_our_writer_reads_the_same_by_rosbags_and_mcap_ros2(tmp_path):
    """The recorder's lz4 option: small chunks, so that messages span several of them."""
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.rosbag2 import Reader
    ts = typestore()
    raws = [bytes(ts.serialize_cdr(ts.types['std_msgs/msg/String'](data='x' * k),
                                   'std_msgs/msg/String')) for k in range(300)]
    bag = str(tmp_path / 'lz4')
    with BagWriter(bag, chunk_size=4096, compression='lz4') as w:
        w.add_topic('/s', 'std_msgs/msg/String')
        for k, raw in enumerate(raws):
            w.write('/s', raw, T0 + k * 1000)
    with Reader(bag) as rb:
        got = [ts.deserialize_cdr(raw, c.msgtype).data for c, _, raw in rb.messages()]
    with open(os.path.join(bag, 'lz4_0.mcap'), 'rb') as fh:
        got2 = [m.ros_msg.data for m in read_ros2_messages(fh)]
    assert got == got2 == ['x' * k for k in range(300)]


# -- 2. bags of other writers, our reader ------------------------------------------------------
def source(n=40):
    """The first ``n`` /dmf/speeds batches of a shipped bag (raw) and their samples."""
    with BagReader(os.path.join(BAGS, 'runup_dmf')) as b:
        raws = [bytes(raw) for _, _, raw, _, _ in b.messages(['/dmf/speeds'])][:n]
    rows = np.concatenate([decode_rows(r)[0] for r in raws], axis=1)
    return raws, rows


def relayout(ts, raw, kind):
    """The same batch as another writer lays it out."""
    T = ts.types
    m = ts.deserialize_cdr(raw, F64)
    (r, n) = (m.layout.dim[0].size, m.layout.dim[1].size)
    dim = T['std_msgs/msg/MultiArrayDimension']
    data, offset = np.asarray(m.data), 0
    if kind == 'nolabels':
        dims = [dim(label='', size=r, stride=r * n), dim(label='', size=n, stride=n)]
    elif kind == 'zerostride':
        dims = [dim(label='row', size=r, stride=0), dim(label='sample', size=n, stride=0)]
    elif kind == 'offset':                       # 3 values of padding before the array
        dims, offset = list(m.layout.dim), 3
        data = np.concatenate([np.full(3, -7.0), data])
    elif kind == 'padded':                       # each row padded to n + 4 values
        dims = [dim(label='row', size=r, stride=r * (n + 4)),
                dim(label='sample', size=n, stride=n + 4)]
        data = np.concatenate([np.pad(data.reshape(r, n), ((0, 0), (0, 4)),
                                      constant_values=-7.0)]).ravel()
    elif kind == 'empty':
        dims = []
    elif kind == 'transposed':                   # samples x rows, the values interleaved
        dims = [dim(label='sample', size=n, stride=r * n), dim(label='row', size=r, stride=r)]
        data = data.reshape(r, n).T.ravel()
    lay = T['std_msgs/msg/MultiArrayLayout'](dim=dims, data_offset=offset)
    return bytes(ts.serialize_cdr(T[F64](layout=lay, data=data), F64))


def write_rosbags(path, raws, storage='mcap', compress=None, extra=False, empty=False,
                  split=None):
    """rosbags' Writer; ``split``: the messages in two files NAME_0 / NAME_1 with one
    metadata.yaml listing both, as rosbag2 splits a recording."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    parts = [raws] if not split else [raws[:split], raws[split:]]
    docs = []
    for k, part in enumerate(parts):
        p = path if not split else f'{path}.part{k}'
        w = Writer(p, version=9, storage_plugin=plugin)
        if compress:
            w.set_compression(getattr(CompressionMode, compress), CompressionFormat.ZSTD)
        first = 0 if not split else sum(len(x) for x in parts[:k])
        with w:
            c = w.add_connection('/dmf/speeds', F64, typestore=ts)
            cf = w.add_connection('/foo', 'my_pkg/msg/Foo', typestore=ts) if extra else None
            if empty:
                w.add_connection('/nothing', 'std_msgs/msg/String', typestore=ts)
            for i, raw in enumerate(part, start=first):
                w.write(c, T0 + i * 50_000_000, raw)
                if cf is not None and i % 3 == 0:
                    w.write(cf, T0 + i * 50_000_000 + 1, bytes(ts.serialize_cdr(
                        ts.types['my_pkg/msg/Foo'](a=i, label='x'), 'my_pkg/msg/Foo')))
        if split:
            with open(os.path.join(p, 'metadata.yaml')) as fh:
                docs.append(yaml.safe_load(fh)['rosbag2_bagfile_information'])
    if split:
        os.makedirs(path)
        name = os.path.basename(path)
        files = []
        for k, doc in enumerate(docs):
            (old,) = doc['relative_file_paths']
            new = f'{name}_{k}' + old[len(f'{name}.part{k}'):]
            shutil.move(os.path.join(f'{path}.part{k}', old), os.path.join(path, new))
            shutil.rmtree(f'{path}.part{k}')
            files.append(new)
        info = dict(docs[0])
        end = docs[1]['starting_time']['nanoseconds_since_epoch'] + \
            docs[1]['duration']['nanoseconds']
        info['relative_file_paths'] = files
        info['message_count'] = sum(d['message_count'] for d in docs)
        info['duration'] = {'nanoseconds': end - info['starting_time']['nanoseconds_since_epoch']}
        info['topics_with_message_count'] = [
            dict(a, message_count=a['message_count'] + b['message_count'])
            for a, b in zip(docs[0]['topics_with_message_count'],
                            docs[1]['topics_with_message_count'])]
        info['files'] = [dict(d['files'][0], path=f) for d, f in zip(docs, files)]
        with open(os.path.join(path, 'metadata.yaml'), 'w') as fh:
            yaml.safe_dump({'rosbag2_bagfile_information': info}, fh, sort_keys=False)
    return path


def write_mcap_ros2(path, raws, order=None):
    """mcap_ros2's writer (what Foxglove-style tools write): a bare .mcap, no metadata.yaml,
    no QoS or hash channel metadata, messages given as dicts and serialized by it."""
    from mcap_ros2.writer import Writer
    ts = typestore()
    rows = list(enumerate(raws))
    if order is not None:
        rows = [rows[i] for i in order]
    with open(path, 'wb') as fh:
        w = Writer(fh)
        schema = w.register_msgdef(F64, ts.generate_msgdef(F64)[0])
        for i, raw in rows:
            m = ts.deserialize_cdr(raw, F64)
            w.write_message('/dmf/speeds', schema, {
                'layout': {'dim': [{'label': d.label, 'size': d.size, 'stride': d.stride}
                                   for d in m.layout.dim], 'data_offset': 0},
                'data': list(m.data)}, log_time=T0 + i * 50_000_000,
                publish_time=T0 + i * 50_000_000)
        w.finish()
    return path


CASES = ['mcap', 'sqlite3', 'message_zstd', 'sqlite3_message_zstd', 'file_zstd', 'split',
         'split_file_zstd', 'extra_unknown_topic', 'empty_topic', 'mcap_ros2_bare',
         'mcap_ros2_out_of_order', 'layout_nolabels', 'layout_zerostride',
         'layout_data_offset', 'layout_padded_rows']


def make_case(tmp, case, raws):
    path = str(tmp / case)
    if case.startswith('layout_'):
        ts = typestore()
        return write_rosbags(path, [relayout(ts, r, case[len('layout_'):].replace(
            '_rows', '').replace('data_', '')) for r in raws])
    if case == 'mcap_ros2_bare':
        return write_mcap_ros2(path + '.mcap', raws)
    if case == 'mcap_ros2_out_of_order':
        order = list(np.random.default_rng(3).permutation(len(raws)))
        return write_mcap_ros2(path + '.mcap', raws, order)
    kw = {'mcap': {}, 'sqlite3': {'storage': 'sqlite3'},
          'message_zstd': {'compress': 'MESSAGE'},
          'sqlite3_message_zstd': {'storage': 'sqlite3', 'compress': 'MESSAGE'},
          'file_zstd': {'compress': 'FILE'}, 'split': {'split': 17},
          'split_file_zstd': {'split': 17, 'compress': 'FILE'},
          'extra_unknown_topic': {'extra': True}, 'empty_topic': {'empty': True}}[case]
    return write_rosbags(path, raws, **kw)


@pytest.mark.parametrize('case', CASES)
def test_bags_of_other_writers_give_the_samples_they_hold(tmp_path, case):
    """What ``dmf-cpva track BAG --topic /dmf/speeds`` reads: the samples the other writer
    stored, every one, in order, whatever the storage, compression, split or layout."""
    raws, rows = source()
    path = make_case(tmp_path, case, raws)
    t, omega, flags = read_speed_topic(path, '/dmf/speeds', 0)
    _, omega_g, flags_g = read_speed_topic(path, '/dmf/speeds', 1)
    np.testing.assert_array_equal(t, rows[0])
    np.testing.assert_array_equal(omega, rows[1])
    np.testing.assert_array_equal(omega_g, rows[2])
    np.testing.assert_array_equal(flags, rows[3].astype(np.int64))
    np.testing.assert_array_equal(flags_g, rows[4].astype(np.int64))
    with BagReader(path) as bag:
        logs = [ns for _, _, _, ns, _ in bag.messages(['/dmf/speeds'])]
        assert logs == [T0 + i * 50_000_000 for i in range(len(raws))]
        assert bag.topic_info['/dmf/speeds'].count == len(raws)
        every = [ns for _, _, _, ns, _ in bag.messages()]
        assert (bag.start_ns, bag.end_ns) == (min(every), max(every))


@pytest.mark.parametrize('case', ['split', 'layout_data_offset', 'empty_topic'])
def test_track_and_bag_info_of_other_writers_bags(tmp_path, case):
    """The CLI on them: ``bag info`` lists what the writer stored (the topic with no messages
    and its count 0 too), ``track`` gives the same CSV as for our own bag of the samples."""
    raws, _ = source()
    ours = str(tmp_path / 'ours')
    with BagWriter(ours) as w:
        w.add_topic('/dmf/speeds', F64)
        for i, raw in enumerate(raws):
            w.write('/dmf/speeds', raw, T0 + i * 50_000_000)
    path = make_case(tmp_path, case, raws)
    info = cli('bag', 'info', path)
    assert info.returncode == 0, info.stderr
    assert f'Messages:          {len(raws)}\n' in info.stdout
    assert f'Topic: /dmf/speeds | Type: {F64} | Count: {len(raws)} |' in info.stdout
    if case == 'empty_topic':
        assert 'Topic: /nothing | Type: std_msgs/msg/String | Count: 0 |' in info.stdout
    if case == 'split':
        assert 'Files:             split_0.mcap\n                   split_1.mcap\n' in \
            info.stdout
    out = {}
    for name, bag in (('ours', ours), (case, path)):
        res = cli('track', bag, '--topic', '/dmf/speeds', '--out', str(tmp_path / f'{name}.csv'))
        assert res.returncode == 0, res.stderr
        out[name] = (tmp_path / f'{name}.csv').read_text()
    assert out[case] == out['ours'] and out['ours'].count('\n') > 10


def test_an_empty_or_mixed_layout_is_refused_naming_the_message(tmp_path):
    """A flat array (``layout.dim`` left empty, as many writers leave it) cannot be told apart
    into the five rows of /dmf/speeds: one line naming the message and the expected layout,
    whether all messages are flat or only one of them (which made np.concatenate raise)."""
    raws, _ = source(6)
    ts = typestore()
    flat = write_rosbags(str(tmp_path / 'flat'), [relayout(ts, r, 'empty') for r in raws])
    mixed = write_rosbags(str(tmp_path / 'mixed'),
                          raws[:3] + [relayout(ts, raws[3], 'empty')] + raws[4:])
    for bag, k in ((flat, 0), (mixed, 3)):
        with pytest.raises(BagError, match=rf'/dmf/speeds message {k} has an empty '
                                           r'layout\.dim \(a flat array of \d+ values\); '
                                           r'expected 5 rows x N samples'):
            read_speed_topic(bag, '/dmf/speeds')
        for args in (['--topic', '/dmf/speeds', '--out', str(tmp_path / 'x.csv')],
                     ['--out', str(tmp_path / 'x.csv')]):
            res = cli('track', bag, *args)
            assert res.returncode == 2
            assert len(res.stderr.strip().splitlines()) == 1
            assert f'message {k} has an empty layout.dim' in res.stderr, res.stderr


def test_a_layout_with_its_dimensions_swapped_is_named_with_the_bag_and_message(tmp_path):
    """Samples x rows (another writer's order of the two dimensions) throughout the bag:
    one line naming the bag, the first message and its layout, not a shape of the whole
    recording concatenated."""
    raws, _ = source(6)
    bag = write_rosbags(str(tmp_path / 'swapped'),
                        [relayout(typestore(), r, 'transposed') for r in raws])
    for args in (['--topic', '/dmf/speeds', '--out', str(tmp_path / 'x.csv')],
                 ['--out', str(tmp_path / 'x.csv')]):
        res = cli('track', bag, *args)
        assert res.returncode == 2
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert f'{bag}: /dmf/speeds message 0 has 100 rows (layout.dim sample x row); ' \
               f'expected 5 rows' in res.stderr, res.stderr


def test_a_layout_that_does_not_describe_its_data_is_named():
    ts = typestore()
    T = ts.types
    dim = T['std_msgs/msg/MultiArrayDimension']
    lay = T['std_msgs/msg/MultiArrayLayout'](
        dim=[dim(label='row', size=5, stride=500), dim(label='sample', size=100, stride=100)],
        data_offset=0)
    raw = bytes(ts.serialize_cdr(T[F64](layout=lay, data=np.zeros(499)), F64))
    with pytest.raises(BagError, match=r'layout 5 \(row\) x 100 \(sample\) does not match its '
                                       r'499 values'):
        decode_rows(raw)
    lay = T['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=9)
    raw = bytes(ts.serialize_cdr(T[F64](layout=lay, data=np.zeros(4)), F64))
    with pytest.raises(BagError, match='data_offset 9 is beyond its 4 values'):
        decode_f64_array(raw)


def _plain_mcap(path, stamps, distro_key=None):
    from mcap.writer import IndexType, Writer
    ts = typestore()
    with open(path, 'wb') as fh:
        kw = {} if distro_key is not None else dict(
            index_types=IndexType.NONE, use_chunking=False, use_statistics=False,
            use_summary_offsets=False, repeat_channels=False, repeat_schemas=False)
        w = Writer(fh, **kw)
        w.start(profile='ros2', library='libmcap 1.3.0')
        sid = w.register_schema(name='std_msgs/msg/String', encoding='ros2msg',
                                data=ts.generate_msgdef('std_msgs/msg/String')[0].encode())
        c = w.register_channel(topic='/s', message_encoding='cdr', schema_id=sid, metadata={})
        for k, ns in stamps:
            w.add_message(c, log_time=ns, publish_time=ns, data=bytes(ts.serialize_cdr(
                ts.types['std_msgs/msg/String'](data=str(k)), 'std_msgs/msg/String')))
        if distro_key is not None:
            w.add_metadata('rosbag2', {distro_key: 'iron'} if distro_key == 'ROS_DISTRO' else
                           {distro_key: 'version: 9\nros_distro: iron\n'})
        w.finish()
    return path


def test_split_files_without_metadata_play_in_log_time_order(tmp_path):
    """rosbag2 numbers split files NAME_0 ... NAME_11; without metadata.yaml they were read in
    name order (NAME_10 before NAME_2)."""
    d = tmp_path / 'parts'
    d.mkdir()
    for i in range(12):
        _plain_mcap(str(d / f'parts_{i}.mcap'),
                    [(3 * i + k, T0 + (3 * i + k) * 10 ** 6) for k in range(3)], 'x')
    with BagReader(str(d)) as bag:
        got = [int(bytes(raw)[8:].split(b'\x00')[0]) for _, _, raw, _, _ in bag.messages()]
        assert bag.files[:3] == ['parts_0.mcap', 'parts_1.mcap', 'parts_2.mcap']
    assert got == list(range(36))


@pytest.mark.parametrize('key', ['ROS_DISTRO', 'serialized_metadata'])
def test_ros_distro_of_a_bare_mcap_from_any_rosbag2_release(tmp_path, key):
    """Jazzy stores the distro in the serialized_metadata of the 'rosbag2' record, Humble and
    Iron under a ROS_DISTRO key: bag info names it either way."""
    path = _plain_mcap(str(tmp_path / 'b.mcap'), [(0, T0)], key)
    res = cli('bag', 'info', path)
    assert res.returncode == 0, res.stderr
    assert 'ROS Distro:        iron\n' in res.stdout


def test_an_unindexed_mcap_out_of_log_time_order_names_the_fix(tmp_path):
    """Valid MCAP (rosbag2's 'fastwrite' preset writes no chunks, hence no message index) whose
    messages are not in log-time order: not 'damaged'; the line says what it is, and the repair
    it names writes it sorted and indexed."""
    path = _plain_mcap(str(tmp_path / 'fast.mcap'), [(k, T0 + (9 - k) * 10 ** 6)
                                                     for k in range(10)])
    with BagReader(path) as bag:
        with pytest.raises(BagError) as err:
            list(bag.messages())
    text = str(err.value)
    assert 'damaged' not in text
    assert 'without message indexes' in text and 'not in log-time order' in text
    assert f'dmf-cpva bag repair {path}' in text
    res = cli('bag', 'repair', path, '--out', str(tmp_path / 'fixed'))
    assert res.returncode == 0, res.stderr
    with BagReader(str(tmp_path / 'fixed')) as bag:
        got = [int(bytes(raw)[8:].split(b'\x00')[0]) for _, _, raw, _, _ in bag.messages()]
    assert got == list(range(9, -1, -1))


# -- 3. independent live subscribers with other QoS --------------------------------------------
def qos_listen(env, tmp, subs, timeout=240.0, hold=False):
    out = str(tmp / f'qos_{len(os.listdir(tmp))}.json')
    with open(out + '.stderr', 'w') as err:
        proc = subprocess.Popen(
            [sys.executable, os.path.join(HERE, 'audit8_bags_qos_listener.py'),
             json.dumps({'subs': subs, 'timeout': timeout, 'hold': hold}), out], env=env,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True)
    # READY within a deadline: a listener stuck before it (rclpy's start-up) fails the test
    # with its stderr instead of hanging the suite on the read
    procs.wait_ready(proc, 'the QoS listener', out + '.stderr')
    return proc, out


def test_subscribers_with_other_qos_on_the_simulator(ros_env, tmp_path):
    """/dmf/speeds is offered reliable, volatile (keep last 1000), /clock best effort: a best
    effort depth-1 and a keep-all subscriber receive the batches, a best effort one /clock;
    a transient_local one on /dmf/speeds and a reliable one on /clock cannot match, and the
    simulator names the topic and the policy of each."""
    subs = {
        'speeds_best_effort_depth1': {'topic': '/dmf/speeds', 'type': F64, 'expect': 10,
                                      'reliability': 'best_effort', 'depth': 1},
        'speeds_keep_all': {'topic': '/dmf/speeds', 'type': F64, 'expect': 10,
                            'history': 'keep_all'},
        'speeds_transient_local': {'topic': '/dmf/speeds', 'type': F64, 'expect': 0,
                                   'durability': 'transient_local'},
        'clock_best_effort': {'topic': '/clock', 'type': 'rosgraph_msgs/msg/Clock',
                              'expect': 10, 'reliability': 'best_effort', 'depth': 1},
        'clock_reliable': {'topic': '/clock', 'type': 'rosgraph_msgs/msg/Clock', 'expect': 0},
    }
    listener, out = qos_listen(ros_env, tmp_path, subs)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'rate:=1.0',
        '-p', 'wait_for:=2', '-p', f'config:={config_path("driving_bifilar.yaml")}'], ros_env)
    try:
        listener.wait(timeout=300)
        sim.wait_line("topic '/clock', requesting incompatible QoS", timeout=120)
        sim.wait_line("topic '/dmf/speeds', requesting incompatible QoS", timeout=120)
    finally:
        sim.signal(signal.SIGINT)
        code, log = sim.finish()
    heard = json.load(open(out))
    for label in ('speeds_best_effort_depth1', 'speeds_keep_all', 'clock_best_effort'):
        assert heard[label]['count'] >= 10 and not heard[label]['incompatible'], (label, heard)
    assert heard['speeds_transient_local'] == {'count': 0, 'incompatible': ['DURABILITY']}
    assert heard['clock_reliable'] == {'count': 0, 'incompatible': ['RELIABILITY']}
    assert code == 0, log
    lines = [ln for ln in log.splitlines() if 'requesting incompatible QoS' in ln]
    assert any("'/dmf/speeds'" in ln and 'DURABILITY' in ln for ln in lines), log
    assert any("'/clock'" in ln and 'RELIABILITY' in ln for ln in lines), log


def qos_bag(path, n=12):
    """/chatter recorded from a reliable, volatile publisher, /latched from a reliable,
    transient_local one (the profiles as a recorder stores them)."""
    ts = typestore()

    def offer(durability):
        return [{'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
                 'durability': durability, 'deadline': INF, 'lifespan': INF,
                 'liveliness': 'automatic', 'liveliness_lease_duration': INF,
                 'avoid_ros_namespace_conventions': False}]
    with BagWriter(path) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String', qos_profiles=offer('volatile'))
        w.add_topic('/latched', 'std_msgs/msg/String', qos_profiles=offer('transient_local'))
        for k in range(n):
            w.write('/chatter', bytes(ts.serialize_cdr(ts.types['std_msgs/msg/String'](
                data=f'c{k}'), 'std_msgs/msg/String')), T0 + k * 10_000_000)
            if k < 3:
                w.write('/latched', bytes(ts.serialize_cdr(ts.types['std_msgs/msg/String'](
                    data=f'l{k}'), 'std_msgs/msg/String')), T0 + k * 10_000_000 + 1)
    return path


def play(env, bag, *params):
    args = pipeline.executable('bag_player') + ['--ros-args', '-p', f'bag:={bag}']
    for p in params:
        args += ['-p', p]
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)


def test_subscribers_with_other_qos_on_the_player(ros_env, tmp_path):
    """The player offers what was recorded: a best effort depth-1 and a keep-all subscriber
    receive /chatter (the keep-all one every message), a volatile best effort one and a
    transient_local depth-1 one receive /latched; a transient_local subscriber of /chatter
    (recorded volatile) cannot match and is told so by DDS."""
    bag = qos_bag(str(tmp_path / 'qos'))
    S = 'std_msgs/msg/String'
    subs = {
        'chatter_best_effort_depth1': {'topic': '/chatter', 'type': S, 'expect': 1,
                                       'reliability': 'best_effort', 'depth': 1},
        'chatter_keep_all': {'topic': '/chatter', 'type': S, 'expect': 12,
                             'history': 'keep_all'},
        'chatter_transient_local': {'topic': '/chatter', 'type': S, 'expect': 0,
                                    'durability': 'transient_local'},
        'latched_best_effort': {'topic': '/latched', 'type': S, 'expect': 1,
                                'reliability': 'best_effort', 'depth': 1},
        'latched_transient_local_depth1': {'topic': '/latched', 'type': S, 'expect': 1,
                                           'durability': 'transient_local', 'depth': 1},
    }
    listener, out = qos_listen(ros_env, tmp_path, subs)
    res = play(ros_env, bag, 'wait_for:=2', 'rate:=1.0')
    listener.wait(timeout=300)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log
    assert 'Traceback' not in log
    heard = json.load(open(out))
    assert heard['chatter_keep_all'] == {'count': 12, 'incompatible': []}
    for label in ('chatter_best_effort_depth1', 'latched_best_effort',
                  'latched_transient_local_depth1'):
        assert heard[label]['count'] >= 1 and not heard[label]['incompatible'], (label, heard)
    assert heard['chatter_transient_local'] == {'count': 0, 'incompatible': ['DURABILITY']}


def test_the_player_names_an_incompatible_subscriber(ros_env, tmp_path):
    """Only a transient_local subscriber on /chatter (recorded volatile): the player says which
    topic, which policy and what it offers, and waiting for it ends with one line saying why
    it never matched (it said only 'fewer matched on /chatter')."""
    bag = qos_bag(str(tmp_path / 'qos'))
    S = 'std_msgs/msg/String'
    subs = {'chatter_transient_local': {'topic': '/chatter', 'type': S, 'expect': 0,
                                        'durability': 'transient_local'}}
    listener, out = qos_listen(ros_env, tmp_path, subs, timeout=120.0, hold=True)
    try:
        res = play(ros_env, bag, 'wait_for:=1', 'wait_timeout:=20.0', 'topics:=[/chatter]')
    finally:
        listener.stdin.close()
        listener.wait(timeout=120)
    assert json.load(open(out))['chatter_transient_local'] == {'count': 0,
                                                               'incompatible': ['DURABILITY']}
    log = res.stdout + res.stderr
    assert res.returncode == 2, log
    assert 'Traceback' not in log
    assert ('/chatter: a subscription requests QoS incompatible with the offer (reliable, '
            'volatile, as recorded), policy DURABILITY') in log
    err = [ln for ln in res.stderr.splitlines() if 'error:' in ln]
    assert len(err) == 1, res.stderr
    assert ('fewer matched on /chatter (0 of 1); /chatter offers reliable, volatile and a '
            'subscription requested an incompatible DURABILITY') in err[0]


# -- repair of other writers' bags ---------------------------------------------------------------
def test_repair_of_a_split_bag_keeps_each_files_channels_apart(tmp_path):
    """Split parts number their channels each on their own (rosbag2 re-creates the topics of
    every new file): /a is channel 1 of the first file and channel 2 of the second.  The
    repair took one file's numbering for both and put /b's messages under /a."""
    from mcap.writer import Writer
    ts = typestore()
    d = tmp_path / 'split'
    d.mkdir()
    text = ts.generate_msgdef('std_msgs/msg/String')[0].encode()
    for i, order in enumerate((('/a', '/b'), ('/b', '/a'))):
        with open(d / f'split_{i}.mcap', 'wb') as fh:
            w = Writer(fh)
            w.start(profile='ros2', library='libmcap 1.3.0')
            sid = w.register_schema('std_msgs/msg/String', 'ros2msg', text)
            ch = {t: w.register_channel(t, 'cdr', sid, {}) for t in order}
            for k in range(4):
                for t in ('/a', '/b'):
                    ns = T0 + (i * 4 + k) * 10 ** 6 + (t == '/b')
                    w.add_message(ch[t], log_time=ns, publish_time=ns, data=bytes(
                        ts.serialize_cdr(ts.types['std_msgs/msg/String'](data=f'{t}{i}{k}'),
                                         'std_msgs/msg/String')))
            w.finish()
    res = cli('bag', 'repair', str(d), '--out', str(tmp_path / 'fixed'))
    assert res.returncode == 0, res.stderr
    with BagReader(str(tmp_path / 'fixed')) as bag:
        got = {}
        for topic, _, raw, _, _ in bag.messages():
            got.setdefault(topic, []).append(ts.deserialize_cdr(raw, 'std_msgs/msg/String').data)
    assert got == {t: [f'{t}{i}{k}' for i in range(2) for k in range(4)] for t in ('/a', '/b')}


def _salvaged(path):
    """(topic, log time, publish time, data) of a repaired bag's file, in the file's order."""
    from mcap.reader import make_reader
    f = os.path.join(path, os.path.basename(path) + '_0.mcap')
    with open(f, 'rb') as fh:
        return [(c.topic, m.log_time, m.publish_time, bytes(m.data))
                for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]


def test_repair_streams_in_log_time_order_across_overlapping_chunks_and_files(tmp_path):
    """The streaming repair (bag/repair.py, two passes) keeps what the one that held every
    message in memory wrote: the log-time order, ties in reading order (the files in their
    order), each file's own channel numbering.  Here a split bag whose first part has small
    chunks overlapping in time and messages out of order, whose second part is unchunked
    (rosbag2's fastwrite) with its channels numbered the other way, both spanning the same
    time with equal log times between them and a truncated tail."""
    from mcap.writer import Writer
    rng = np.random.default_rng(7)
    d = tmp_path / 'split'
    d.mkdir()
    text = b'string data\n'
    written = []                          # (file, topic, log time, data) in reading order
    for i, (order, chunked) in enumerate(((('/a', '/b'), True), (('/b', '/a'), False))):
        f = d / f'split_{i}.mcap'
        with open(f, 'wb') as fh:
            w = Writer(fh, chunk_size=2048, use_chunking=chunked)
            w.start(profile='ros2', library='test')
            sid = w.register_schema('std_msgs/msg/String', 'ros2msg', text)
            ch = {t: w.register_channel(t, 'cdr', sid, {}) for t in order}
            for k in range(600):
                topic = ('/a', '/b')[int(rng.integers(2))]
                ns = T0 + int(rng.integers(0, 200)) * 10 ** 6     # many equal log times
                data = f'{i}:{k}:{topic}'.encode().ljust(int(rng.integers(8, 200)), b'.')
                w.add_message(ch[topic], log_time=ns, publish_time=ns + k, data=data)
                written.append((i, topic, ns, ns + k, data))
            w.finish()
        if i == 1:
            with open(f, 'r+b') as fh:     # the unchunked part cut inside a message
                fh.truncate(os.path.getsize(f) - 6000)
    from dmf_cpva_ros.bag.repair import salvage
    rep = salvage(str(d), str(tmp_path / 'fixed'))
    assert rep.truncated and rep.chunks > 20
    got = _salvaged(str(tmp_path / 'fixed'))
    kept = [m for m in written if m[0] == 0] + [m for m in written if m[0] == 1][:len(got) - 600]
    assert 500 < len(got) - 600 < 600
    expect = sorted(kept, key=lambda m: m[2])            # stable: ties in reading order
    assert got == [m[1:] for m in expect]
    assert all(m[4].startswith(f'{m[0]}:'.encode()) and m[4].split(b':')[2].startswith(
        m[1].encode()) for m in expect)             # each under its own file's channel


def test_repair_memory_is_bounded_by_a_chunk_not_by_the_bag(tmp_path):
    """bag repair held every salvaged message in memory until it wrote them (a 250 MB
    recording: +243 MiB).  Now it streams: the growth of the peak RSS during the repair
    (getrusage in a child) stays far below the data salvaged (measured: old +41 MiB, new +4
    MiB for these 35 MiB)."""
    from dmf_cpva_ros.bag.cdr import encode_f64_array
    rng = np.random.default_rng(3)
    src = str(tmp_path / 'big')
    with BagWriter(src) as bag:
        bag.add_topic('/dmf/speeds', F64)
        for k in range(10000):              # 40 MB of incompressible samples
            bag.write('/dmf/speeds', encode_f64_array(rng.standard_normal(500),
                                                      (('rows', 5, 500),)), T0 + k * 10 ** 6)
    os.remove(os.path.join(src, 'metadata.yaml'))
    f = os.path.join(src, 'big_0.mcap')
    with open(f, 'r+b') as fh:
        fh.truncate(int(os.path.getsize(f) * 0.95))
    data = 0.95 * 10000 * 4000 / 2 ** 20          # MiB of message data salvaged, about
    # in a process forked by the child: the maxrss of a process started by exec carries the
    # peak of the process it replaced (here the test runner, forked), a fork's starts afresh
    child = (
        'import os, resource, sys\n'
        'from dmf_cpva_ros.bag.repair import salvage\n'
        'pid = os.fork()\n'
        'if pid == 0:\n'
        '    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n'
        '    rep = salvage(sys.argv[1], sys.argv[2])\n'
        '    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n'
        '    print(rep.messages, (peak - base) / 1024, flush=True)\n'
        '    os._exit(0)\n'
        'sys.exit(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))\n')
    res = subprocess.run([sys.executable, '-c', child, src, str(tmp_path / 'fixed')],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    n, grown = res.stdout.split()
    assert 9000 < int(n) < 9600
    assert float(grown) < 0.2 * data, (grown, data)
    with BagReader(str(tmp_path / 'fixed')) as bag:
        stamps = [ns for _, _, _, ns, _ in bag.messages()]
    assert stamps == [T0 + k * 10 ** 6 for k in range(int(n))]


def test_repair_of_a_sqlite3_bag_says_what_it_takes(tmp_path):
    raws, _ = source(3)
    path = write_rosbags(str(tmp_path / 'db'), raws, storage='sqlite3')
    res = cli('bag', 'repair', path)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1
    assert 'db.db3: bag repair rebuilds MCAP files only, not sqlite3' in res.stderr, res.stderr


# -- other writers' bags played to an independent subscriber --------------------------------------
@pytest.mark.parametrize('case', ['split_message_zstd', 'mcap_ros2_out_of_order'])
def test_the_player_plays_other_writers_bags(ros_env, tmp_path, case):
    """A bag split in two message-compressed files with a topic of an uninstalled type and a
    topic without messages; mcap_ros2's bare file (no QoS metadata: the default offer) with
    its messages out of log-time order.  The subscriber gets the stored bytes of every
    /dmf/speeds message in log-time order."""
    from test_bags import listen, sha
    raws, _ = source(30)
    if case == 'split_message_zstd':
        path = write_rosbags(str(tmp_path / case), raws, compress='MESSAGE', split=11,
                             extra=True, empty=True)
        with BagReader(path) as bag:
            assert bag.compression == 'zstd (message)' and len(bag.files) == 2
            stored = [bytes(r) for _, _, r, _, _ in bag.messages(['/dmf/speeds'])]
        assert stored == raws
    else:
        path = make_case(tmp_path, case, raws)
        with BagReader(path) as bag:                  # mcap_ros2 serialized them itself
            stored = [bytes(r) for _, _, r, _, _ in bag.messages(['/dmf/speeds'])]
        assert [decode_rows(r)[0].tolist() for r in stored] == \
            [decode_rows(r)[0].tolist() for r in raws]
    spec = {'/dmf/speeds': {'type': F64, 'expect': len(raws)}}
    if case == 'split_message_zstd':
        spec['/nothing'] = {'type': 'std_msgs/msg/String', 'expect': 0}
    listener, out = listen(ros_env, tmp_path, spec)
    res = play(ros_env, path, 'rate:=0.0', 'wait_for:=1')
    listener.wait(timeout=300)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log
    assert 'Traceback' not in log
    assert json.load(open(out))['/dmf/speeds'] == [sha(r) for r in stored]
    if case == 'split_message_zstd':
        assert len([ln for ln in log.splitlines() if 'Ignoring topic /foo:' in ln]) == 1, log
        assert '/nothing (std_msgs/msg/String, 0 messages)' in log
    else:
        assert '/dmf/speeds (std_msgs/msg/Float64MultiArray, 30 messages): offered reliable, ' \
               'volatile' in log


def test_the_live_path_takes_other_writers_layouts_too():
    """order_tracker parses its subscription's bytes with topics.rows_from_cdr: an independent
    publisher's batch with a data_offset or padded rows gives the same rows (data_offset was
    'layout does not match the data')."""
    from dmf_cpva_ros.topics import rows_from_cdr
    raws, _ = source(2)
    ts = typestore()
    for raw in raws:
        want = decode_rows(raw)[0]
        np.testing.assert_array_equal(rows_from_cdr(relayout(ts, raw, 'offset')), want)
        np.testing.assert_array_equal(rows_from_cdr(relayout(ts, raw, 'nolabels')), want)


def test_replay_of_another_writers_bag_gives_the_same_table(tmp_path):
    """``dmf-cpva replay`` (bag_player -> order_tracker) of the shipped run-up written again by
    rosbags' Writer, split in two files and laid out with a data_offset: the tracker's table is
    the one of the shipped bag (the tracker took no batch of it before data_offset was read)."""
    with BagReader(os.path.join(BAGS, 'runup_dmf')) as b:
        raws = [bytes(raw) for _, _, raw, _, _ in b.messages(['/dmf/speeds'])]
    ts = typestore()
    path = write_rosbags(str(tmp_path / 'other'), [relayout(ts, r, 'offset') for r in raws],
                         split=len(raws) // 2)
    tables = {}
    for name, bag in (('shipped', os.path.join(BAGS, 'runup_dmf')), ('other', path)):
        res = cli('replay', bag, '--damper', 'dmf')
        assert res.returncode == 0, res.stderr
        tables[name] = res.stdout[res.stdout.index('Table 9 analog'):]
    assert tables['other'] == tables['shipped']
    assert tables['shipped'].count('\n') > 8


def test_replay_of_a_bag_recorded_in_a_namespace(tmp_path):
    """A recorder in /car1 writes /car1/dmf/speeds: ``dmf-cpva replay`` refused it ('no topic
    /dmf/speeds'); now the player publishes it remapped onto /dmf/speeds, and the table is
    the one of the same batches under /dmf/speeds.  Two cars in one bag: one line naming
    them."""
    with BagReader(os.path.join(BAGS, 'runup_dmf')) as b:
        msgs = [(bytes(raw), ns) for _, _, raw, ns, _ in b.messages(['/dmf/speeds'])]
    path = str(tmp_path / 'car1_bag')
    with BagWriter(path, custom_data={'damper': 'dmf', 'profile': 'runup'}) as bag:
        bag.add_topic('/car1/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
        for raw, ns in msgs:
            bag.write('/car1/dmf/speeds', raw, ns)
    tables = {}
    for name, src in (('shipped', os.path.join(BAGS, 'runup_dmf')), ('car1', path)):
        res = cli('replay', src)
        assert res.returncode == 0, res.stderr
        tables[name] = res.stdout[res.stdout.index('Table 9 analog'):]
        if name == 'car1':
            assert '(/car1/dmf/speeds as /dmf/speeds)' in res.stdout, res.stdout
    assert tables['car1'] == tables['shipped'] and tables['shipped'].count('\n') > 8
    # track (both shafts of the speeds topic, no --topic) takes it as well
    for src, out in ((os.path.join(BAGS, 'runup_dmf'), 'shipped.csv'), (path, 'car1.csv')):
        res = cli('track', src, '--out', str(tmp_path / out))
        assert res.returncode == 0, res.stderr
    assert (tmp_path / 'car1.csv').read_text() == (tmp_path / 'shipped.csv').read_text()
    two = str(tmp_path / 'two_cars')
    with BagWriter(two) as bag:
        for car in ('car1', 'car2'):
            bag.add_topic(f'/{car}/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
            bag.write(f'/{car}/dmf/speeds', msgs[0][0], msgs[0][1])
    for args in (['replay', two], ['track', two, '--out', str(tmp_path / 'two.csv')]):
        res = cli(*args)
        assert res.returncode == 2 and '2 namespaced /dmf/speeds topics' in res.stderr, \
            res.stderr
        assert '--topic NAME' in res.stderr and 'replay' in res.stderr, res.stderr
    # and replay takes the car it is told, as track does (--topic; it had no such option)
    two = str(tmp_path / 'two_cars_whole')
    with BagWriter(two) as bag:
        for car in ('car1', 'car2'):
            bag.add_topic(f'/{car}/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
        for raw, ns in msgs:
            for k, car in enumerate(('car1', 'car2')):
                bag.write(f'/{car}/dmf/speeds', raw, ns + k)
    res = cli('replay', two, '--topic', '/car2/dmf/speeds', '--damper', 'dmf')
    assert res.returncode == 0, res.stderr
    assert '(/car2/dmf/speeds as /dmf/speeds)' in res.stdout, res.stdout
    assert res.stdout[res.stdout.index('Table 9 analog'):] == tables['shipped']

"""Bags as users have them (issue 9), written by independent writers, listed and played.

rosbag2 itself cannot run here, so the bags are built the way rosbag2 writes them with tools
that are not the project's: ``rosbags.rosbag2.Writer`` (metadata versions 8 and 9, storage
mcap or sqlite3, file compression), older metadata versions 4 to 7 derived from its output by
removing the keys those versions did not have (and the old ``pkg/Type`` names of Foxy), and
the python ``mcap`` writer for a bare ``.mcap`` following rosbag2's MCAP conventions.  The
types include one that is not installed here (``my_pkg/msg/Foo``, its schema in the bag) and
service-event topics of an installed and an uninstalled service.

Playback goes to an independent subscriber (test/bag_listener.py, plain rclpy in its own
process), which must receive every installed topic message for message (same bytes, same
order); uninstalled types are skipped with one warning line each; exit status 0, no traceback.
"""
import glob
import hashlib
import json
import os
import re
import shutil
import sqlite3
import subprocess
import sys

from full_disk import write_until_full
import numpy as np
import pytest
import yaml

from dmf_cpva_ros import pipeline
from dmf_cpva_ros.bag.qos import adapt_offer_to_recorded_offers, adapt_request_to_offers
from dmf_cpva_ros.bag.reader import BagReader
from dmf_cpva_ros.bag.repair import salvage
from dmf_cpva_ros.errors import BagError

from procs import wait_ready

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
T0 = 1_700_000_000_000_000_000
INF = (9223372036, 854775807)


# -- independent bag writers --------------------------------------------------------------------
CUSTOM = {
    'my_pkg/msg/Foo': 'int32 a\nstring label\nfloat64[] values\n',
    'std_srvs/srv/SetBool_Request': 'bool data\n',
    'std_srvs/srv/SetBool_Response': 'bool success\nstring message\n',
    'std_srvs/srv/SetBool_Event': 'service_msgs/msg/ServiceEventInfo info\n'
    'std_srvs/srv/SetBool_Request[<=1] request\nstd_srvs/srv/SetBool_Response[<=1] response\n',
    'my_pkg/srv/Bar_Request': 'string question\n',
    'my_pkg/srv/Bar_Response': 'string answer\n',
    'my_pkg/srv/Bar_Event': 'service_msgs/msg/ServiceEventInfo info\n'
    'my_pkg/srv/Bar_Request[<=1] request\nmy_pkg/srv/Bar_Response[<=1] response\n',
}


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in CUSTOM.items():
        types.update(get_types_from_msg(text, name))
    ts.register(_srv_names(types))
    return ts


def msgdef(ts, typ):
    """(schema text, RIHS01 hash) as rosbag2 stores them; rosbags generates message types,
    the service-event texts are assembled here (root, then each part after the separator)."""
    if '/srv/' not in typ:
        return ts.generate_msgdef(typ)[0], ts.hash_rihs01(typ)
    text = CUSTOM[typ]
    for part in ('_Request', '_Response'):
        dep = typ[:-len('_Event')] + part
        text += '\n' + '=' * 80 + '\nMSG: ' + dep + '\n' + CUSTOM[dep]
    return text, 'RIHS01_' + hashlib.sha256(text.encode()).hexdigest()


def _srv_names(obj):
    """rosbags files service parts under pkg/srv/msg/T; rosbag2 names them pkg/srv/T."""
    if isinstance(obj, str):
        return obj.replace('/srv/msg/', '/srv/')
    if isinstance(obj, dict):
        return {_srv_names(k): _srv_names(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_srv_names(v) for v in obj)
    return obj


def qos(reliability='reliable', durability='volatile'):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    inf = QosTime(*INF)
    return Qos(QosHistory.UNKNOWN, 0, QosReliability[reliability.upper()],
               QosDurability[durability.upper()], inf, inf, QosLiveliness.AUTOMATIC, inf, False)


def contents(ts):
    """topic -> (type, qos, [CDR bytes]) and the log times of a bag's messages."""
    T = ts.types
    stamp = T['builtin_interfaces/msg/Time']

    def info(k):
        return T['service_msgs/msg/ServiceEventInfo'](
            event_type=k % 4, stamp=stamp(sec=1_700_000_000, nanosec=k),
            client_gid=np.arange(16, dtype=np.uint8), sequence_number=k // 4)

    msgs = {
        '/chatter': ('std_msgs/msg/String', qos(),
                     [T['std_msgs/msg/String'](data=f'hello {k}') for k in range(12)]),
        '/latched': ('std_msgs/msg/String', qos(durability='transient_local'),
                     [T['std_msgs/msg/String'](data=f'map {k}') for k in range(3)]),
        '/foo': ('my_pkg/msg/Foo', qos(),
                 [T['my_pkg/msg/Foo'](a=k, label='x' * k, values=np.arange(k, dtype=float))
                  for k in range(5)]),
        '/set_flag/_service_event': (
            'std_srvs/srv/SetBool_Event', qos(),
            [T['std_srvs/srv/SetBool_Event'](
                info=info(k), request=[T['std_srvs/srv/SetBool_Request'](data=bool(k % 2))],
                response=[]) for k in range(4)]),
        '/bar/_service_event': (
            'my_pkg/srv/Bar_Event', qos(),
            [T['my_pkg/srv/Bar_Event'](
                info=info(k), request=[T['my_pkg/srv/Bar_Request'](question='why')],
                response=[]) for k in range(2)]),
    }
    out = {}
    for topic, (typ, q, items) in msgs.items():
        out[topic] = (typ, q, [bytes(ts.serialize_cdr(m, typ)) for m in items])
    return out


def schedule(data):
    """(log ns, topic, raw) of every message, interleaved, 10 ms apart."""
    rows = [(k, i, topic, raw) for i, (topic, (_, _, raws)) in enumerate(data.items())
            for k, raw in enumerate(raws)]
    rows = [(topic, raw) for _, _, topic, raw in sorted(rows)]          # round robin
    return [(T0 + k * 10_000_000, topic, raw) for k, (topic, raw) in enumerate(rows)]


def write_rosbags(path, version, storage='mcap', compress=False):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    ts = typestore()
    data = contents(ts)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    w = Writer(path, version=max(version, 8), storage_plugin=plugin)
    if compress:
        w.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with w:
        conns = {t: w.add_connection(t, typ, msgdef=msgdef(ts, typ)[0],
                                     rihs01=msgdef(ts, typ)[1], offered_qos_profiles=[q])
                 for t, (typ, q, _) in data.items()}
        for ns, topic, raw in schedule(data):
            w.write(conns[topic], ns, raw)
    if version < 8:
        downgrade(path, version)
    return data


def downgrade(path, version):
    """A version-8 bag (QoS as a string with integer enums) as rosbag2 of an older release
    wrote it: without the keys that version did not have."""
    meta = os.path.join(path, 'metadata.yaml')
    with open(meta) as fh:
        doc = yaml.safe_load(fh)
    info = doc['rosbag2_bagfile_information']
    info['version'] = version
    info.pop('ros_distro', None)                          # v8
    if version < 7:
        for t in info['topics_with_message_count']:
            t['topic_metadata'].pop('type_description_hash', None)
    if version < 6:
        info.pop('custom_data', None)
    if version < 5:
        info.pop('files', None)
        for t in info['topics_with_message_count']:        # Foxy: pkg/Type
            t['topic_metadata']['type'] = t['topic_metadata']['type'].replace('/msg/', '/')
        for db in info['relative_file_paths']:
            con = sqlite3.connect(os.path.join(path, db))
            con.execute("UPDATE topics SET type = replace(type, '/msg/', '/')")
            con.commit()
            con.close()
    with open(meta, 'w') as fh:
        yaml.safe_dump(doc, fh, sort_keys=False)


def write_bare_mcap(path, indexed=True):
    """A bare .mcap as rosbag2 (Jazzy) writes it: profile ros2, ros2msg schemas, cdr channels
    with offered_qos_profiles (v9 YAML) and topic_type_hash, a rosbag2 metadata record."""
    from mcap.writer import CompressionType, IndexType, Writer
    ts = typestore()
    data = contents(ts)
    with open(path, 'wb') as fh:
        kw = {} if indexed else dict(index_types=IndexType.NONE, use_chunking=False,
                                     use_statistics=False, use_summary_offsets=False,
                                     repeat_channels=False, repeat_schemas=False)
        w = Writer(fh, compression=CompressionType.ZSTD, **kw)
        w.start(profile='ros2', library='libmcap 1.3.0')
        schemas, chans = {}, {}
        for topic, (typ, q, _) in data.items():
            if typ not in schemas:
                text = msgdef(ts, typ)[0]
                schemas[typ] = w.register_schema(name=typ, encoding='ros2msg',
                                                 data=text.encode())
            profile = [{'history': 'unknown', 'depth': 0,
                        'reliability': q.reliability.name.lower(),
                        'durability': q.durability.name.lower(),
                        'deadline': dict(zip(('sec', 'nsec'), INF)),
                        'lifespan': dict(zip(('sec', 'nsec'), INF)),
                        'liveliness': 'automatic',
                        'liveliness_lease_duration': dict(zip(('sec', 'nsec'), INF)),
                        'avoid_ros_namespace_conventions': False}]
            chans[topic] = w.register_channel(
                topic=topic, message_encoding='cdr', schema_id=schemas[typ],
                metadata={'offered_qos_profiles': yaml.safe_dump(profile, sort_keys=False),
                          'topic_type_hash': msgdef(ts, typ)[1]})
        for ns, topic, raw in schedule(data):
            w.add_message(chans[topic], log_time=ns, data=raw, publish_time=ns, sequence=0)
        w.add_metadata('rosbag2', {'serialized_metadata': 'version: 9\nros_distro: jazzy\n'})
        w.finish()
    return data


VARIANTS = ['v4_sqlite3', 'v5_sqlite3', 'v6_mcap', 'v7_mcap', 'v8_mcap', 'v9_mcap',
            'v9_sqlite3', 'v9_mcap_file_zstd', 'bare_mcap', 'bare_mcap_unindexed',
            'dir_without_metadata']


def make_variant(tmp, name):
    if name == 'bare_mcap':
        path = str(tmp / 'bag.mcap')
        return path, write_bare_mcap(path)
    if name == 'bare_mcap_unindexed':
        path = str(tmp / 'bag.mcap')
        return path, write_bare_mcap(path, indexed=False)
    if name == 'dir_without_metadata':
        path = str(tmp / 'nometa')
        data = write_rosbags(path, 9)
        os.remove(os.path.join(path, 'metadata.yaml'))
        return path, data
    version, storage = int(name[1]), name.split('_')[1]
    path = str(tmp / name)
    return path, write_rosbags(path, version, storage, compress=name.endswith('zstd'))


INSTALLED = ('/chatter', '/latched', '/set_flag/_service_event')
MISSING = ('/foo', '/bar/_service_event')


# -- listing ------------------------------------------------------------------------------------
@pytest.mark.parametrize('variant', VARIANTS)
def test_bag_info_lists_every_variant(tmp_path, variant):
    path, data = make_variant(tmp_path, variant)
    res = subprocess.run(pipeline.executable('dmf-cpva') + ['bag', 'info', path],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert 'Traceback' not in res.stderr + res.stdout
    out = res.stdout
    n = sum(len(raws) for _, _, raws in data.values())
    assert f'Messages:          {n}\n' in out
    assert f'Duration:          0.{(n - 1) * 10_000_000:09d}s' in out
    assert '(1700000000.000000000)' in out                        # Start
    for topic in ('/chatter', '/latched', '/foo'):
        typ, _, raws = data[topic]
        assert f'Topic: {topic} | Type: {typ} | Count: {len(raws)} | Serialization ' \
               f'Format: cdr' in out
    assert 'Service:           2\n' in out
    assert 'Service: /set_flag | Type: std_srvs/srv/SetBool | Event Count: 4' in out
    assert 'Service: /bar | Type: my_pkg/srv/Bar | Event Count: 2' in out
    storage = 'sqlite3' if 'sqlite3' in variant else 'mcap'
    assert f'Storage id:        {storage}\n' in out


def test_reader_streams_in_log_time_order_and_normalises_old_type_names(tmp_path):
    path, data = make_variant(tmp_path, 'v4_sqlite3')
    with BagReader(path) as bag:
        assert bag.topics['/chatter'] == 'std_msgs/msg/String'       # stored as std_msgs/String
        got = list(bag.messages())
        assert [m[3] for m in got] == sorted(m[3] for m in got)
        assert [(t, raw) for t, _, raw, _, _ in got] == \
            [(t, raw) for _, t, raw in schedule(data)]
        assert bag.topic_info['/latched'].qos[0]['durability'] == 'transient_local'


@pytest.mark.parametrize('damage, match', [
    ('storage', "storage 'rosbag_v2' is not supported"),
    ('not_a_bag', 'no metadata.yaml and no .mcap / .db3 file'),
])
def test_unsupported_bags_get_one_line(tmp_path, damage, match):
    path, _ = make_variant(tmp_path, 'v9_mcap')
    meta = os.path.join(path, 'metadata.yaml')
    with open(meta) as fh:
        doc = yaml.safe_load(fh)
    info = doc['rosbag2_bagfile_information']
    if damage == 'storage':
        info['storage_identifier'] = 'rosbag_v2'
    else:
        shutil.rmtree(path)
        os.makedirs(path)
        open(os.path.join(path, 'notes.txt'), 'w').close()
    if damage != 'not_a_bag':
        with open(meta, 'w') as fh:
            yaml.safe_dump(doc, fh)
    with pytest.raises(BagError, match=match):
        BagReader(path)
    res = subprocess.run(pipeline.executable('dmf-cpva') + ['bag', 'info', path],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    assert len(res.stderr.strip().splitlines()) == 1 and match.split()[0] in res.stderr


def write_mixed_mcap(path):
    """An MCAP file of another tool: a ROS topic (cdr, ros2msg) beside a json one with a
    jsonschema schema and a schemaless json one (schema id 0); 5 messages each.  Returns the
    ROS topic's payloads."""
    from mcap.writer import Writer
    ts = typestore()
    typ = 'std_msgs/msg/String'
    raws = [ts.serialize_cdr(ts.types[typ](data=f'm{k}'), typ) for k in range(5)]
    with open(path, 'wb') as fh:
        w = Writer(fh)
        w.start(profile='ros2', library='test')
        ros = w.register_channel('/chatter', 'cdr', w.register_schema(typ, 'ros2msg',
                                                                      msgdef(ts, typ)[0].encode()))
        js = w.register_channel('/notes', 'json', w.register_schema(
            'Note', 'jsonschema', b'{"type": "object"}'))
        bare = w.register_channel('/raw', 'json', 0)
        for k, raw in enumerate(raws):
            t = 1_000_000_000 * (k + 1)
            w.add_message(ros, log_time=t, data=bytes(raw), publish_time=t)
            w.add_message(js, log_time=t, data=b'{"a": %d}' % k, publish_time=t)
            w.add_message(bare, log_time=t, data=b'{"b": %d}' % k, publish_time=t)
        w.finish()
    return [bytes(r) for r in raws]


def test_topics_in_another_serialization_are_set_aside_not_the_bag(tmp_path):
    """A json topic beside the ROS ones (an MCAP file of another tool, or such a file
    repaired into a bag with metadata.yaml): the ROS topic reads, `bag info` lists all three
    with their formats, asking for a json one names why it cannot be read."""
    mixed = str(tmp_path / 'mixed.mcap')
    raws = write_mixed_mcap(mixed)
    res = subprocess.run(pipeline.executable('dmf-cpva') + ['bag', 'repair', mixed, '--out',
                                                            str(tmp_path / 'rep')],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    for path in (mixed, str(tmp_path / 'rep')):
        with BagReader(path) as bag:
            assert [m[2] for m in bag.messages(['/chatter'])] == raws
            assert sorted(bag.unreadable) == ['/notes', '/raw']
            assert [m[0] for m in bag.messages()] == ['/chatter'] * 5
            with pytest.raises(BagError, match="topic /notes uses serialization format 'json'; "
                                               "only cdr is supported"):
                list(bag.messages(['/notes']))
        out = subprocess.run(pipeline.executable('dmf-cpva') + ['bag', 'info', path],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        assert 'Messages:          15\n' in out.stdout
        assert 'Topic: /chatter | Type: std_msgs/msg/String | Count: 5 | Serialization ' \
               'Format: cdr' in out.stdout
        for topic in ('/notes', '/raw'):
            assert re.search(rf'Topic: {topic} \| Type: \S+ \| Count: 5 \| Serialization '
                             rf'Format: json', out.stdout), out.stdout


def test_repair_keeps_every_channel_as_it_was_written(tmp_path):
    """bag repair of a file with json channels: each keeps its message encoding, its schema
    record (or none: schema id 0), and every message; metadata.yaml says json for them and
    has no YAML aliases (the topics share one default QoS list)."""
    from mcap.reader import make_reader
    mixed = str(tmp_path / 'mixed.mcap')
    write_mixed_mcap(mixed)
    out = str(tmp_path / 'rep')
    report = salvage(mixed, out)
    assert report.messages == 15 and not report.dropped
    assert report.per_topic == {'/chatter': 5, '/notes': 5, '/raw': 5}

    def channels(path):
        with open(path, 'rb') as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            got = {c.topic: (c.message_encoding,
                             summary.schemas[c.schema_id].encoding if c.schema_id else None)
                   for c in summary.channels.values()}
            data = sorted((channel.topic, m.log_time, bytes(m.data))
                          for _, channel, m in reader.iter_messages())
        return got, data

    assert channels(os.path.join(out, 'rep_0.mcap')) == channels(mixed)
    assert channels(mixed)[0] == {'/chatter': ('cdr', 'ros2msg'),
                                  '/notes': ('json', 'jsonschema'), '/raw': ('json', None)}
    with open(os.path.join(out, 'metadata.yaml')) as fh:
        text = fh.read()
    assert '&id' not in text and '*id' not in text
    formats = {t['topic_metadata']['name']: t['topic_metadata']['serialization_format']
               for t in yaml.safe_load(text)['rosbag2_bagfile_information'][
                   'topics_with_message_count']}
    assert formats == {'/chatter': 'cdr', '/notes': 'json', '/raw': 'json'}


@pytest.mark.parametrize('profile', ['', 'x-custom'])
def test_an_mcap_file_of_another_profile_is_read_by_its_channels(tmp_path, profile):
    """The plain ``mcap`` writer's header profile is '' (rosbags refuses anything but
    'ros2'): its cdr channels are read as in a ros2 file, message for message, and a channel
    in another encoding is set aside and named when asked for."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    src = sorted(glob.glob(os.path.join(ROOT, 'bags', 'runup_dmf', '*.mcap')))[0]
    path = str(tmp_path / 'plain.mcap')
    with open(src, 'rb') as fh, open(path, 'wb') as out:
        reader = make_reader(fh)
        summary = reader.get_summary()
        w = Writer(out)
        w.start(profile=profile, library='plain mcap writer')
        sids = {k: w.register_schema(v.name, v.encoding, v.data)
                for k, v in summary.schemas.items()}
        cids = {k: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
                for k, c in summary.channels.items()}
        want = []
        for _, ch, m in reader.iter_messages(topics=['/dmf/speeds']):
            w.add_message(cids[ch.id], log_time=m.log_time, data=m.data,
                          publish_time=m.publish_time)
            want.append((m.log_time, bytes(m.data)))
        jid = w.register_schema('a/msg/B', 'jsonschema', b'{}')
        w.add_message(w.register_channel('/j', 'json', jid), log_time=1, data=b'{}',
                      publish_time=1)
        w.finish()
    with BagReader(path) as bag:
        got = [(log_ns, bytes(raw)) for _, _, raw, log_ns, _ in bag.messages(['/dmf/speeds'])]
        assert got == want and len(got) == 360
        assert '/j' in bag.unreadable
        with pytest.raises(BagError, match=r'no topic /other; the bag has /clock, /dmf/speeds, '
                                           r'/dmf/true_accel in '
                                           r'cdr; set aside: /j \(.*json'):
            bag.check_topics(['/other'])


# -- QoS adaptation (pure) ------------------------------------------------------------------------
def test_qos_adaptation_follows_rosbag2():
    be = {'reliability': 'best_effort', 'durability': 'volatile'}
    rel = {'reliability': 'reliable', 'durability': 'volatile'}
    tl = {'reliability': 'reliable', 'durability': 'transient_local'}
    assert adapt_request_to_offers('/t', [be])[0] == be
    assert adapt_request_to_offers('/t', [rel, rel])[0] == rel
    req, warn = adapt_request_to_offers('/t', [rel, be])
    assert req == be and len(warn) == 1
    assert adapt_request_to_offers('/t', [tl])[0] == tl
    req, warn = adapt_request_to_offers('/t', [tl, rel])
    assert req == rel and len(warn) == 1
    offer, warn = adapt_offer_to_recorded_offers('/t', [tl, dict(tl)])
    assert offer['durability'] == 'transient_local' and not warn
    offer, warn = adapt_offer_to_recorded_offers('/t', [tl, be])
    assert offer is None and len(warn) == 1


# -- playback to an independent subscriber --------------------------------------------------------
def listen(env, tmp, topics_spec, timeout=240.0):
    """The listener's stderr goes to a file: an unread pipe that fills up (DDS warnings on a
    loaded machine) would block the listener before it writes its result.  Its ``timeout``
    runs from its READY, so it spans the player's cold start (tens of seconds when loaded);
    a listener that has all its messages ends at once."""
    out = str(tmp / f'heard_{len(os.listdir(tmp))}.json')
    spec = {'topics': topics_spec, 'timeout': timeout}
    with open(out + '.stderr', 'w') as err:
        proc = subprocess.Popen([sys.executable, os.path.join(HERE, 'bag_listener.py'),
                                 json.dumps(spec), out], env=env, stdout=subprocess.PIPE,
                                stderr=err, text=True)
    wait_ready(proc, 'the bag listener', out + '.stderr')
    return proc, out


def play(env, bag, *params, timeout=180.0):
    args = pipeline.executable('bag_player') + ['--ros-args', '-p', f'bag:={bag}']
    for p in params:
        args += ['-p', p]
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout)


def sha(raw):
    """Of the bytes as a subscriber receives them: DDS pads a serialized payload to a multiple
    of 4 bytes with zeros (rosbag2 records them so)."""
    raw = bytes(raw)
    return hashlib.sha256(raw + b'\x00' * (-len(raw) % 4)).hexdigest()


@pytest.mark.parametrize('variant', VARIANTS)
def test_player_plays_every_variant_to_an_independent_subscriber(ros_env, tmp_path, variant):
    path, data = make_variant(tmp_path, variant)
    spec = {t: {'type': data[t][0], 'expect': len(data[t][2]),
                'durability': 'transient_local' if t == '/latched' else 'volatile'}
            for t in INSTALLED}
    listener, out = listen(ros_env, tmp_path, spec)
    res = play(ros_env, path, 'rate:=0.0', 'wait_for:=1')
    listener.wait(timeout=300)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log
    assert 'Traceback' not in log
    heard = json.load(open(out))
    for topic in INSTALLED:
        assert heard[topic] == [sha(r) for r in data[topic][2]], topic
    for topic in MISSING:
        warnings = [ln for ln in log.splitlines() if f'Ignoring topic {topic}:' in ln]
        assert len(warnings) == 1, log
    assert f'bag_player: {sum(len(data[t][2]) for t in INSTALLED)} messages replayed' in log


def test_player_options_filter_offset_clock(ros_env, tmp_path):
    """topics filter (a relative name, 'chatter', is /chatter as the recorder expands it),
    start_offset (the first 100 ms of log time skipped) and clock:=true (the player's /clock
    instead of a recorded one)."""
    path, data = make_variant(tmp_path, 'v9_mcap')
    sched = schedule(data)
    chatter = [raw for ns, t, raw in sched if t == '/chatter' and ns >= T0 + 100_000_000]
    spec = {'/chatter': {'type': 'std_msgs/msg/String', 'expect': len(chatter)},
            '/clock': {'type': 'rosgraph_msgs/msg/Clock', 'expect': 1,
                       'reliability': 'best_effort'}}
    listener, out = listen(ros_env, tmp_path, spec)
    res = play(ros_env, path, 'topics:=[chatter]', 'start_offset:=0.1', 'clock:=true',
               'wait_for:=1', 'rate:=1.0')
    listener.wait(timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    heard = json.load(open(out))
    assert heard['/chatter'] == [sha(r) for r in chatter]
    assert heard['/clock']
    assert 'Ignoring topic' not in res.stdout + res.stderr          # /foo was not asked for


def test_player_loops_until_sigint_and_exits_cleanly(ros_env, tmp_path):
    import signal
    path, data = make_variant(tmp_path, 'bare_mcap')
    chatter = data['/chatter'][2]
    spec = {'/chatter': {'type': 'std_msgs/msg/String', 'expect': 3 * len(chatter)}}
    listener, out = listen(ros_env, tmp_path, spec)
    player = subprocess.Popen(pipeline.executable('bag_player') + [
        '--ros-args', '-p', f'bag:={path}', '-p', 'topics:=[/chatter]', '-p', 'loop:=true',
        '-p', 'rate:=5.0', '-p', 'wait_for:=1'], env=ros_env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    listener.wait(timeout=300)
    player.send_signal(signal.SIGINT)
    out_text, err_text = player.communicate(timeout=120)
    assert player.returncode == 0, err_text
    assert 'Traceback' not in out_text + err_text
    heard = json.load(open(out))['/chatter']
    assert heard == [sha(r) for r in chatter] * 3


def test_player_refuses_bad_parameters_in_one_line(ros_env, tmp_path):
    path, _ = make_variant(tmp_path, 'v9_mcap')
    for params, match in [(['rate:=-1.0'], 'parameter rate'),
                          (['topics:=[/nope]'], 'no topic /nope'),
                          (['topics:=[nope]'], 'no topic /nope'),
                          (['start_offset:=-2.0'], 'parameter start_offset')]:
        res = play(ros_env, path, *params)
        assert res.returncode == 2
        assert match in res.stderr and 'Traceback' not in res.stderr


# -- recording --------------------------------------------------------------------------------
def talker(env, **spec):
    return subprocess.Popen([sys.executable, os.path.join(HERE, 'bag_talker.py'),
                             json.dumps(spec)], env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def record(env, out, topics, *params):
    # the recorder ends 5 s after the last message, or after it saw the talker's publisher if
    # none came: 2 s raced the talker's own match of the new subscription on a loaded machine
    # (a recorder ended before the talker's first message)
    args = pipeline.executable('bag_recorder') + [
        '--ros-args', '-p', f'output:={out}', '-p', f'topics:=[{",".join(topics)}]',
        '-p', 'exit_on_idle:=5.0']
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def mcap_messages(bag):
    """(topic, data, log_time, publish_time) read with the python mcap reader."""
    from mcap.reader import make_reader
    f = [x for x in os.listdir(bag) if x.endswith('.mcap')][0]
    with open(os.path.join(bag, f), 'rb') as fh:
        return [(c.topic, m.data, m.log_time, m.publish_time)
                for _, c, m in make_reader(fh).iter_messages(log_time_order=True)]


def test_best_effort_publisher_is_recorded_message_for_message(ros_env, tmp_path):
    import time
    bag = str(tmp_path / 'be')
    rec = record(ros_env, bag, ['/be'])
    pub = talker(ros_env, topic='/be', n=300, reliability='best_effort',
                 durability='volatile', wait_subs=1)
    wait_ready(pub, 'the talker', word='DONE')
    out, err = rec.communicate(timeout=120)
    pub.communicate(input='', timeout=120)
    assert rec.returncode == 0, err
    msgs = mcap_messages(bag)
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String  # noqa: F401 (installed type)
    assert [deserialize_message(d, String).data for _, d, _, _ in msgs] == \
        [f'msg {k}' for k in range(300)]
    now = time.time_ns()
    for _, _, log_ns, pub_ns in msgs:
        assert pub_ns <= log_ns < now                        # source stamp before receive stamp
        assert now - log_ns < 600e9
    with BagReader(bag) as b:
        assert b.topic_info['/be'].qos[0]['reliability'] == 'best_effort'


def test_transient_local_recording_and_replay(ros_env, tmp_path):
    """A latched topic published before the recorder starts: the recorder requests
    transient_local (adapted to the offer) and gets the history; the bag's replay is offered
    transient_local, which a transient_local subscriber matches (it would not match a
    volatile publisher)."""
    bag = str(tmp_path / 'tl')
    pub = talker(ros_env, topic='/tl', n=5, reliability='reliable',
                 durability='transient_local')
    wait_ready(pub, 'the talker', word='DONE')
    rec = record(ros_env, bag, ['/tl'])
    out, err = rec.communicate(timeout=120)
    pub.communicate(input='', timeout=120)
    assert rec.returncode == 0, err
    msgs = mcap_messages(bag)
    assert len(msgs) == 5
    with BagReader(bag) as b:
        assert b.topic_info['/tl'].qos[0]['durability'] == 'transient_local'
    spec = {'/tl': {'type': 'std_msgs/msg/String', 'expect': 5,
                    'durability': 'transient_local'}}
    listener, heard_path = listen(ros_env, tmp_path, spec)
    res = play(ros_env, bag, 'wait_for:=1', 'wait_timeout:=60.0', 'rate:=0.0')
    listener.wait(timeout=300)
    assert res.returncode == 0, res.stderr
    assert 'fewer than 1 subscribers' not in res.stdout + res.stderr
    assert json.load(open(heard_path))['/tl'] == [sha(d) for _, d, _, _ in msgs]


def test_use_sim_time_log_times_follow_clock(ros_env, tmp_path):
    bag = str(tmp_path / 'sim')
    rec = record(ros_env, bag, ['/st'], 'use_sim_time:=true')
    pub = talker(ros_env, topic='/st', n=50, reliability='reliable', durability='volatile',
                 wait_subs=1, clock_start_s=1000)
    wait_ready(pub, 'the talker', word='DONE')
    out, err = rec.communicate(timeout=120)
    pub.communicate(input='', timeout=120)
    assert rec.returncode == 0, err
    msgs = mcap_messages(bag)
    assert len(msgs) == 50
    logs = np.array([m[2] for m in msgs])
    assert logs.min() >= 1000 * 10 ** 9 and logs.max() <= 1000 * 10 ** 9 + 51 * 10 ** 7
    assert all(m[3] > 10 ** 18 for m in msgs)              # publish time: the source stamp


def test_use_sim_time_says_once_when_the_clock_goes_back(ros_env, tmp_path):
    """A /clock that starts over (a second run of the simulator into the same recording): the
    log times follow it, as ros2 bag record --use-sim-time does, and the recorder says so
    once (it said nothing, and the bag's log times went back unannounced)."""
    bag = str(tmp_path / 'back')
    rec = record(ros_env, bag, ['/st'], 'use_sim_time:=true')
    pub = talker(ros_env, topic='/st', n=40, reliability='reliable', durability='volatile',
                 wait_subs=1, clock_start_s=1000, clock_back_at=20)
    wait_ready(pub, 'the talker', word='DONE')
    out, err = rec.communicate(timeout=120)
    pub.communicate(input='', timeout=120)
    assert rec.returncode == 0, err
    said = [ln for ln in (out + err).splitlines() if '/clock went back' in ln]
    assert len(said) == 1 and 'from 1000.19 s to 1000 s' in said[0], out + err
    from mcap.reader import make_reader
    f = [x for x in os.listdir(bag) if x.endswith('.mcap')][0]
    with open(os.path.join(bag, f), 'rb') as fh:            # as written
        logs = [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert len(logs) == 40 and min(logs) >= 1000 * 10**9 and \
        any(b < a for a, b in zip(logs, logs[1:]))


def test_use_sim_time_log_times_keep_step_with_a_burst(ros_env, tmp_path):
    """A fast simulation (rate 0) on a busy machine: the data and its /clock come faster than
    the recorder writes.  Each message keeps the clock published just before it (the node
    clock's own /clock subscription holds one sample, so it ran ahead, and whole seconds of
    a bag got one log time)."""
    bag = str(tmp_path / 'burst')
    rec = record(ros_env, bag, ['/st'], 'use_sim_time:=true')
    n = 200
    pub = talker(ros_env, topic='/st', n=n, reliability='reliable', durability='volatile',
                 wait_subs=1, clock_start_s=1000, burst=True)
    wait_ready(pub, 'the talker', word='DONE')
    out, err = rec.communicate(timeout=120)
    pub.communicate(input='', timeout=120)
    assert rec.returncode == 0, err
    msgs = mcap_messages(bag)
    assert len(msgs) == n
    k = np.array([int(bytes(m[1])[8:].split(b'\x00')[0].split()[1]) for m in msgs])
    logs = np.array([m[2] for m in msgs]) - 1000 * 10 ** 9
    # message k follows /clock = 1000 s + k * 10 ms: within a few clock steps of it
    assert np.max(np.abs(logs - k * 10 ** 7)) <= 5 * 10 ** 7, (logs[:5], logs[-5:])


# -- repair ---------------------------------------------------------------------------------------
def test_repair_keeps_the_files_schemas_of_uninstalled_types(tmp_path):
    """A bare .mcap with my_pkg/msg/Foo (not installed here), truncated mid-file: the
    salvaged bag carries the file's own schema records."""
    from mcap.reader import make_reader
    src = str(tmp_path / 'cut.mcap')
    write_bare_mcap(src)
    with open(src, 'rb') as fh:
        schemas = {s.name: (s.encoding, s.data) for s in make_reader(fh).get_summary()
                   .schemas.values()}
    size = os.path.getsize(src)
    with open(src, 'r+b') as fh:
        fh.truncate(size - 200)                               # summary and footer gone
    rep = salvage(src, str(tmp_path / 'fixed'))
    assert rep.per_topic['/foo'] == 5
    with open(os.path.join(rep.output, 'fixed_0.mcap'), 'rb') as fh:
        got = {s.name: (s.encoding, s.data) for s in make_reader(fh).get_summary()
               .schemas.values()}
    assert got == schemas


def test_repair_keeps_custom_data(tmp_path):
    """The bag's custom_data (damper, profile: what replay reads) survives a repair: taken from
    metadata.yaml where it is there, else from the MCAP's own 'rosbag2' metadata record (a
    truncated file without metadata.yaml, as after SIGKILL)."""
    from dmf_cpva_ros.bag.writer import BagWriter
    custom = {'damper': 'bifilar', 'profile': 'runup'}
    bag = str(tmp_path / 'b')
    with BagWriter(bag, chunk_size=1024, custom_data=custom) as w:
        w.add_topic('/s', 'std_msgs/msg/String')
        for k in range(400):
            w.write('/s', b'\x00\x01\x00\x00\x02\x00\x00\x00x\x00', k * 10 ** 6, k * 10 ** 6)

    def kept(out):
        with open(os.path.join(out, 'metadata.yaml')) as fh:
            return yaml.safe_load(fh)['rosbag2_bagfile_information']['custom_data']
    rep = salvage(bag, str(tmp_path / 'whole'))
    assert rep.messages == 400 and kept(rep.output) == custom
    # metadata.yaml edited by hand wins over the file's record
    meta = os.path.join(bag, 'metadata.yaml')
    with open(meta) as fh:
        info = yaml.safe_load(fh)
    info['rosbag2_bagfile_information']['custom_data'] = {'damper': 'dmf'}
    with open(meta, 'w') as fh:
        yaml.safe_dump(info, fh)
    assert kept(salvage(bag, str(tmp_path / 'edited')).output) == {'damper': 'dmf'}
    # no metadata.yaml, the file cut in half: the record at its start
    cut = tmp_path / 'cut'
    cut.mkdir()
    src = os.path.join(bag, 'b_0.mcap')
    with open(src, 'rb') as fh:
        data = fh.read()
    (cut / 'cut_0.mcap').write_bytes(data[:len(data) // 2])
    rep = salvage(str(cut), str(tmp_path / 'halved'))
    assert 0 < rep.messages < 400 and rep.truncated
    assert kept(rep.output) == custom


def test_failed_repair_leaves_nothing_behind(tmp_path, monkeypatch):
    src = str(tmp_path / 'b.mcap')
    write_bare_mcap(src)
    out = str(tmp_path / 'b_fixed')

    def boom(*a, **k):
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr('dmf_cpva_ros.bag.writer.BagWriter.write', boom)
    with pytest.raises(BagError, match='No space left on device'):
        salvage(src, out)
    assert sorted(os.listdir(tmp_path)) == ['b.mcap']


# -- package.xml -------------------------------------------------------------------------------
def test_package_xml_declares_every_imported_ros_package():
    """Every top-level module the package imports that is a ROS package (it has
    share/<name>/package.xml in this environment) is an exec_depend."""
    import ast

    from catkin_pkg.package import parse_package
    root = os.path.dirname(HERE)
    pkg = parse_package(os.path.join(root, 'package.xml'))
    declared = {d.name for d in pkg.exec_depends}
    imported = set()
    for dirpath, _, files in os.walk(os.path.join(root, 'dmf_cpva_ros')):
        for f in files:
            if f.endswith('.py'):
                tree = ast.parse(open(os.path.join(dirpath, f)).read())
                for node in ast.walk(tree):
                    if isinstance(node, ast.Import):
                        imported |= {a.name.split('.')[0] for a in node.names}
                    elif isinstance(node, ast.ImportFrom) and node.level == 0:
                        imported.add(node.module.split('.')[0])
    share = os.path.join(os.environ.get('AMENT_PREFIX_PATH', sys.prefix).split(os.pathsep)[0],
                         'share')
    ros = {m for m in imported if os.path.isfile(os.path.join(share, m, 'package.xml'))}
    assert {'rclpy', 'std_msgs', 'ament_index_python'} <= ros
    assert ros <= declared, sorted(ros - declared)


@pytest.mark.parametrize('name', ['idle_dmf', 'idle_bifilar', 'runup_dmf', 'runup_bifilar'])
def test_shipped_bags_log_each_batch_at_its_own_simulated_time(name):
    """The log time of every /dmf/speeds batch is the simulated time of its samples (what a
    replay paces by): within one batch (50 ms) of the batch's last sample time.  (A recorder
    that read its clock ahead of the data logged 3.2 s of one bag at one time.)"""
    from dmf_cpva_ros.bag.cdr import decode_f64_array
    from dmf_cpva_ros.topics import unpack_speeds
    bag = os.path.join(HERE, '..', 'bags', name)
    gaps = []
    with BagReader(bag) as reader:
        for _, _, raw, log_ns, _ in reader.messages(['/dmf/speeds']):
            data, dims = decode_f64_array(raw)
            t, _, _ = unpack_speeds(data.reshape(dims[0][1], -1))
            gaps.append(log_ns * 1e-9 - t[-1])
    gaps = np.abs(gaps)
    assert len(gaps) >= 350 and gaps.max() <= 0.0501, (len(gaps), gaps.max())


@pytest.mark.parametrize('name', ['idle_dmf', 'idle_bifilar', 'runup_dmf', 'runup_bifilar'])
def test_shipped_bags_hold_every_topic_from_the_first_batch(name):
    """One /clock and one /dmf/true_accel per /dmf/speeds batch, the first at the first
    batch (a recorder that subscribed to them after the simulator had started lost the
    first four of 400), read by rosbags, which matches metadata.yaml with the MCAP
    channels."""
    from rosbags.rosbag2 import Reader

    from dmf_cpva_ros.topics import clock_ns, rows_from_cdr
    bag = os.path.join(HERE, '..', 'bags', name)
    first, count = {}, {}
    with Reader(bag) as r:
        for c, _, raw in r.messages():
            count[c.topic] = count.get(c.topic, 0) + 1
            if c.topic not in first:
                first[c.topic] = clock_ns(raw) * 1e-9 if c.topic == '/clock' else \
                    rows_from_cdr(raw, c.topic, 5 if c.topic == '/dmf/speeds' else 3)[0, 0]
    assert count['/clock'] == count['/dmf/true_accel'] == count['/dmf/speeds'] >= 350, count
    assert first['/dmf/true_accel'] == first['/dmf/speeds']
    assert first['/clock'] == pytest.approx(first['/dmf/speeds'] + 0.0495, abs=1e-6), first


@pytest.mark.parametrize('where', [0.25, 1 / 3, 0.5, 0.75])
def test_a_damaged_chunk_anywhere_is_a_bag_error(tmp_path, where):
    """200 bytes flipped in a zstd chunk: whatever the decompressor or the parser meets
    (a zstd error, a bad record), reading names the damage and the repair, nothing else."""
    bad = tmp_path / 'damaged'
    shutil.copytree(os.path.join(HERE, '..', 'bags', 'runup_dmf'), bad)
    f = bad / 'runup_dmf_0.mcap'
    data = bytearray(f.read_bytes())
    at = int(len(data) * where)
    data[at:at + 200] = bytes(b ^ 0xff for b in data[at:at + 200])
    f.write_bytes(bytes(data))
    try:
        with BagReader(str(bad)) as reader:
            n = sum(1 for _ in reader.messages())
    except BagError as err:
        assert 'damaged MCAP file' in str(err) and 'bag repair' in str(err)
    else:
        assert n < 1080, n                 # not a silent full read of a damaged file


def test_a_publisher_joining_later_keeps_the_bag_readable_by_rosbags(ros_env, tmp_path):
    """A second publisher with another QoS joins a recorded topic: the recorder subscribes
    again (best effort) and records both.  metadata.yaml used to get the merged offers
    while the MCAP channel kept the first ones, and rosbags, which matches the two, then
    dropped every message of the topic (0 of 200)."""
    import signal

    from rosbags.rosbag2 import Reader
    bag = str(tmp_path / 'late')
    rec = record(ros_env, bag, ['/late'], 'exit_on_idle:=0.0')
    first = talker(ros_env, topic='/late', n=100, reliability='reliable',
                   durability='volatile', wait_subs=1)
    wait_ready(first, 'the talker', word='DONE')
    second = talker(ros_env, topic='/late', n=100, reliability='best_effort',
                    durability='volatile', wait_subs=1)
    wait_ready(second, 'the talker', word='DONE')
    for p in (first, second):
        p.communicate(input='', timeout=120)
    rec.send_signal(signal.SIGINT)
    out, err = rec.communicate(timeout=120)
    assert rec.returncode == 0, err
    assert 'another QoS joined' in err
    ours = [m for m in mcap_messages(bag) if m[0] == '/late']
    assert len(ours) > 100
    with Reader(bag) as r:
        theirs = [raw for c, _, raw in r.messages() if c.topic == '/late']
    assert sorted(theirs) == sorted(d for _, d, _, _ in ours)


def test_a_full_disk_keeps_the_completed_chunks_and_says_so(tmp_path):
    """A write that fails (the disk full; here a file size limit): one error naming the bag,
    then at close metadata.yaml counting the messages of the completed chunks (it was not
    written at all, and the close raised an OSError the recorder reported as an internal
    error), and bag repair salvages those, and the whole records of the chunk cut short."""
    path = str(tmp_path / 'full')
    out, accepted, kept = write_until_full(path)
    assert f'write: {path}: writing failed (File too large)' in out, out
    assert 0 < kept <= accepted
    # the file is cut back to its last completed chunk and finished there: it reads as it
    # is (test_outputs_full.py); bag repair still takes it
    assert re.search(rf'close: {re.escape(path)}: writing failed \(File too large\); the bag '
                     rf'keeps the {kept} of {accepted} messages in its completed chunks, '
                     r'readable as it is', out), out
    with open(os.path.join(path, 'metadata.yaml')) as fh:
        info = yaml.safe_load(fh)['rosbag2_bagfile_information']
    assert info['message_count'] == kept
    assert info['topics_with_message_count'][0]['message_count'] == kept
    report = salvage(path, str(tmp_path / 'rep'))
    assert report.messages == kept and report.partial_chunk == 0


def test_repair_goes_on_after_a_damaged_record_between_chunks(tmp_path):
    """16 damaged bytes in the message index after a chunk: the walk read a garbage length and
    stopped there, losing every intact chunk after it (357 of 1080 messages salvaged, "the
    file ends early" of a whole file).  It now takes the walk up again at the next intact
    chunk: every message; and with the chunk before it damaged too, all but that chunk's."""
    from mcap.reader import make_reader
    src = os.path.join(os.path.dirname(__file__), '..', 'bags', 'runup_dmf')
    with open(glob.glob(os.path.join(src, '*.mcap'))[0], 'rb') as fh:
        data = fh.read()
        fh.seek(0)
        summary = make_reader(fh).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 5
    total = sum(summary.statistics.channel_message_counts.values())
    third = chunks[2]
    index_at = third.chunk_start_offset + third.chunk_length     # its message index records
    with open(glob.glob(os.path.join(src, '*.mcap'))[0], 'rb') as fh:
        reader = make_reader(fh)
        lost = sum(1 for _, _, m in reader.iter_messages()
                   if third.message_start_time <= m.log_time <= third.message_end_time)
    cases = {'index': (index_at + 11, index_at + 27, total),
             'chunk end and index': (index_at - 1500, index_at + 500, total - lost)}
    for name, (a, b, want) in cases.items():
        bag = tmp_path / name.replace(' ', '_')
        shutil.copytree(src, bag)
        path = glob.glob(os.path.join(bag, '*.mcap'))[0]
        damaged = bytearray(data)
        damaged[a:b] = bytes(x ^ 0x5A for x in damaged[a:b])
        with open(path, 'wb') as fh:
            fh.write(damaged)
        report = salvage(str(bag), str(tmp_path / f'{bag.name}_rep'))
        assert report.messages == want, (name, report.summary())
        assert not report.truncated and len(report.skipped) == 1, report.summary()
        assert 'damaged records skipped' in report.summary()


def test_an_empty_storage_file_is_named_without_a_repair_to_suggest(tmp_path):
    """A 0-byte .mcap (a recorder killed before its first write, a copy that failed): 'damaged
    MCAP file ...; salvage the intact messages with bag repair', where repair finds nothing.
    One line naming the empty file now."""
    alone = tmp_path / 'empty.mcap'
    alone.write_bytes(b'')
    folder = tmp_path / 'bag'
    folder.mkdir()
    (folder / 'bag_0.mcap').write_bytes(b'')
    for path, named in ((alone, alone), (folder, folder / 'bag_0.mcap')):
        res = subprocess.run(pipeline.executable('dmf-cpva') + ['bag', 'info', str(path)],
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 2
        assert res.stderr == f'dmf-cpva: error: {named}: an empty file (0 bytes): nothing was ' \
                             f'recorded into it\n', res.stderr


@pytest.mark.parametrize('name', ['idle_dmf', 'idle_bifilar', 'runup_dmf', 'runup_bifilar'])
def test_a_shipped_bag_names_the_chain_it_was_recorded_from(name):
    """`make bags` records the identified chains (config/calibrated/); a bag's custom_data
    named `driving_dmf.yaml`, the documented 11-DOF chain of that name (session 20's audit).
    The name is the chain's path below config/, and that chain is the one the vehicle tests
    run (pipeline.vehicle_tests: the same damper and profile)."""
    with BagReader(os.path.join(ROOT, 'bags', name)) as bag:
        meta = bag.custom_data
    assert meta['config'] == f'calibrated/{name.replace("runup", "driving")}.yaml', meta
    assert os.path.isfile(os.path.join(ROOT, 'config', meta['config']))
    assert pipeline.config_label(os.path.join(ROOT, 'config', meta['config'])) == \
        meta['config']
    assert pipeline.config_label('/elsewhere/my_chain.yaml') == 'my_chain.yaml'


@pytest.mark.parametrize('writer', ['rosbags', 'own'])
def test_repair_takes_the_whole_records_of_the_uncompressed_chunk_a_file_ends_in(tmp_path,
                                                                                  writer):
    """rosbag2 writes uncompressed chunks of 768 kB with a topic's schema and channel inside
    the chunk that first uses it: a recording cut in its first chunk had 97 of its 160
    messages byte-complete and `bag repair` salvaged none ('no intact channel record';
    session 20's audit).  Now the complete records of such a chunk are taken: every message
    the cut left whole, exactly; with smaller chunks (our writer, 64 kB, uncompressed) the
    intact chunks' and then that part."""
    from dmf_cpva_ros import topics
    from dmf_cpva_ros.bag.writer import BagWriter
    src = tmp_path / 'run'
    raws = [topics.pack_speeds(*(np.full(100, float(k)) for _ in range(5))) for k in range(160)]
    if writer == 'rosbags':
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
        with Writer(src, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection('/dmf/speeds', topics.FLOAT_ARRAY,
                                 typestore=get_typestore(Stores.ROS2_JAZZY))
            for k, raw in enumerate(raws):
                w.write(c, 10 ** 9 + k * 50_000_000, raw)
    else:
        with BagWriter(src, chunk_size=64 * 1024, compression='none') as w:
            w.add_topic('/dmf/speeds', topics.FLOAT_ARRAY)
            for k, raw in enumerate(raws):
                w.write('/dmf/speeds', raw, 10 ** 9 + k * 50_000_000)
    whole = open(glob.glob(str(src / '*.mcap'))[0], 'rb').read()
    end = len(whole) * 5 // 8
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut_0.mcap').write_bytes(whole[:end])
    # the messages the cut leaves whole: a message record ends in its payload
    complete = sum(1 for raw in raws if whole.find(raw) + len(raw) <= end)
    assert 0 < complete < len(raws)
    rep = salvage(str(cut), str(tmp_path / 'fixed'))
    assert rep.messages == complete and rep.partial_chunk > 0, rep.summary()
    if writer == 'rosbags':
        assert rep.partial_chunk == complete and rep.chunks == 0, rep.summary()
    else:
        assert rep.chunks > 1, rep.summary()
    assert 'taken from the uncompressed chunk the file ends inside' in rep.summary()
    with BagReader(rep.output) as bag:
        got = [bytes(raw) for _, _, raw, _, _ in bag.messages(['/dmf/speeds'])]
    assert got == raws[:complete]


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
@pytest.mark.parametrize('cut_at', [3 / 8, 5 / 8])
def test_repair_takes_what_a_cut_compressed_chunk_decompresses_to(tmp_path, compression,
                                                                  cut_at):
    """A recording in compressed chunks (our recorder's zstd, or lz4) cut inside a chunk:
    that chunk was lost whole (session 20's 'left' list), here every message, the file being
    one 1.6 MB chunk.  Now the start of its cut stream is decompressed and its whole records
    taken: the recording's first messages, in order, those of every compressed block before
    the cut (zstd's blocks are 128 kB: a chunk cut in its first block still gives none)."""
    from dmf_cpva_ros import topics
    from dmf_cpva_ros.bag.writer import BagWriter
    rng = np.random.default_rng(7)
    src = tmp_path / 'run'
    raws = [topics.pack_speeds(*(rng.normal(size=100) for _ in range(5))) for _ in range(400)]
    with BagWriter(src, chunk_size=4 << 20, compression=compression) as w:
        w.add_topic('/dmf/speeds', topics.FLOAT_ARRAY)
        for k, raw in enumerate(raws):
            w.write('/dmf/speeds', raw, 10 ** 9 + k * 50_000_000)
    whole = open(glob.glob(str(src / '*.mcap'))[0], 'rb').read()
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut_0.mcap').write_bytes(whole[:int(len(whole) * cut_at)])
    rep = salvage(str(cut), str(tmp_path / 'fixed'))
    assert rep.chunks == 0 and rep.partial_compression == compression, rep.summary()
    assert f'taken from the {compression}-compressed chunk the file ends inside' in \
        rep.summary()
    with BagReader(rep.output) as bag:
        got = [bytes(raw) for _, _, raw, _, _ in bag.messages(['/dmf/speeds'])]
    assert got == raws[:len(got)] and rep.messages == rep.partial_chunk == len(got)
    # random samples hardly compress: the cut stream holds about cut_at of the messages, all
    # but the last block's back
    assert (cut_at - 0.1) * len(raws) < len(got) <= cut_at * len(raws), rep.summary()

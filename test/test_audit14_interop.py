"""Interoperability audit 14: files written by other tools, read by ours, and ours read by
other tools, in the layouts the earlier audits (test_audit8_bags, test_audit8_formats) did not
cover.  Every expected value comes from the independent library's own reading of the file.
"""
import os
import subprocess

import numpy as np
import pytest

from dmf_cpva_ros import pipeline
from dmf_cpva_ros.bag.reader import BagReader, read_speed_topic

HERE = os.path.dirname(os.path.abspath(__file__))
BAGS = os.path.join(HERE, '..', 'bags')


def cli(*args):
    res = subprocess.run(pipeline.executable('dmf-cpva') + list(args), capture_output=True,
                         text=True, timeout=300)
    assert 'Traceback' not in res.stdout + res.stderr, res.stderr
    return res


def shipped_messages(n=240):
    """The first ``n`` messages of a shipped bag (every topic), log times made distinct."""
    with BagReader(os.path.join(BAGS, 'runup_dmf')) as b:
        return [(t, ty, bytes(raw), ns + i) for i, (t, ty, raw, ns, _)
                in zip(range(n), b.messages())]


# -- MCAP files whose summary leaves parts out ------------------------------------------------
def write_mcap(path, msgs, summary=True, stats=True, message_index=True):
    """The python ``mcap`` writer with its options: ``summary`` False writes no schema or
    channel records into the summary (``repeat_schemas`` / ``repeat_channels`` off, as
    rosbag2's mcap storage config ``noRepeatedSchemas`` / ``noRepeatedChannels``), ``stats``
    False no statistics record, ``message_index`` False chunks without message indexes (the
    chunk indexes are written either way)."""
    from mcap.writer import CompressionType, IndexType, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    index = IndexType.ALL if message_index else IndexType.CHUNK
    with open(path, 'wb') as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, chunk_size=32 * 1024,
                   index_types=index, repeat_schemas=summary, repeat_channels=summary,
                   use_statistics=stats, use_summary_offsets=summary)
        w.start(profile='ros2', library='audit14')
        schemas, channels = {}, {}
        for k, (topic, type_name, raw, ns) in enumerate(msgs):
            if type_name not in schemas:
                schemas[type_name] = w.register_schema(
                    type_name, 'ros2msg', ts.generate_msgdef(type_name)[0].encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic, 'cdr', schemas[type_name])
            w.add_message(channels[topic], log_time=ns, publish_time=ns, data=raw, sequence=k)
        w.finish()
    return path


def mcap_library_reading(path):
    """(topic, log time, data) of every message as the mcap library reads the file, record
    by record (its indexed reader fails on a summary without channels, KeyError), in log-time
    order."""
    from mcap.reader import NonSeekingReader
    with open(path, 'rb') as fh:
        got = [(ch.topic, m.log_time, bytes(m.data))
               for _, ch, m in NonSeekingReader(fh).iter_messages()]
    return sorted(got, key=lambda m: m[1])


SUMMARY_CASES = {'no_summary_records': {'summary': False, 'stats': False},
                 'no_summary_records_with_statistics': {'summary': False},
                 'no_message_index': {'message_index': False},
                 'no_message_index_no_statistics': {'message_index': False, 'stats': False}}


@pytest.mark.parametrize('case', sorted(SUMMARY_CASES))
def test_mcap_summary_without_channels_or_message_indexes(tmp_path, case):
    """Valid MCAP files of writers run with fewer summary records: rosbags found no topics in
    the first two (the channels only in the chunks: 'no topic /dmf/speeds; the bag has ' and
    nothing) and no message in the last two (it picks chunks by their message index: '/dmf/
    speeds has no messages' after ``bag info`` had counted them).  Now every message is read,
    in log-time order, as the mcap library reads it, bare and in a bag directory."""
    msgs = shipped_messages()
    path = write_mcap(str(tmp_path / f'{case}.mcap'), msgs, **SUMMARY_CASES[case])
    ref = write_mcap(str(tmp_path / 'complete.mcap'), msgs)
    theirs = mcap_library_reading(path)
    assert len(theirs) == len(msgs)
    with BagReader(path) as bag:
        got = [(t, ns, bytes(raw)) for t, _, raw, ns, _ in bag.messages()]
        counts = {t: i.count for t, i in bag.topic_info.items()}
        assert (bag.message_count, bag.start_ns, bag.end_ns) == \
            (len(theirs), theirs[0][1], theirs[-1][1])
    assert got == theirs
    assert counts == {t: sum(1 for m in theirs if m[0] == t) for t in {m[0] for m in theirs}}
    for channel in (0, 1):
        for a, b in zip(read_speed_topic(path, '/dmf/speeds', channel),
                        read_speed_topic(ref, '/dmf/speeds', channel)):
            np.testing.assert_array_equal(a, b)
    info = cli('bag', 'info', path)
    assert info.returncode == 0, info.stderr
    assert f'Messages:          {len(theirs)}\n' in info.stdout
    for topic, n in counts.items():
        assert f'Topic: {topic} | ' in info.stdout and f' | Count: {n} |' in info.stdout
    # the same file in a rosbag2 directory with its metadata.yaml (rosbag2 recording with
    # such a storage config): rosbags matches the metadata's topics to the file's channels
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    bag_dir = tmp_path / 'bagdir'
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, type_name, raw, ns in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, type_name, typestore=ts)
            w.write(conns[topic], ns, raw)
    (stored,) = [f for f in os.listdir(bag_dir) if f.endswith('.mcap')]
    os.replace(path, bag_dir / stored)
    with BagReader(str(bag_dir)) as bag:
        assert [(t, ns, bytes(raw)) for t, _, raw, ns, _ in bag.messages()] == theirs


# -- our metadata as rosbag2 (yaml-cpp) decodes it ---------------------------------------------
def rosbag2_decode_problems(info):
    """What rosbag2 Jazzy's ``convert<BagMetadata>::decode`` (rosbag2_storage yaml.hpp, on
    yaml-cpp) would throw "bad conversion" on, for metadata version 9: every ``as<T>()`` it
    calls, on the node kinds yaml-cpp converts (a scalar for numbers and strings, a sequence, a
    map).  ``custom_data`` is read as ``as<std::unordered_map<std::string, std::string>>()``:
    a map of scalars, never null (checked by hand with yaml-cpp 0.7's std::map conversion,
    the same rule: 'yaml-cpp: error at line 57, column 16: bad conversion' on
    ``custom_data: null``)."""
    def scalar(v):
        return v is not None and not isinstance(v, (dict, list))

    problems = []
    for key in ('version', 'storage_identifier', 'message_count', 'compression_format',
                'compression_mode', 'ros_distro'):
        if not scalar(info.get(key)):
            problems.append(f'{key}: {info.get(key)!r}')
    if not isinstance(info.get('relative_file_paths'), list):
        problems.append('relative_file_paths')
    for t in info.get('topics_with_message_count') or []:
        meta = t['topic_metadata']
        for key in ('name', 'type', 'serialization_format', 'type_description_hash'):
            if not scalar(meta.get(key)) and not meta.get(key) == '':
                problems.append(f'{meta.get("name")}: {key}')
        if not isinstance(meta.get('offered_qos_profiles'), list):
            problems.append(f'{meta.get("name")}: offered_qos_profiles is not a sequence')
    custom = info.get('custom_data')
    if not isinstance(custom, dict) or not all(scalar(v) for v in custom.values()):
        problems.append(f'custom_data: {custom!r} (expected a map of strings)')
    return problems


def test_our_metadata_is_what_rosbag2_decodes(tmp_path):
    """metadata.yaml and the MCAP 'rosbag2' records of a bag without custom data (bag_recorder
    without its custom_data parameter, bag repair of such a bag) said ``custom_data: null``,
    which rosbag2 Jazzy's decoder refuses (ros2 bag info / play: 'Exception on parsing info
    file: ... bad conversion').  Now an empty mapping, as rosbag2 writes it (``{}``), and every
    field decodes by rosbag2's rules; custom data given are kept as strings."""
    from mcap.reader import make_reader
    import yaml

    from dmf_cpva_ros.bag.cdr import encode_rows
    from dmf_cpva_ros.bag.repair import salvage
    from dmf_cpva_ros.bag.writer import BagWriter
    raw = encode_rows(np.zeros((5, 10)))
    bags = {}
    for name, custom in (('plain', None), ('custom', {'damper': 'dmf', 'teeth': 60})):
        path = str(tmp_path / name)
        with BagWriter(path, custom_data=custom) as w:
            w.add_topic('/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
            w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
            for k in range(3):
                w.write('/dmf/speeds', raw, 10 + k)
        bags[name] = path
    salvage(bags['plain'], str(tmp_path / 'repaired'))
    bags['repaired'] = str(tmp_path / 'repaired')
    for name, path in bags.items():
        with open(os.path.join(path, 'metadata.yaml'), encoding='utf-8') as fh:
            info = yaml.safe_load(fh)['rosbag2_bagfile_information']
        docs = [info]
        (mcap_file,) = [f for f in os.listdir(path) if f.endswith('.mcap')]
        with open(os.path.join(path, mcap_file), 'rb') as fh:
            docs += [yaml.safe_load(r.metadata['serialized_metadata'])
                     for r in make_reader(fh).iter_metadata() if r.name == 'rosbag2']
        assert len(docs) == 3, name
        for doc in docs:
            assert rosbag2_decode_problems(doc) == [], (name, doc)
        want = {'damper': 'dmf', 'teeth': '60'} if name == 'custom' else {}
        assert info['custom_data'] == want
        with BagReader(path) as bag:
            assert bag.custom_data == want


# -- our exports, asammdf's reading ------------------------------------------------------------
def test_mdf_exports_keep_the_recordings_start_time(tmp_path):
    """An .mf4 / .mdf export's channel times are relative to its header's start time; that was
    the moment of the export (asammdf's default), so every absolute time another tool shows
    was wrong (years off for an old recording).  Now the header starts when the
    recording did, as asammdf reads the source, also through an imported bag."""
    import datetime as dt
    import math

    from asammdf import MDF, Signal
    t = np.arange(0.0, 3.0, 1e-3)
    w0 = 1500.0 * math.pi / 30.0
    rpm = (w0 + 1000.0 / (2 * w0) * np.sin(2 * w0 * t)) * 30.0 / math.pi
    src = str(tmp_path / 'run.mf4')
    m = MDF(version='4.10')
    m.append([Signal(rpm, t, name='n_primary', unit='rpm')])
    m.header.start_time = dt.datetime(2019, 3, 4, 10, 30, 5, 250000,
                                      tzinfo=dt.timezone(dt.timedelta(hours=1)))
    m.save(src, overwrite=True)
    m.close()
    with MDF(src) as m:
        start = m.header.start_time
    assert abs((dt.datetime.now(dt.timezone.utc) - start).days) >= 1
    bag = str(tmp_path / 'bag')
    assert cli('import', src, '--primary', 'n_primary', '--out', bag).returncode == 0
    for name, source, extra in (('o.mf4', src, ['--primary', 'n_primary']),
                                ('o.mdf', src, ['--primary', 'n_primary']),
                                ('b.mf4', bag, [])):
        out = str(tmp_path / name)
        res = cli('track', source, *extra, '--out', out)
        assert res.returncode == 0, res.stderr
        with MDF(out) as m:
            assert m.header.start_time == start, name
            assert m.get('rpm').timestamps[0] < 1.0          # still relative to it


# -- CSV as a spreadsheet of another locale saves it -------------------------------------------
@pytest.mark.parametrize('kind', ['speed', 'edges'])
def test_csv_with_semicolons_and_decimal_commas(tmp_path, kind):
    """A t_s,omega_rad_s (or t_s) CSV opened and saved by a spreadsheet in a locale with a
    decimal comma comes back as ``t_s;omega_rad_s`` rows of ``0,0005;157,08`` (with a BOM and
    CRLF); a tab-separated export likewise, and a comma-separated one with its decimal commas
    quoted (``"0,0005","157,08"``, as pandas writes it).  They were refused ('header
    't_s;omega_rad_s'; expected t_s ...', 'a value is not a number').  Now read as pandas
    reads them (sep, decimal): the same estimates as for a comma CSV of pandas' values."""
    import pandas as pd
    n, z = 6000, 60
    if kind == 'speed':
        t = np.arange(n) / 2000.0
        w = 157.0 + 2.0 * np.sin(2 * 157.0 * t)
        frame = pd.DataFrame({'t_s': t, 'omega_rad_s': w})
    else:
        k = np.arange(1, 40 * z)
        frame = pd.DataFrame({'t_s': 2 * np.pi * k / z / 157.0
                              + 2e-6 * np.sin(2 * np.pi * 2 * k / z)})
    extra = ['--teeth', str(z)] if kind == 'edges' else []
    outs = {}
    for name, sep, dec, enc, eol in (('semicolon', ';', ',', 'utf-8-sig', '\r\n'),
                                     ('comma_quoted', ',', ',', 'utf-8', '\n'),
                                     ('tab', '\t', ',', 'utf-8', '\n'),
                                     ('tab_point', '\t', '.', 'utf-8', '\n')):
        path = tmp_path / f'{name}.csv'
        frame.to_csv(path, sep=sep, decimal=dec, index=False, encoding=enc, lineterminator=eol,
                     float_format='%.9f')
        theirs = pd.read_csv(path, sep=sep, decimal=dec, encoding=enc)
        ref = tmp_path / f'{name}_ref.csv'
        theirs.to_csv(ref, index=False, float_format='%.9f')
        for p, label in ((path, name), (ref, f'{name}_ref')):
            res = cli('track', str(p), *extra, '--out', str(tmp_path / f'o_{label}.csv'))
            assert res.returncode == 0, res.stderr
            outs[label] = (tmp_path / f'o_{label}.csv').read_text()
        assert outs[name] == outs[f'{name}_ref'] and outs[name].count('\n') > 50


# -- a bag whose batches do not follow each other ----------------------------------------------
@pytest.mark.parametrize('case', ['reordered', 'duplicated', 'overlapping'])
def test_batches_out_of_sample_order_are_named(tmp_path, case):
    """A bag written by rosbags' Writer whose /dmf/speeds batches, in log-time order, go back
    in sample time (a batch recorded twice; one whose samples overlap the one before): track
    said only 'speed signal: non-monotonic time stamp at sample 1100 (...)', naming neither
    the bag nor the message.  Now one line names the bag, the topic, the message and its log
    time, and which batch it repeats; ``--topic`` reading likewise.  Batches that are only
    logged out of order (two the other way round, as a /clock that went back while a
    use_sim_time recorder ran leaves them: session 18's audit) are read in the order of
    their samples, with a note: the same estimates as the bag in order."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dmf_cpva_ros.bag.cdr import decode_rows
    from dmf_cpva_ros.topics import encode_stack
    ts = get_typestore(Stores.ROS2_JAZZY)
    raws = [raw for topic, _, raw, _ in shipped_messages(200) if topic == '/dmf/speeds'][:40]
    order = list(range(len(raws)))
    if case == 'reordered':
        order[11], order[12] = 12, 11
    elif case == 'duplicated':
        order.insert(21, 20)
        want = 'message 21 (log time '
    elif case == 'overlapping':                  # message 12 starts inside message 11
        rows = decode_rows(bytes(raws[12]))[0].copy()
        rows[0] -= 0.5 * (rows[0][-1] - rows[0][0])
        raws[12] = np.frombuffer(encode_stack(*rows), dtype=np.uint8)
        want = 'message 12 (log time '
    for name, which in ((case, order), ('in_order', range(len(raws)))):
        with Writer(tmp_path / name, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection('/dmf/speeds', 'std_msgs/msg/Float64MultiArray', typestore=ts)
            for k, i in enumerate(which):
                w.write(c, 10**9 + k * 50_000_000, raws[i])
    path = tmp_path / case
    for extra in ([], ['--topic', '/dmf/speeds', '--channel', 'primary']):
        out = tmp_path / f'o_{case}{len(extra)}.csv'
        res = cli('track', str(path), *extra, '--out', str(out))
        lines = res.stderr.strip().splitlines()
        if case == 'reordered':
            assert res.returncode == 0, res.stderr
            assert ('note: /dmf/speeds: its log times do not follow its samples (message 12, '
                    'log time 1.600000000 s') in res.stdout, res.stdout
            assert 'read in the order of the samples' in res.stdout
            ref = tmp_path / f'o_ref{len(extra)}.csv'
            res = cli('track', str(tmp_path / 'in_order'), *extra, '--out', str(ref))
            assert res.returncode == 0 and 'log times do not' not in res.stdout, res.stdout
            assert out.read_text() == ref.read_text()
            continue
        assert res.returncode == 2 and len(lines) == 1, res.stderr
        assert lines[0].startswith(f'dmf-cpva: error: {path}: /dmf/speeds {want}'), lines[0]
        if case == 'duplicated':
            assert 'holds a copy of message 20' in lines[0]
        else:
            assert 'not after the last of message 11' in lines[0]


def test_csv_with_a_units_row(tmp_path):
    """A units row under the header (``s;rad/s``, ``[s],[rad/s]``, as loggers and spreadsheets
    write one) was refused as 'row 2: a value is not a number (t_s 's')'.  Now skipped when
    its units are the header's, the samples read as pandas reads them past it; a units row
    that contradicts the header (``s,rpm``) is refused naming the column and the unit, never
    read as rad/s."""
    import pandas as pd
    t = np.arange(6000) / 2000.0
    frame = pd.DataFrame({'t_s': t, 'omega_rad_s': 157.0 + 2.0 * np.sin(2 * 157.0 * t)})
    outs = {}
    for name, sep, dec, units in (('plain', ',', '.', 's,rad/s'),
                                  ('brackets', ';', ',', '[s];[rad/s]'),
                                  ('rpm', ',', '.', 's,rpm')):
        path = tmp_path / f'{name}.csv'
        body = frame.to_csv(sep=sep, decimal=dec, index=False, float_format='%.9f')
        head, rest = body.split('\n', 1)
        path.write_text(f'{head}\n{units}\n{rest}')
        out = tmp_path / f'o_{name}.csv'
        res = cli('track', str(path), '--out', str(out))
        if name == 'rpm':
            lines = res.stderr.strip().splitlines()
            assert res.returncode == 2 and len(lines) == 1, res.stderr
            assert f'{path}: row 2 gives the units s, rpm' in lines[0]
            assert "column omega_rad_s is in rad/s: its unit 'rpm'" in lines[0]
            continue
        assert res.returncode == 0, res.stderr
        ref = tmp_path / f'{name}_ref.csv'
        pd.read_csv(path, sep=sep, decimal=dec, skiprows=[1]).to_csv(
            ref, index=False, float_format='%.9f')
        assert cli('track', str(ref), '--out', str(tmp_path / 'o_ref.csv')).returncode == 0
        outs[name] = out.read_text()
        assert outs[name] == (tmp_path / 'o_ref.csv').read_text() and \
            outs[name].count('\n') > 50


def test_a_bag_without_topics_says_so(tmp_path):
    """An MCAP file of the mcap writer with no channel (a recording that caught nothing) ended
    'no topic /dmf/speeds; the bag has ' and nothing; now '... the bag has no topics', as
    replay already said."""
    from mcap.writer import Writer
    path = str(tmp_path / 'empty.mcap')
    with open(path, 'wb') as fh:
        w = Writer(fh)
        w.start(profile='ros2', library='audit14')
        w.finish()
    for extra in ([], ['--topic', '/dmf/speeds', '--channel', 'primary']):
        res = cli('track', path, *extra, '--out', str(tmp_path / 'o.csv'))
        assert res.returncode == 2
        assert res.stderr.strip() == (f'dmf-cpva: error: {path}: no topic /dmf/speeds; the bag '
                                      f'has no topics')


# -- MDF as loggers write it -------------------------------------------------------------------
def test_mdf4_unit_given_by_the_conversion_only(tmp_path):
    """MDF 4: a raw channel whose physical unit is in its conversion block only (cc_md_unit,
    no cn_md_unit: the unit the spec then applies, as some loggers write it) was refused
    ("unit '' cannot be converted"): asammdf's Signal.unit leaves it out.  Now the unit
    asammdf's get_channel_unit gives is used: the same estimates as with the unit on the
    channel."""
    import math

    from asammdf import MDF, Signal
    t = np.arange(0.0, 3.0, 1e-3)
    w0 = 1500.0 * math.pi / 30.0
    raw = np.round((w0 + 1000.0 / (2 * w0) * np.sin(2 * w0 * t)) * 30.0 / math.pi / 0.125)
    outs = {}
    for where in ('conversion', 'channel'):
        path = str(tmp_path / f'{where}.mf4')
        conv = {'a': 0.125, 'b': 0.0}
        if where == 'conversion':
            conv['unit'] = 'rpm'
        m = MDF(version='4.10')
        m.append([Signal(raw.astype(np.uint16), t, name='n', conversion=conv,
                         unit='' if where == 'conversion' else 'rpm')])
        m.save(path, overwrite=True)
        m.close()
        with MDF(path) as m:
            assert m.get_channel_unit('n') == 'rpm'
            assert (m.get('n').unit == '') == (where == 'conversion')
        res = cli('track', path, '--primary', 'n', '--out', str(tmp_path / f'{where}.csv'))
        assert res.returncode == 0, res.stderr
        outs[where] = (tmp_path / f'{where}.csv').read_text()
    assert outs['conversion'] == outs['channel'] and outs['channel'].count('\n') > 100


def test_a_channel_without_a_unit_takes_the_unit_option(tmp_path):
    """An MDF speed channel and a UFF record that carry no unit at all (neither on the
    channel nor in a conversion or a data type) were refused with "unit '' cannot be
    converted" and no way on.  ``--unit rpm`` names it: the same estimates as the file with
    the unit written; without it the refusal says to give --unit; a unit that is not one is
    refused naming it; a unit in the file is kept (``--unit rad/s`` does not rescale it)."""
    import math

    from asammdf import MDF, Signal
    import pyuff
    t = np.arange(0.0, 3.0, 1e-3)
    w0 = 1500.0 * math.pi / 30.0
    rpm = (w0 + 1000.0 / (2 * w0) * np.sin(2 * w0 * t)) * 30.0 / math.pi
    paths = {}
    for unit in ('', 'rpm'):
        paths['mdf', unit] = path = str(tmp_path / f'n_{unit or "blank"}.mf4')
        m = MDF(version='4.10')
        m.append([Signal(rpm, t, name='n', unit=unit)])
        m.save(path, overwrite=True)
        m.close()
        paths['uff', unit] = path = str(tmp_path / f'n_{unit or "blank"}.uff')
        pyuff.UFF(path).write_sets(pyuff.prepare_58(
            binary=1, func_type=1, rsp_node=1, rsp_dir=1, ref_node=1, ref_dir=1, data=rpm, x=t,
            id1='n', rsp_ent_name='eng', ref_ent_name='eng', abscissa_spacing=1,
            abscissa_spec_data_type=17, abscissa_axis_units_lab='s', ordinate_spec_data_type=0,
            ordinate_axis_units_lab=unit or 'NONE', orddenom_spec_data_type=0,
            z_axis_spec_data_type=0), mode='add')
    with MDF(paths['mdf', '']) as m:
        assert m.get_channel_unit('n') == ''
    for fmt in ('mdf', 'uff'):
        outs = {}
        for unit, extra in (('rpm', []), ('', ['--unit', 'rpm']), ('rpm', ['--unit', 'rad/s'])):
            out = tmp_path / f'{fmt}_{len(outs)}.csv'
            res = cli('track', paths[fmt, unit], '--primary', 'n', *extra, '--out', str(out))
            assert res.returncode == 0, res.stderr
            outs[len(outs)] = out.read_text()
        assert outs[0] == outs[1] == outs[2] and outs[0].count('\n') > 100
        res = cli('track', paths[fmt, ''], '--primary', 'n', '--out', str(tmp_path / 'x.csv'))
        assert res.returncode != 0 and "channel 'n' has no unit in the file; name it with " \
            '--unit' in res.stderr, res.stderr
    res = cli('track', paths['mdf', ''], '--primary', 'n', '--unit', 'furlongs', '--out',
              str(tmp_path / 'x.csv'))
    assert res.returncode != 0 and "--unit 'furlongs': not a unit" in res.stderr, res.stderr
    assert not (tmp_path / 'x.csv').exists()


# -- repair of a message-compressed bag ---------------------------------------------------------
@pytest.mark.parametrize('metadata', ['with_metadata', 'killed_without_metadata'])
def test_repair_of_a_message_compressed_bag(tmp_path, metadata):
    """rosbag2's message compression (rosbags' Writer, compression_mode message: each payload a
    zstd frame in a plain MCAP): ``bag repair`` copied the compressed payloads into a bag that
    says it is not compressed, so every message of the repaired bag was unreadable ('not a
    little-endian CDR message'; rosbags' deserializer fails on it too).  Now they are written
    decompressed, also when metadata.yaml is gone (a killed recording): the repaired bag reads
    with rosbags as the original does."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dmf_cpva_ros.bag.repair import salvage
    ts = get_typestore(Stores.ROS2_JAZZY)
    msgs = shipped_messages(150)
    src = tmp_path / 'msgz'
    w = Writer(src, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        conns = {}
        for topic, type_name, raw, ns in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, type_name, typestore=ts)
            w.write(conns[topic], ns, raw)
    with Reader(src) as r:
        theirs = [(c.topic, ns, bytes(raw)) for c, ns, raw in r.messages()]
    assert theirs == [(t, ns, raw) for t, _, raw, ns in msgs]
    if metadata == 'killed_without_metadata':
        os.remove(src / 'metadata.yaml')
    out = tmp_path / 'repaired'
    report = salvage(str(src), str(out))
    assert report.messages == len(msgs) and report.decompressed == len(msgs)
    with Reader(out) as r:
        got = [(c.topic, ns, bytes(raw)) for c, ns, raw in r.messages()]
        for c, _, raw in r.messages():
            ts.deserialize_cdr(raw, c.msgtype)
    assert got == theirs
    t, omega, _ = read_speed_topic(str(out), '/dmf/speeds', 0)
    assert t.size == 100 * sum(1 for m in msgs if m[0] == '/dmf/speeds')


HUMBLE_QOS = ('- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n  deadline:\n'
              '    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n'
              '    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n'
              '    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false')


def test_repair_of_a_humble_bag_writes_v9_qos(tmp_path):
    """A Humble / Iron MCAP (rosbag2's channel metadata of metadata v5 - v8: integer enums,
    ``reliability: 2``) repaired: the new metadata.yaml says version 9 but kept the integers,
    which rosbag2 reads there as policy names ('2': none; the player's offer lost its best
    effort / transient_local).  Now the v9 strings, as rosbags' own v9 dump of the same
    profiles gives them, in metadata.yaml and in the new file's channel."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
    from rosbags.typesys import Stores, get_typestore
    import yaml

    from dmf_cpva_ros.bag.repair import salvage
    ts = get_typestore(Stores.ROS2_JAZZY)
    msgs = [m for m in shipped_messages(60) if m[0] == '/dmf/speeds']
    src = str(tmp_path / 'humble.mcap')
    with open(src, 'wb') as fh:
        w = Writer(fh)
        w.start(profile='ros2', library='libmcap 0.8.0')
        sid = w.register_schema('std_msgs/msg/Float64MultiArray', 'ros2msg', ts.generate_msgdef(
            'std_msgs/msg/Float64MultiArray')[0].encode())
        cid = w.register_channel('/dmf/speeds', 'cdr', sid,
                                 metadata={'offered_qos_profiles': HUMBLE_QOS})
        for _, _, raw, ns in msgs:
            w.add_message(cid, log_time=ns, publish_time=ns, data=raw)
        w.finish()
    want = dump_qos_v9(parse_qos(HUMBLE_QOS))
    assert want[0]['reliability'] == 'best_effort' and want[0]['durability'] == 'transient_local'
    out = tmp_path / 'repaired'
    salvage(src, str(out))
    with open(out / 'metadata.yaml', encoding='utf-8') as fh:
        (topic,) = yaml.safe_load(fh)['rosbag2_bagfile_information']['topics_with_message_count']
    assert topic['topic_metadata']['offered_qos_profiles'] == want
    with open(out / 'repaired_0.mcap', 'rb') as fh:
        (channel,) = make_reader(fh).get_summary().channels.values()
    assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == want
    with BagReader(str(out)) as bag:
        assert bag.topic_info['/dmf/speeds'].qos == want


# -- the player on another tool's topic names ---------------------------------------------------
def test_the_player_skips_a_topic_name_ros2_does_not_allow(ros_env, tmp_path):
    """mcap_ros2's writer takes any topic name; a bag with '/bad-name' (a hyphen: not a ROS 2
    name) ended the player before it played anything: 'bag_player: internal error:
    InvalidTopicNameException: ...' over three lines.  Now that topic is ignored with one
    warning line, as rosbag2's player does, and the others are played to an independent
    subscriber, every message's stored bytes in log-time order."""
    import json

    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore
    from test_bags import listen, play, sha
    ts = get_typestore(Stores.ROS2_JAZZY)
    path = str(tmp_path / 'names.mcap')
    with open(path, 'wb') as fh:
        w = Writer(fh)
        schema = w.register_msgdef('std_msgs/msg/String',
                                   ts.generate_msgdef('std_msgs/msg/String')[0])
        for k in range(20):
            w.write_message('/chatter', schema, {'data': f'msg {k}'},
                            log_time=10**9 + k * 10**7, publish_time=10**9 + k * 10**7)
            w.write_message('/bad-name', schema, {'data': f'bad {k}'},
                            log_time=10**9 + k * 10**7 + 1, publish_time=10**9)
        w.finish()
    with BagReader(path) as bag:
        stored = [bytes(raw) for _, _, raw, _, _ in bag.messages(['/chatter'])]
    assert len(stored) == 20
    listener, out = listen(ros_env, tmp_path, {'/chatter': {'type': 'std_msgs/msg/String',
                                                            'expect': len(stored)}})
    res = play(ros_env, path, 'rate:=0.0', 'wait_for:=1')
    listener.wait(timeout=300)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log
    assert 'Traceback' not in log and 'internal error' not in log, log
    ignored = [ln for ln in log.splitlines() if 'Ignoring topic /bad-name' in ln]
    assert len(ignored) == 1 and 'not a valid ROS 2 topic name' in ignored[0], log
    with open(out) as fh:
        assert json.load(fh)['/chatter'] == [sha(r) for r in stored]


# -- replay of a recording made from best-effort publishers -------------------------------------
def test_replay_of_a_bag_recorded_from_a_best_effort_publisher(tmp_path):
    """A bag (rosbags' Writer) whose /dmf/speeds was recorded from a best-effort publisher (a
    DAQ bridge with sensor-data QoS; a Humble offer with integer enums): the player offers the
    recorded profile, as rosbag2 does, which the tracker's reliable subscription cannot match:
    ``dmf-cpva replay`` waited 120 s and failed naming RELIABILITY (and a best-effort request
    would lose batches at full speed: 7200 of 36000 samples by hand).  Now replay has the
    player offer reliable (a QoS override, -p qos_overrides./dmf/speeds.publisher.reliability,
    which the player now takes as any ROS 2 node does): the table of the same batches
    recorded reliable, line for line."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with BagReader(os.path.join(BAGS, 'runup_dmf')) as b:
        msgs = [(bytes(raw), ns) for _, _, raw, ns, _ in b.messages(['/dmf/speeds'])]
    best_effort = parse_qos(HUMBLE_QOS.replace('durability: 1', 'durability: 2'))
    assert best_effort[0].reliability.name == 'BEST_EFFORT'
    tables = {}
    for name, qos in (('reliable', None), ('best_effort', best_effort)):
        path = tmp_path / name
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            kw = {'offered_qos_profiles': qos} if qos else {}
            c = w.add_connection('/dmf/speeds', 'std_msgs/msg/Float64MultiArray',
                                 typestore=ts, **kw)
            for raw, ns in msgs:
                w.write(c, ns, raw)
        if qos:
            with BagReader(str(path)) as bag:
                assert bag.topic_info['/dmf/speeds'].qos[0]['reliability'] == 'best_effort'
        res = cli('replay', str(path), '--damper', 'dmf')
        assert res.returncode == 0, res.stderr
        assert ' 0 dropped, 0 gaps' in res.stdout, res.stdout
        tables[name] = res.stdout[res.stdout.index('order_tracker:'):]
    assert tables['best_effort'] == tables['reliable'] and tables['reliable'].count('\n') > 8


def test_replay_of_speeds_at_another_rate_is_one_line(tmp_path):
    """A bag (rosbags' Writer) whose /dmf/speeds batches are sampled at 1 kHz, not the
    contract's 2 kHz (another tool's bridge or export): the live tracker took them as 2 kHz
    samples with a gap after every batch, flagged every estimate and ``replay`` printed a
    table of dashes with status 0.  Now the tracker drops such batches naming their rate, and
    replay ends with one line saying so, status 2.  (``track BAG``, the offline tracker, reads
    the sample times and tracks such a bag.)"""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dmf_cpva_ros.bag.cdr import decode_rows, encode_rows
    ts = get_typestore(Stores.ROS2_JAZZY)
    with BagReader(os.path.join(BAGS, 'runup_dmf')) as b:
        msgs = [(decode_rows(bytes(raw))[0], ns) for _, _, raw, ns, _ in
                b.messages(['/dmf/speeds'])][:100]
    path = tmp_path / 'khz'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/dmf/speeds', 'std_msgs/msg/Float64MultiArray', typestore=ts)
        for rows, ns in msgs:
            w.write(c, ns, encode_rows(np.ascontiguousarray(rows[:, ::2])))
    res = cli('replay', str(path))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stdout + res.stderr
    assert lines[0].startswith(f'dmf-cpva: error: replay of {path}: order_tracker received no '
                               f'speeds on /dmf/speeds it could use'), lines[0]
    assert 'a batch sampled every 1 ms (1000 Hz); expected 2000 Hz samples' in lines[0]
    res = cli('track', str(path), '--out', str(tmp_path / 'o.csv'))
    assert res.returncode == 0 and ' 0 flagged' in res.stdout, res.stdout + res.stderr


def test_big_endian_cdr_is_read_and_xcdr2_named(tmp_path):
    """/dmf/speeds serialized as big-endian CDR (encapsulation 0x0000: a big-endian host's
    DDS; rosbags' serializer writes it with little_endian=False, and its deserializer reads
    it): ``track`` refused every message as 'not a little-endian CDR message'.  Now read, the
    same samples as rosbags deserializes and the same estimates as the little-endian bag; an
    encapsulation neither reads (XCDR2, 0x0007) is refused naming it."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    f64 = 'std_msgs/msg/Float64MultiArray'
    raws = [raw for topic, _, raw, _ in shipped_messages(240) if topic == '/dmf/speeds']
    variants = {'le': raws,
                'be': [bytes(ts.serialize_cdr(ts.deserialize_cdr(r, f64), f64,
                                              little_endian=False)) for r in raws],
                'xcdr2': [b'\x00\x07' + r[2:] for r in raws]}
    assert variants['be'][0][:2] == b'\x00\x00'
    for name, msgs in variants.items():
        with Writer(tmp_path / name, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection('/dmf/speeds', f64, typestore=ts)
            for k, raw in enumerate(msgs):
                w.write(c, 10**9 + k * 50_000_000, raw)
    theirs = np.concatenate([np.asarray(ts.deserialize_cdr(r, f64).data)
                             for r in variants['be']])
    t, omega, _ = read_speed_topic(str(tmp_path / 'be'), '/dmf/speeds', 0)
    rows = np.concatenate([np.asarray(ts.deserialize_cdr(r, f64).data).reshape(5, -1)
                           for r in variants['be']], axis=1)
    np.testing.assert_array_equal(np.concatenate([t, omega]), np.concatenate(rows[:2]))
    assert theirs.size == rows.size
    outs = {}
    for name in ('le', 'be'):
        res = cli('track', str(tmp_path / name), '--out', str(tmp_path / f'{name}.csv'))
        assert res.returncode == 0, res.stderr
        outs[name] = (tmp_path / f'{name}.csv').read_text()
    assert outs['be'] == outs['le'] and outs['le'].count('\n') > 50
    res = cli('track', str(tmp_path / 'xcdr2'), '--out', str(tmp_path / 'x.csv'))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert '/dmf/speeds message 0: CDR encapsulation 0x0007 is not supported' in lines[0]


def test_csv_with_a_separator_after_every_row(tmp_path):
    """Loggers that end every line with the separator (``t_s;omega_rad_s;``): the header's
    empty last cell was refused ('header 't_s,omega_rad_s,''; expected ...').  Now the empty
    last column is dropped: the estimates of pandas' reading of the two columns."""
    import pandas as pd
    t = np.arange(6000) / 2000.0
    frame = pd.DataFrame({'t_s': t, 'omega_rad_s': 157.0 + 2.0 * np.sin(2 * 157.0 * t)})
    outs = {}
    for name, sep, dec in (('comma', ',', '.'), ('semicolon', ';', ',')):
        path = tmp_path / f'{name}.csv'
        body = frame.to_csv(sep=sep, decimal=dec, index=False, float_format='%.9f')
        path.write_text(''.join(ln + sep + '\n' for ln in body.splitlines()))
        theirs = pd.read_csv(path, sep=sep, decimal=dec)
        assert list(theirs.columns)[:2] == ['t_s', 'omega_rad_s']
        assert theirs.iloc[:, 2].isna().all()
        ref = tmp_path / f'{name}_ref.csv'
        theirs.iloc[:, :2].to_csv(ref, index=False, float_format='%.9f')
        for p, label in ((path, name), (ref, f'{name}_ref')):
            res = cli('track', str(p), '--out', str(tmp_path / f'o_{label}.csv'))
            assert res.returncode == 0, res.stderr
            outs[label] = (tmp_path / f'o_{label}.csv').read_text()
        assert outs[name] == outs[f'{name}_ref'] and outs[name].count('\n') > 50


# -- UFF as test systems write it ----------------------------------------------------------------
def test_uff_speed_told_by_its_data_type_without_a_unit_label(tmp_path):
    """A UFF 58b speed record written by pyuff with the ordinate's specific data type 19
    (rpm, as pyuff documents the codes) and no unit label was refused ("unit '' cannot be
    converted").  Now the data type gives the unit: the same estimates as the record with the
    label 'rpm'."""
    import math

    import pyuff
    t = np.arange(0.0, 3.0, 1e-3)
    w0 = 1500.0 * math.pi / 30.0
    rpm = (w0 + 1000.0 / (2 * w0) * np.sin(2 * w0 * t)) * 30.0 / math.pi
    outs = {}
    for label in ('', 'rpm'):
        path = str(tmp_path / f'speed_{label or "blank"}.uff')
        pyuff.UFF(path).write_sets(pyuff.prepare_58(
            binary=1, func_type=1, rsp_node=1, rsp_dir=1, ref_node=1, ref_dir=1, data=rpm, x=t,
            id1='EngSpd', rsp_ent_name='eng', ref_ent_name='eng', abscissa_spacing=1,
            abscissa_spec_data_type=17, abscissa_axis_units_lab='s', ordinate_spec_data_type=19,
            ordinate_axis_units_lab=label, orddenom_spec_data_type=0, z_axis_spec_data_type=0),
            mode='add')
        (s,) = [pyuff.UFF(path).read_sets(0)]
        assert s['ordinate_spec_data_type'] == 19 and s['ordinate_axis_units_lab'].strip() == label
        out = tmp_path / f'o_{label or "blank"}.csv'
        res = cli('track', path, '--primary', 'EngSpd', '--out', str(out))
        assert res.returncode == 0, res.stderr
        outs[label] = out.read_text()
    assert outs[''] == outs['rpm'] and outs['rpm'].count('\n') > 100


def test_a_type_without_a_msg_definition_is_recorded_with_an_empty_one(tmp_path):
    """A service-event topic (``pkg/srv/T_Event``, what service introspection publishes and
    ``ros2 bag record --all-services`` records) or any type without a .msg file here: the
    writer refused it ("message type ... expected pkg/msg/Type"), so bag_recorder logged
    'cannot record' and left the topic out.  Now recorded with an empty definition, as
    rosbag2 leaves one it cannot find (encoding '', no text): rosbags reads every message
    back, ``bag info`` lists it as a service."""
    from rosbags.rosbag2 import Reader

    from dmf_cpva_ros.bag.writer import BagWriter
    path = str(tmp_path / 'events')
    topic, type_name = '/node/list_parameters/_service_event', \
        'rcl_interfaces/srv/ListParameters_Event'
    payloads = [b'\x00\x01\x00\x00' + bytes([k]) * 12 for k in range(3)]
    with BagWriter(path) as w:
        w.add_topic(topic, type_name, missing_definition='empty')
        for k, raw in enumerate(payloads):
            w.write(topic, raw, 10 + k)
    assert w.empty_definitions == [type_name]
    with Reader(path) as r:
        (conn,) = r.connections
        assert (conn.topic, conn.msgtype) == (topic, type_name)
        assert [bytes(raw) for _, _, raw in r.messages()] == payloads
    info = cli('bag', 'info', path)
    assert info.returncode == 0, info.stderr
    assert ('Service: /node/list_parameters | Type: rcl_interfaces/srv/ListParameters | '
            'Event Count: 3 | Serialization Format: cdr') in info.stdout

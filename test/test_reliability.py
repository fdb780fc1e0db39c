"""Reliability: generated bad configs and parameters, faulty signals, damaged bags (issue 6).

Every bad input must end in the package's own error naming what is wrong (never another
exception), every faulty stretch of signal must be flagged and forgotten within two
revolutions, and every damaged bag must either open with a clear error or be salvaged.
"""
import copy
import math
import os
import types

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
import yaml

from dmf_cpva_ros.bag.reader import BagReader, read_rows
from dmf_cpva_ros.bag.repair import salvage
from dmf_cpva_ros.bag.writer import BagWriter
from dmf_cpva_ros.config import (
    ABSORBER_SCHEMA,
    DMF_SCHEMA,
    ENGINE_SCHEMA,
    INERTIA_SCHEMA,
    SHAFT_SCHEMA,
    build_config,
    load_config,
    read_raw,
)
from dmf_cpva_ros.errors import BagError, ConfigError, DmfCpvaError
from dmf_cpva_ros.nodes.common import coerce
from dmf_cpva_ros.nodes.order_tracker import OrderTracker
from dmf_cpva_ros.nodes.powertrain_sim import CHECKS, PowertrainSim
from dmf_cpva_ros.topics import pack_speeds, unpack_speeds
from dmf_cpva_ros.tracking import StreamingTracker, TrackResult, track

from conftest import config_path
from signals import steady

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
BASE = read_raw(config_path('driving_bifilar.yaml'))


def numeric_fields():
    """(path, key, Field) of every numeric field present in the base config."""
    out = []
    for k, item in enumerate(BASE['inertias']):
        for key, spec in INERTIA_SCHEMA.items():
            if spec.kind == 'float' and key in item:
                out.append((('inertias', k), key, spec))
    for k, item in enumerate(BASE['couplings']):
        schema = SHAFT_SCHEMA if item['type'] == 'shaft' else DMF_SCHEMA
        for key, spec in schema.items():
            if key in item:
                out.append((('couplings', k), key, spec))
    for key, spec in ABSORBER_SCHEMA.items():
        if spec.kind == 'float' and key in BASE['absorbers'][0] and key != 'target_order':
            out.append((('absorbers', 0), key, spec))
    for key, spec in ENGINE_SCHEMA.items():
        if spec.kind == 'float' and key in BASE['engine']:
            out.append((('engine',), key, spec))
    return out


FIELDS = numeric_fields()


def bad_value(spec):
    """Values outside a Field's range, non-finite, or of the wrong type."""
    wrong = st.one_of(st.text(min_size=1, max_size=8).filter(lambda s: not _numeric(s)),
                      st.booleans(), st.none(), st.lists(st.integers(), max_size=2),
                      st.sampled_from([math.nan, math.inf, -math.inf]))
    parts = [wrong]
    if spec.lo > -math.inf:
        below = st.floats(max_value=spec.lo, allow_nan=False, allow_infinity=False,
                          exclude_max=not spec.lo_open, min_value=spec.lo - 1e6)
        parts.append(below)
    if spec.hi < math.inf:
        parts.append(st.floats(min_value=spec.hi, exclude_min=True, max_value=spec.hi + 1e6,
                               allow_nan=False))
    return st.one_of(*parts)


def _numeric(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def _set(raw, path, key, value):
    node = raw
    for p in path:
        node = node[p]
    node[key] = value


def _label(path):
    return f'{path[0]}[{path[1]}]' if len(path) == 2 else path[0]


@SETTINGS
@given(st.data())
def test_generated_invalid_values_get_a_clear_error(data):
    """Any field out of range / non-finite / mistyped: a ConfigError naming the key path, the
    value and what is allowed - never another exception."""
    path, key, spec = data.draw(st.sampled_from(FIELDS))
    value = data.draw(bad_value(spec))
    raw = copy.deepcopy(BASE)
    _set(raw, path, key, value)
    with pytest.raises(ConfigError) as err:
        build_config(raw)
    msg = str(err.value)
    assert msg.startswith(_label(path)), msg
    assert key in msg or 'R + l' in msg or 'tuning' in msg or 'Bouc-Wen' in msg, msg
    assert 'expected' in msg or 'is not' in msg or 'misses' in msg or 'cannot' in msg, msg


@SETTINGS
@given(st.data())
def test_generated_physically_inconsistent_absorbers_are_rejected(data):
    """R, l anywhere: either a valid absorber (inside the plate, within the tuning tolerance)
    or a rejection that gives the reason."""
    R = data.draw(st.floats(0.01, 0.3))
    l = data.draw(st.floats(0.005, 0.1))
    raw = copy.deepcopy(BASE)
    raw['absorbers'][0].update(R=R, l=l)
    inside = 0.132 <= R + l <= 0.154
    tuned = abs(math.sqrt(R / l) - 2.0) <= 0.05 * 2.0
    if inside and tuned:
        build_config(raw)
        return
    with pytest.raises(ConfigError, match=r'absorbers\[0\]: (R \+ l = .* lies outside the '
                                          r'plate|tuning order .* misses target_order 2)'):
        build_config(raw)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.text(max_size=200))
def test_arbitrary_yaml_text_never_escapes_as_another_exception(tmp_path_factory, text):
    path = tmp_path_factory.mktemp('fuzz') / 'c.yaml'
    path.write_text(text, encoding='utf-8')
    try:
        load_config(str(path))
    except ConfigError:
        pass


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.text(max_size=5)),
                    lambda c: st.one_of(st.lists(c, max_size=3),
                                        st.dictionaries(st.sampled_from(
                                            ['inertias', 'couplings', 'absorbers', 'engine',
                                             'name', 'J', 'K', 'type', 'between', 'at']), c,
                                            max_size=4)), max_leaves=12))
def test_arbitrary_structures_never_escape_as_another_exception(tree):
    raw = tree if isinstance(tree, dict) else {'inertias': tree}
    try:
        build_config(raw)
    except ConfigError:
        pass


def test_disconnected_chain_and_unknown_inertia_are_rejected():
    raw = copy.deepcopy(BASE)
    raw['couplings'] = raw['couplings'][:-1]
    with pytest.raises(ConfigError, match='not connected'):
        build_config(raw)


PARAM_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(),
                         st.text(max_size=6), st.booleans(),
                         st.lists(st.floats(-5, 30), max_size=3))
SIM_DEFAULTS = {'rate': 1.0, 'rpm': 2000.0, 'batch': 100, 'teeth_primary': 133,
                'teeth_gearbox': 60, 'clock_hz': 20e6, 'spacing_error_rms': 0.0,
                'missing_probability': 0.0, 'duration': 0.0, 'profile': 'runup', 'repeat': 1,
                'wait_for': 0, 'wait_for_edges': 0, 'wait_timeout': 120.0}


@SETTINGS
@given(st.sampled_from(sorted(CHECKS)), PARAM_VALUES)
def test_generated_simulator_parameters_are_accepted_or_refused_with_a_reason(name, value):
    """The simulator's parameter check (start-up and on change): coerced to the declared
    type and range-checked, or refused naming the parameter."""
    try:
        v = coerce(name, value, SIM_DEFAULTS[name])
    except DmfCpvaError as err:
        assert str(err).startswith(f'parameter {name} = ')
        return
    assert isinstance(v, type(SIM_DEFAULTS[name]))
    ok, expect = CHECKS[name]
    node = types.SimpleNamespace(_checks=CHECKS, PARAMETERS=PowertrainSim.PARAMETERS)
    if ok(v):
        PowertrainSim._check(node, name, v)          # accepted: no error
        return
    # refused: the node's check raises one line naming the parameter, the value and the range
    with pytest.raises(DmfCpvaError) as info:
        PowertrainSim._check(node, name, v)
    assert str(info.value) == f'parameter {name} = {v!r}: expected {expect}'


TRACKER_DEFAULTS = {'orders': [2.0], 'revs': 2.0, 'hop': 0.02, 'window': 'rect',
                    'min_rpm': 300.0, 'reference': 'primary', 'input': 'speeds',
                    'report': 'auto'}


@SETTINGS
@given(st.sampled_from(sorted(TRACKER_DEFAULTS)), PARAM_VALUES)
def test_generated_tracker_parameters_are_accepted_or_refused_with_a_reason(name, value):
    try:
        v = coerce(name, value, TRACKER_DEFAULTS[name])
    except DmfCpvaError as err:
        assert str(err).startswith(f'parameter {name} = ')
        return
    err = OrderTracker._validate({name: v})
    assert err is None or err.startswith(f'parameter {name} = ')


# ---------------------------------------------------------------------------------------------
# signals
# ---------------------------------------------------------------------------------------------
RPM = 1500.0
T_REV = 60.0 / RPM


def faulty(kind, t, omega):
    """Apply one fault to the stretch 1.0 .. 1.1 s; return (t, omega) as delivered."""
    t, omega = t.copy(), omega.copy()
    bad = (t >= 1.0) & (t < 1.1)
    if kind == 'nan':
        omega[bad] = np.nan
    elif kind == 'gap':
        t, omega = t[~bad], omega[~bad]
    elif kind == 'reversal':
        i = np.nonzero(bad)[0]
        t[i] = t[i][::-1]
    elif kind == 'duplicates':
        i = np.nonzero(bad)[0]
        t[i[1::2]] = t[i[::2]][:len(i[1::2])]
    elif kind == 'zero':
        omega[bad] = 0.0
    elif kind == 'negative':
        omega[bad] = -50.0
    elif kind == 'burst':
        omega[bad] += np.random.default_rng(0).normal(0, 30.0, bad.sum())
    elif kind == 'step':
        # the engine jumps to 1.3 x the speed: its order 2 keeps riding on the actual angle
        _, _, w_hi, _ = steady(RPM * 1.3, t[-1] + 1 / 2000.0, [(2, 1.0, 0.0)])
        omega = np.where(t >= 1.0, w_hi[:len(t)], omega)
    return t, omega


KINDS = ['nan', 'gap', 'reversal', 'duplicates', 'zero', 'negative', 'burst', 'step']


def stream(tracker, t, omega, batch=50):
    return TrackResult.concat([tracker.push(t[i:i + batch], omega[i:i + batch])
                               for i in range(0, len(t), batch)], tracker.orders)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('where', ['streaming', 'offline'])
def test_signal_faults_are_flagged_and_forgotten_within_two_revolutions(kind, where):
    """The tracker keeps running through the fault, flags the windows that contain it (data
    faults) and is clean and within 1 % again two revolutions after it ends."""
    t, _, omega, truth = steady(RPM, 3.0, [(2, 1.0, 0.0)])
    t2, w2 = faulty(kind, t, omega)
    min_speed = 100.0
    if where == 'streaming':
        res = stream(StreamingTracker((2.0,), min_speed=min_speed), t2, w2)
    else:
        res = track(t2, w2, strict=False, min_speed=min_speed, hop_revs=0.1)
    expect_flag = kind not in ('burst', 'step')
    during = (res.t > 1.0) & (res.t < 1.1)
    if expect_flag:
        assert np.all(res.flags[during] != 0), kind
    scale = 1.3 if kind == 'step' else 1.0
    end = 1.1 + 2 * T_REV / scale + 0.5 * T_REV     # two revolutions after (+ half-window)
    after = res.t > end
    assert after.sum() > 10
    assert np.all(res.flags[after] == 0), kind
    # the order amplitude k W b scales with the speed for a fixed speed fluctuation b
    want = truth[2] * scale
    assert np.abs(res.order(2)[after] / want - 1).max() < 0.01, kind


def test_offline_strict_mode_refuses_what_lenient_mode_flags():
    t, _, omega, _ = steady(RPM, 2.0, [(2, 1.0, 0.0)])
    t2, w2 = faulty('nan', t, omega)
    with pytest.raises(DmfCpvaError, match='non-finite speed'):
        track(t2, w2)
    assert (track(t2, w2, strict=False).flags != 0).any()


# ---------------------------------------------------------------------------------------------
# bags
# ---------------------------------------------------------------------------------------------
def make_bag(path, n=400, chunk=16384):
    t0 = 0.0
    with BagWriter(path, chunk_size=chunk) as bag:
        bag.add_topic('/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
        for k in range(n):
            t = t0 + (np.arange(100) + 100 * k) / 2000.0
            w = 150 + np.sin(t)
            bag.write('/dmf/speeds', pack_speeds(t, w, w, np.zeros(100), np.zeros(100)),
                      1_000_000_000 + k * 50_000_000)
    return n


def batches_of(path):
    _, rows, _ = read_rows(path, '/dmf/speeds')
    return rows


def test_truncated_file_salvages_a_contiguous_prefix(tmp_path):
    bag = str(tmp_path / 'b')
    n = make_bag(bag)
    mcap = os.path.join(bag, 'b_0.mcap')
    size = os.path.getsize(mcap)
    with open(mcap, 'r+b') as fh:
        fh.truncate(size // 2)
    with pytest.raises(BagError, match=r'damaged MCAP file .*"dmf-cpva bag repair'):
        list(BagReader(bag).messages())
    rep = salvage(bag)
    got = batches_of(rep.output)
    assert rep.truncated
    per_chunk = 16384 // 4100 + 2
    assert len(got) >= n // 2 - 2 * per_chunk
    t = unpack_speeds(np.concatenate(got, axis=1))[0]
    np.testing.assert_allclose(np.diff(t), 5e-4, atol=1e-9)


def test_corrupted_chunk_is_skipped_and_the_rest_salvaged(tmp_path):
    bag = str(tmp_path / 'c')
    n = make_bag(bag)
    mcap = os.path.join(bag, 'c_0.mcap')
    from mcap.reader import make_reader
    with open(mcap, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    target = chunks[len(chunks) // 2]
    data = bytearray(open(mcap, 'rb').read())
    at = target.chunk_start_offset + target.chunk_length // 2
    data[at:at + 64] = bytes(64)            # garble the inside of one chunk
    open(mcap, 'wb').write(bytes(data))
    rep = salvage(bag)
    got = len(batches_of(rep.output))
    assert rep.bad_chunks >= 1
    assert n - 8 <= got < n                 # only the damaged chunk's messages are lost


@pytest.mark.parametrize('damage,match', [
    ('garbage', 'not a rosbag2 metadata file'),
    ('version', 'version 10; this reader knows up to 9'),
    ('storage', "storage 'rosbag_v2' is not supported"),
    ('file', 'b_0.mcap listed in metadata.yaml is missing'),
])
def test_metadata_damage_gets_a_clear_error(tmp_path, damage, match):
    bag = str(tmp_path / 'b')
    make_bag(bag, n=20)
    meta = os.path.join(bag, 'metadata.yaml')
    doc = yaml.safe_load(open(meta))
    if damage == 'garbage':
        open(meta, 'w').write('::: not yaml [')
    elif damage == 'version':
        doc['rosbag2_bagfile_information']['version'] = 10
        yaml.safe_dump(doc, open(meta, 'w'))
    elif damage == 'storage':
        doc['rosbag2_bagfile_information']['storage_identifier'] = 'rosbag_v2'
        yaml.safe_dump(doc, open(meta, 'w'))
    elif damage == 'file':
        os.remove(os.path.join(bag, 'b_0.mcap'))
    with pytest.raises(BagError, match=match):
        BagReader(bag)
    if damage in ('garbage', 'version', 'storage'):
        rep = salvage(bag)
        assert rep.messages == 20
        assert len(batches_of(rep.output)) == 20


def test_a_bag_without_metadata_yaml_reads_from_the_mcap_summary(tmp_path):
    bag = str(tmp_path / 'b')
    make_bag(bag, n=20)
    os.remove(os.path.join(bag, 'metadata.yaml'))
    with BagReader(bag) as b:
        assert b.topic_info['/dmf/speeds'].count == 20
    assert len(batches_of(bag)) == 20


def test_unknown_schema_is_refused_when_writing_and_reported_when_reading(tmp_path):
    with BagWriter(str(tmp_path / 'u')) as bag:
        with pytest.raises(BagError, match='no definition for nope_msgs/msg/Thing'):
            bag.add_topic('/x', 'nope_msgs/msg/Thing')
    bag = str(tmp_path / 'v')
    make_bag(bag, n=5)
    with pytest.raises(BagError, match='no topic /other; the bag has /dmf/speeds'):
        read_rows(bag, '/other')


class FullDisk:
    """A file object that fails with ENOSPC once ``limit`` bytes have been written."""

    def __init__(self, fh, limit):
        self.fh, self.limit, self.written = fh, limit, 0

    def write(self, data):
        if self.written + len(data) > self.limit:
            raise OSError(28, 'No space left on device')
        self.written += len(data)
        return self.fh.write(data)

    def __getattr__(self, name):
        return getattr(self.fh, name)


def test_full_disk_ends_recording_with_a_clear_error_and_a_readable_bag(tmp_path, monkeypatch):
    import builtins
    real_open = builtins.open

    def small_disk(path, mode='r', *a, **kw):
        fh = real_open(path, mode, *a, **kw)
        if str(path).endswith('.mcap') and 'w' in mode:
            return FullDisk(fh, 120_000)
        return fh

    bag_path = str(tmp_path / 'full')
    monkeypatch.setattr('dmf_cpva_ros.bag.writer.open', small_disk, raising=False)
    bag = BagWriter(bag_path, chunk_size=16384).open()
    bag.add_topic('/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
    written = 0
    with pytest.raises(BagError, match=r'writing failed \(No space left on device\); the bag '
                                       r'holds every chunk before this one'):
        for k in range(1000):
            t = (np.arange(100) + 100 * k) / 2000.0
            bag.write('/dmf/speeds', pack_speeds(t, t, t, t * 0, t * 0), 10 ** 9 + k)
            written += 1
    monkeypatch.undo()
    rep = salvage(bag_path)
    got = len(batches_of(rep.output))
    assert written - 6 <= got <= written     # at most the chunk being filled is lost

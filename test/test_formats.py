"""Vehicle-test recordings in (MDF4 / MDF3 via asammdf, UFF 58 / 58b via pyuff, analog tacho
voltages) and results out (UFF58, MDF4), against a data set whose truth is exact
(test/vehicle_data.py: edges solved from a known angle history, the voltage made from them)."""
import contextlib
import io
import math
import os

import numpy as np
import pytest

from dmf_cpva_ros import cli
from dmf_cpva_ros.bag.reader import BagReader
from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.formats import readers as formats
from dmf_cpva_ros.measure import analog
from dmf_cpva_ros.measure.tacho import reconstruct_speed

import vehicle_data as vd

TRACK = ['--primary', 'tacho_primary', '--gearbox', 'tacho_gearbox', '--teeth-primary', '133',
         '--teeth-gearbox', '60']


@pytest.fixture(scope='module')
def truth():
    return vd.Truth()


@pytest.fixture(scope='module')
def dataset(truth, tmp_path_factory):
    """The run-up as MDF4 (asammdf's writer) and UFF 58b (pyuff's writer)."""
    d = tmp_path_factory.mktemp('vehicle')
    chans = vd.channels(truth)
    return {'mdf': vd.write_mdf(str(d / 'runup.mf4'), chans),
            'uff': vd.write_uff(str(d / 'runup.uff'), chans), 'dir': d, 'chans': chans}


def run(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def errors(res, truth, shaft):
    col = 'o2_J8_rad_s2' if shaft == 'primary' else 'o2_J10_rad_s2'
    t = res['t_s']
    err = np.abs(res[col] / truth.amp(t, shaft) - 1.0)
    ramp = (t > truth.t0) & (t < truth.t0 + truth.tr)
    steady = (t < truth.t0 - 0.1) | (t > truth.t0 + truth.tr + 0.1)
    return np.percentile(err[ramp], 95), np.percentile(err[steady], 95), err[steady].max()


def read_csv(path):
    return np.genfromtxt(path, delimiter=',', names=True)


@pytest.fixture(scope='module')
def tracked(dataset, tmp_path_factory):
    """dmf-cpva track of both files (CSV results)."""
    out = {}
    d = tmp_path_factory.mktemp('tracked')
    for fmt in ('mdf', 'uff'):
        path = str(d / f'{fmt}.csv')
        assert cli.main(['track', dataset[fmt]] + TRACK + ['--out', path]) == 0
        out[fmt] = read_csv(path)
    return out


def test_analog_edges_match_the_exact_ones(truth):
    e = truth.edges('primary', 133)
    t, v = truth.voltage(e)
    found, level, hyst = analog.find_edges(t, v)
    assert abs(level - 2.5) < 0.01 and hyst > 0.5
    # the synthesised train starts half a tooth early: drop the extrapolated edge(s)
    found = found[(found > e[0] - 1e-5) & (found < e[-1] + 1e-5)]
    assert len(found) == len(e)
    err = found - e
    linear = analog.find_edges(t, v, interpolation='linear')[0]
    linear = linear[(linear > e[0] - 1e-5) & (linear < e[-1] + 1e-5)] - e
    # sub-sample: far below the 19.5 us sample step; the cubic root beats the linear one
    assert np.sqrt(np.mean(err ** 2)) < 0.5e-6
    assert np.sqrt(np.mean(err ** 2)) < np.sqrt(np.mean(linear ** 2))


@pytest.mark.parametrize('fmt', ['mdf', 'uff'])
def test_track_recording_meets_the_truth(fmt, tracked, truth):
    res = tracked[fmt]
    assert np.all(res['flags'] == 0)
    ramp95, steady95, steady_max = errors(res, truth, 'primary')
    print(f'{fmt} primary: run-up p95 {100 * ramp95:.2f} %, steady p95 {100 * steady95:.2f} %, '
          f'max {100 * steady_max:.2f} %')
    assert ramp95 < 0.02
    assert steady95 < 0.01
    # the gearbox wheel has 60 teeth and 0.2-0.3 of the amplitude: noisier, same chain
    g_ramp95, g_steady95, _ = errors(res, truth, 'gearbox')
    print(f'{fmt} gearbox: run-up p95 {100 * g_ramp95:.2f} %, steady p95 '
          f'{100 * g_steady95:.2f} %')
    assert g_ramp95 < 0.04 and g_steady95 < 0.04
    att = 100.0 * (1.0 - truth.amp(res['t_s'], 'gearbox') / truth.amp(res['t_s'], 'primary'))
    assert np.percentile(np.abs(res['o2_attenuation_pct'] - att), 95) < 1.5
    assert np.max(np.abs(res['rpm'] - truth.rpm(res['t_s']))) < 5.0


def test_mdf_and_uff_give_the_same_numbers(tracked):
    a, b = tracked['mdf'], tracked['uff']
    assert len(a) == len(b)
    # UFF stores the sample step as E13.5 (1.95313e-05 s): the time axis is 2.6e-6 longer,
    # which moves the samples against the edges by up to 39 us by the end: the crossing
    # interpolation errs differently, by up to ~0.2 %
    np.testing.assert_allclose(b['o2_J8_rad_s2'], a['o2_J8_rad_s2'], rtol=3e-3)
    assert np.median(np.abs(b['o2_J8_rad_s2'] / a['o2_J8_rad_s2'] - 1)) < 2e-4


@pytest.fixture(scope='module')
def imported(dataset, tmp_path_factory):
    """dmf-cpva import of the MDF4 file: (bag directory, its output line)."""
    bag = str(tmp_path_factory.mktemp('imported') / 'runup_bag')
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli.main(['import', dataset['mdf'], '--out', bag] + TRACK) == 0
    return bag, buf.getvalue()


def test_import_then_track_the_bag(dataset, imported, tracked, tmp_path, capsys):
    bag, out = imported
    assert 'wrote' in out
    with BagReader(bag) as r:
        assert set(r.topics) >= {'/dmf/speeds', '/clock', '/dmf/primary/edges'}
        custom = r.info['custom_data']
        n_speeds = sum(1 for _ in r.messages(['/dmf/speeds']))
        stamps = [log for *_, log, _ in r.messages(['/dmf/speeds'])]
    assert custom['source'] == os.path.abspath(dataset['mdf'])
    assert custom['primary_channel'] == 'tacho_primary' and custom['primary_unit'] == 'V'
    assert custom['gearbox_teeth'] == '60' and float(custom['primary_level_V']) == \
        pytest.approx(2.5, abs=0.01)
    assert 'primary_hysteresis_V' in custom
    # the test's own time line: one batch of 100 samples per 50 ms
    assert n_speeds == len(stamps) and np.allclose(np.diff(stamps), 50e6, atol=1e3)
    csv = str(tmp_path / 'bag.csv')
    code, out, err = run(['track', bag, '--out', csv], capsys)
    assert code == 0, err
    a, b = tracked['mdf'], read_csv(csv)
    common, ia, ib = np.intersect1d(np.round(a['t_s'], 6), np.round(b['t_s'], 6),
                                    return_indices=True)
    assert len(common) > 0.99 * len(b)
    # the bag holds whole batches (the last 72 samples are not in it): the last estimates'
    # windows reach the record's end, where the derivative stencil differs
    ia, ib = ia[:-3], ib[:-3]
    for col in ('o2_J8_rad_s2', 'o2_J10_rad_s2', 'rpm'):
        np.testing.assert_allclose(b[col][ib], a[col][ia], rtol=1e-9)


def test_replay_of_the_imported_bag(imported, truth, ros_env, tmp_path):
    """bag_player + order_tracker (dmf-cpva replay) on the imported bag: the live streaming
    tracker meets the same accuracy."""
    from dmf_cpva_ros.pipeline import replay
    text, _ = replay(imported[0], 'dmf', domain=int(ros_env['ROS_DOMAIN_ID']),
                     log_dir=str(tmp_path / 'logs'))
    assert '0 dropped' in text and 'run-up, 2nd order' in text
    res = read_csv(str(tmp_path / 'logs' / 'orders.csv'))
    assert len(res) > 500 and np.all(res['flags'] == 0)
    ramp95, steady95, _ = errors(res, truth, 'primary')
    print(f'replay primary: run-up p95 {100 * ramp95:.2f} %, steady p95 {100 * steady95:.2f} %')
    assert ramp95 < 0.02 and steady95 < 0.01


def test_exports_read_back_with_values_and_units(dataset, tracked, tmp_path, capsys):
    from asammdf import MDF
    import pyuff
    ref = tracked['mdf']
    uff, mf4 = str(tmp_path / 'o2.uff'), str(tmp_path / 'o2.mf4')
    for out in (uff, mf4):
        code, _, err = run(['track', dataset['mdf']] + TRACK + ['--out', out], capsys)
        assert code == 0, err
    sets = {s['id1'].strip(): s for s in pyuff.UFF(uff).read_sets()}
    s = sets['o2_J8_rad_s2 vs time']
    assert s['ordinate_axis_units_lab'].strip() == 'rad/s^2'
    assert s['abscissa_axis_units_lab'].strip() == 's' and s['abscissa_spec_data_type'] == 17
    np.testing.assert_allclose(s['x'], ref['t_s'], rtol=1e-8)
    np.testing.assert_allclose(s['data'], ref['o2_J8_rad_s2'], rtol=1e-8)
    cut = sets['o2_J10_rad_s2 vs rpm']
    assert cut['abscissa_axis_units_lab'].strip() == 'rpm' and cut['abscissa_spec_data_type'] == 19
    assert np.all(np.diff(cut['x']) >= 0)
    # the order cut: the same (rpm, amplitude) pairs, sorted by speed
    np.testing.assert_allclose(cut['x'], np.sort(ref['rpm']), rtol=1e-8)
    np.testing.assert_allclose(np.sort(cut['data']), np.sort(ref['o2_J10_rad_s2']), rtol=1e-8)
    k = np.searchsorted(np.sort(ref['rpm']), ref['rpm'][100])
    assert cut['data'][k] == pytest.approx(ref['o2_J10_rad_s2'][100], rel=1e-8)
    assert sets['o2_attenuation_pct vs time']['ordinate_axis_units_lab'].strip() == '%'
    with MDF(mf4) as m:
        for name, unit in (('o2_J8_rad_s2', 'rad/s^2'), ('o2_J10_rad_s2', 'rad/s^2'),
                           ('overall_J8_rad_s2', 'rad/s^2'), ('rpm', 'rpm'),
                           ('o2_attenuation_pct', '%')):
            sig = m.get(name)
            assert sig.unit == unit
            np.testing.assert_allclose(sig.samples, ref[name], rtol=1e-8)   # CSV: 9 digits
            np.testing.assert_allclose(sig.timestamps, ref['t_s'], rtol=1e-8)
            if f'{name} vs time' in sets:                   # both binary doubles: exact
                np.testing.assert_array_equal(sig.samples, sets[f'{name} vs time']['data'])


def test_speed_channels_mdf3_and_ascii_uff(tmp_path, capsys):
    """A speed channel in rpm (MDF 3.30) and in rad/s (ASCII UFF 58), 2.5 kHz: converted from
    the units in the file, same amplitude at steady speed."""
    truth = vd.Truth(rpm0=2000.0, rpm1=2000.0, t0=2.5, t_ramp=0.0, t1=0.0)
    t = np.arange(int(truth.duration * 2500)) / 2500.0
    w = truth.theta(t, 'primary')[1]
    files = [vd.write_mdf(str(tmp_path / 'speed.mdf'), {'n_engine': (t, w * 60 / (2 * math.pi),
                                                                      'rpm')}, version='3.30'),
             vd.write_uff(str(tmp_path / 'speed.uff'), {'w_engine': (t, w, 'rad/s')},
                          binary=False)]
    for path, name in zip(files, ('n_engine', 'w_engine')):
        csv = str(tmp_path / f'{name}.csv')
        code, out, err = run(['track', path, '--primary', name, '--out', csv], capsys)
        assert code == 0, err
        assert 'speed' in out
        res = read_csv(csv)
        ok = (res['t_s'] > 0.2) & (res['t_s'] < truth.duration - 0.2)
        err = np.abs(res['o2_J8_rad_s2'][ok] / truth.amp(res['t_s'][ok], 'primary') - 1)
        assert err.max() < 0.01, (path, err.max())
        assert np.allclose(res['rpm'][ok], 2000.0, rtol=1e-3)


def test_teeth_from_a_gap_and_from_a_speed_channel(truth):
    e = truth.edges('primary', 60)[:600]            # 10 revolutions of a 60-tooth wheel
    drop = np.ones(len(e), dtype=bool)
    drop[(np.arange(len(e)) % 60) >= 58] = False     # 60-2: two teeth missing per turn
    gap = analog.gap_wheel(e[drop])
    assert gap is not None and gap[:2] == (58, 2)
    ch = formats.Channel('t', 'edges', 's', e[drop], source='x')
    t, w, f, info, _ = formats.channel_speed(ch)
    assert info['teeth'] == 60 and info['teeth_from'].startswith('gap')
    assert np.all(f == 0)
    ok = (t > e[70]) & (t < e[-70])
    np.testing.assert_allclose(w[ok], truth.theta(t[ok], 'primary')[1], rtol=2e-3)
    ts = np.arange(0, 2, 0.01)
    assert analog.teeth_from_speed(truth.edges('primary', 133), ts, truth.omega_m(ts)) == 133
    plain = formats.Channel('t', 'edges', 's', truth.edges('primary', 133)[:2000], source='x')
    with pytest.raises(SignalError, match='--teeth'):
        formats.channel_speed(plain)


def test_bad_inputs_get_one_line(dataset, tmp_path, capsys):
    from asammdf import MDF, Signal
    import pyuff
    mdf = dataset['mdf']
    out = str(tmp_path / 'x.csv')
    png = tmp_path / 'picture.mf4'
    png.write_bytes(b'\x89PNG\r\n\x1a\n' + bytes(100))
    odd = str(tmp_path / 'odd.mf4')
    m = MDF(version='4.10')
    tt = np.arange(1000) / 1000.0
    m.append([Signal(np.ones(1000), tt, name='torque', unit='Nm')])
    m.append([Signal(np.ones(1000), np.sort(np.random.default_rng(1).random(1000)),
                     name='jittery', unit='rpm')])
    m.save(odd, overwrite=True)
    m.close()
    spec = str(tmp_path / 'spectrum.uff')
    pyuff.UFF(spec).write_sets([pyuff.prepare_58(
        binary=0, id1='spectrum', func_type=2, rsp_node=1, rsp_dir=1, ref_node=0, ref_dir=0,
        abscissa_spacing=1, abscissa_min=0.0, abscissa_inc=1.0, abscissa_spec_data_type=18,
        abscissa_axis_units_lab='Hz', ordinate_spec_data_type=12,
        ordinate_axis_units_lab='V', orddenom_spec_data_type=0, z_axis_spec_data_type=0,
        data=np.ones(64), x=np.arange(64.0))], mode='add')
    trunc = tmp_path / 'truncated.mf4'
    trunc.write_bytes(open(mdf, 'rb').read(100000))
    trunc_uff = tmp_path / 'truncated.uff'
    trunc_uff.write_bytes(open(dataset['uff'], 'rb').read(300000))
    cases = [
        (['track', str(png), '--out', out], 'not an MDF, UFF or CSV'),
        (['track', str(trunc), '--primary', 'tacho_primary', '--out', out],
         'not a readable MDF file'),
        (['track', str(trunc_uff), '--primary', 'tacho_primary', '--out', out],
         'no complete UFF data set'),
        (['track', mdf, '--primary', 'tacho', '--out', out],
         "no channel 'tacho'; channels: tacho_primary, tacho_gearbox, engine_speed"),
        (['track', mdf, '--out', out], 'channels: tacho_primary'),
        (['track', odd, '--primary', 'torque', '--out', out], "unit 'Nm' cannot be converted"),
        (['track', odd, '--primary', 'jittery', '--out', out], 'no usable time base'),
        (['track', spec, '--primary', 'spectrum', '--out', out], 'no usable time base'),
        (['track', mdf, '--primary', 'tacho_primary', '--teeth-primary', '133', '--level', '7',
          '--out', out], 'no edges at trigger level 7'),
        (['track', mdf, '--primary', 'tacho_primary', '--out', out], '--teeth-primary'),
        (['import', mdf, '--primary', 'nope', '--out', str(tmp_path / 'b')],
         'channels: tacho_primary'),
        (['track', mdf, '--primary', 'tacho_primary', '--teeth-primary', '133', '--out',
          str(tmp_path / 'x.xlsx')], "unknown extension '.xlsx'"),
    ]
    for argv, expect in cases:
        code, _, err = run(argv, capsys)
        assert code == 2, (argv, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('dmf-cpva: error: '), err
        assert expect in lines[0], (expect, lines[0])
        assert 'Traceback' not in err


def test_detect_format_by_content(dataset, tmp_path):
    renamed = tmp_path / 'recording.dat'
    renamed.write_bytes(open(dataset['uff'], 'rb').read(4096))
    assert formats.detect_format(str(renamed)) == 'uff'
    assert formats.detect_format(dataset['mdf']) == 'mdf'
    csv = tmp_path / 'edges.txt'
    csv.write_text('t_s\n0.1\n0.2\n')
    assert formats.detect_format(str(csv)) == 'csv'


def test_tacho_chain_is_the_simulators(truth):
    """The edges of an analog channel go through the same reconstruct_speed as the simulated
    pickups: tracking the exact edges and the found ones agrees within the noise."""
    e = truth.edges('primary', 133)
    t, v = truth.voltage(e)
    found = analog.find_edges(t, v)[0]
    a = reconstruct_speed(e, 133)
    b = reconstruct_speed(found[found > e[0] - 1e-5], 133)
    n = min(len(a[0]), len(b[0]))
    np.testing.assert_allclose(b[0][:n], a[0][:n])
    # per-tooth speed noise from 10 mV on the pulses: ~0.05 % rms at 2 kHz
    assert np.percentile(np.abs(b[1][:n] / a[1][:n] - 1), 99) < 2e-3


def test_pre_trigger_recording_imports_on_a_shifted_time_line(tmp_path, capsys):
    """A triggered DAQ's recording whose time line starts before the trigger (t < 0): the bag
    starts at 0 and keeps the shift (custom_data time_offset_s); tracking the bag gives the
    estimates on the source's own times, as tracking the file does, and its MDF export keeps
    the source's header start."""
    import datetime as dt

    from asammdf import MDF, Signal
    truth = vd.Truth(rpm0=2000.0, rpm1=2000.0, t0=2.5, t_ramp=0.0, t1=0.0)
    t = np.arange(int(truth.duration * 2000)) / 2000.0
    w = truth.theta(t, 'primary')[1]
    start = dt.datetime(2026, 5, 4, 10, 11, 12, tzinfo=dt.timezone.utc)
    src = str(tmp_path / 'pretrigger.mf4')
    mdf = MDF(version='4.10')
    mdf.header.start_time = start
    mdf.append([Signal(samples=w * 60 / (2 * math.pi), timestamps=t - 1.0, name='n',
                       unit='rpm')])
    mdf.save(src, overwrite=True)
    mdf.close()
    direct, bag, via_bag = (str(tmp_path / n) for n in ('direct.csv', 'bag', 'bag.csv'))
    code, _, err = run(['track', src, '--primary', 'n', '--out', direct], capsys)
    assert code == 0, err
    code, out, err = run(['import', src, '--primary', 'n', '--out', bag], capsys)
    assert code == 0, err
    assert 'pre-trigger' in out and 'time_offset_s = -1' in out
    with BagReader(bag) as r:
        assert r.custom_data['time_offset_s'] == '-1'
        first = next(r.messages(['/dmf/speeds']))
        assert first[3] >= 0                        # the bag's log times start at 0 or later
        assert dt.datetime.fromisoformat(r.custom_data['start_time']) == start
    code, _, err = run(['track', bag, '--out', via_bag], capsys)
    assert code == 0, err
    a, b = read_csv(direct), read_csv(via_bag)
    assert a['t_s'][0] < 0 and b['t_s'][0] < 0      # on the source's time line, both
    common, ia, ib = np.intersect1d(np.round(a['t_s'], 6), np.round(b['t_s'], 6),
                                    return_indices=True)
    assert len(common) > 0.95 * len(b)
    ia, ib = ia[:-3], ib[:-3]                        # the bag holds whole batches only
    np.testing.assert_allclose(b['o2_J8_rad_s2'][ib], a['o2_J8_rad_s2'][ia], rtol=1e-9)
    mf4 = str(tmp_path / 'o2.mf4')
    code, _, err = run(['track', bag, '--out', mf4], capsys)
    assert code == 0, err
    with MDF(mf4) as m:
        assert m.header.start_time == start
        assert m.get('rpm').timestamps[0] < 0


def _speeds_bag(path, log_offset_ns):
    """A /dmf/speeds bag of a steady 2000 rpm (1 s), its log times the samples' own plus
    ``log_offset_ns`` (0: recorded on simulation time; a calendar time: on the system clock)."""
    from dmf_cpva_ros import topics as tp
    from dmf_cpva_ros.bag.writer import BagWriter
    t = np.arange(2000) / 2000.0
    w = np.full(t.size, 2000 * math.pi / 30) + 20 * np.sin(2 * 2000 * math.pi / 30 * t)
    zero = np.zeros(t.size, dtype=np.int64)
    with BagWriter(path) as bag:
        bag.add_topic(tp.SPEEDS, tp.FLOAT_ARRAY)
        for i in range(0, t.size, 100):
            s = slice(i, i + 100)
            bag.write(tp.SPEEDS, tp.pack_speeds(t[s], w[s], w[s], zero[s], zero[s]),
                      int(round(t[i + 99] * 1e9)) + 500_000 + log_offset_ns)
    return path


def test_mdf_export_header_is_the_recordings_start_or_the_epoch(tmp_path, capsys):
    """The header of an MDF export: for a bag on the system clock the wall time of its samples'
    t = 0 (its log times less the samples' times), for one on simulation time (no calendar
    start known) the epoch - never the moment of the export."""
    import datetime as dt

    from asammdf import MDF
    wall = dt.datetime(2026, 12, 23, 8, 0, 0, tzinfo=dt.timezone.utc)
    cases = {'wall': (int(wall.timestamp()) * 1_000_000_000, wall),
             'sim': (0, dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc))}
    for name, (offset, want) in cases.items():
        bag = _speeds_bag(str(tmp_path / name), offset)
        mf4 = str(tmp_path / f'{name}.mf4')
        code, _, err = run(['track', bag, '--out', mf4], capsys)
        assert code == 0, err
        with MDF(mf4) as m:
            got = m.header.start_time
        assert abs((got - want).total_seconds()) < 2e-3, (name, got)

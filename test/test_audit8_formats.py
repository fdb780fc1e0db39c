"""Measurement files as other tools write them (audit 8): MDF 3.30 / 4.10 / 4.20 the way DAQ
systems store channels (raw integers with conversions, big-endian, compressed blocks, a
master in ms, invalidation bits, a clock that does not start at 0), UFF 58 / 58b written by
hand in the forms LMS / Siemens / m+p produce (single precision, big-endian, uneven
abscissa, CRLF, padded ID lines, spectra), and our exports read back by asammdf, pyuff and
numpy.  The truth: a steady 1500 rpm speed with an exact 2nd order of the angular
acceleration (speed W + A / (2 W) sin(2 W t + phi): A = 1000 rad/s^2)."""
import math
import os
import struct

import numpy as np
import pytest
from test_audit7_inputs import read_csv, run  # noqa: E402 - the suite's CLI helpers

from dmf_cpva_ros.errors import DmfCpvaError
from dmf_cpva_ros.formats import export

W0 = 1500.0 * math.pi / 30.0
AMP = 1000.0
FS = 1000.0
DURATION = 3.0


def rpm_of(t, amp=AMP, phi=0.3):
    return (W0 + amp / (2 * W0) * np.sin(2 * W0 * (t - t[0]) + phi)) * 30.0 / math.pi




def tracked(path, channel, capsys, tmp_path, extra=(), amp=AMP):
    """track PATH --primary CHANNEL: the clean estimates meet the exact amplitude."""
    out = str(tmp_path / 'o.csv')
    code, _, err = run(['track', path, '--primary', channel, '--out', out] + list(extra),
                       capsys)
    assert code == 0, (channel, err)
    res = read_csv(out)
    t = res['t_s']
    inner = (t > t[0] + 0.3) & (t < t[-1] - 0.3)
    ok = inner & (res['flags'] == 0)
    assert ok.sum() > 0.8 * inner.sum() and ok.sum() > 150
    np.testing.assert_allclose(res['o2_J8_rad_s2'][ok], amp, rtol=2e-3, err_msg=channel)
    np.testing.assert_allclose(res['rpm'][ok], 1500.0, rtol=1e-3)
    return res


def one_line_error(argv, capsys, expect):
    code, _, err = run(argv, capsys)
    assert code == 2, (argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('dmf-cpva: error: '), err
    assert 'Traceback' not in err
    for e in ([expect] if isinstance(expect, str) else expect):
        assert e in lines[0], (e, lines[0])
    return lines[0]


def save(mdf, path, **kw):
    mdf.save(path, overwrite=True, **kw)
    mdf.close()
    return path


# -------------------------------------------------------------------------------------------
# MDF as DAQ systems write it
# -------------------------------------------------------------------------------------------
@pytest.mark.parametrize('version', ['3.30', '4.10', '4.20'])
def test_mdf_raw_integer_channels_with_conversions(version, tmp_path, capsys):
    """Integer raw values with a linear (offset) and a rational conversion, big-endian
    samples, a second group at another rate, a clock starting at 1234.5 s, deflate and
    transposed-deflate data blocks (MDF 4): each converted by asammdf to its physical speed."""
    from asammdf import MDF, Signal
    t = np.arange(0.0, DURATION, 1.0 / FS)
    n = rpm_of(t)
    m = MDF(version=version)
    m.append([Signal(np.round(n / 0.125).astype(np.uint16), t, name='n_lin', unit='rpm',
                     conversion={'a': 0.125, 'b': 0.0}),
              Signal(np.round((n - 1500.0) / 0.01).astype(np.int16), t, name='n_off',
                     unit='1/min', conversion={'a': 0.01, 'b': 1500.0}),
              Signal(np.round(n * 4).astype(np.uint16), t, name='n_rat', unit='rpm',
                     conversion={'P1': 0, 'P2': 1, 'P3': 0, 'P4': 0, 'P5': 0, 'P6': 4}),
              Signal(np.round(n / 0.125).astype('>u2'), t, name='n_be', unit='rev/min',
                     conversion={'a': 0.125, 'b': 0.0})])
    t2 = 1234.5 + np.arange(0.0, DURATION, 1.0 / 2000.0)
    m.append([Signal((rpm_of(t2) * math.pi / 30.0).astype(np.float32), t2, name='w_can',
                     unit='rad/s')])
    ext = '.mdf' if version.startswith('3') else '.mf4'
    paths = [save(m, str(tmp_path / f'daq{ext}'))]
    if not version.startswith('3'):
        for comp in (1, 2):
            src = MDF(paths[0])
            paths.append(save(src, str(tmp_path / f'daq_c{comp}{ext}'), compression=comp))
    for name in ('n_lin', 'n_off', 'n_rat', 'n_be'):
        tracked(paths[0], name, capsys, tmp_path)
    for path in paths[1:]:                       # the same records, compressed
        tracked(path, 'n_off', capsys, tmp_path)
    res = tracked(paths[-1], 'w_can', capsys, tmp_path)
    assert res['t_s'][0] > 1234.5                    # the recording's own clock


def test_mdf_status_channel_is_not_taken_for_a_speed(tmp_path, capsys):
    """A status channel with a value-to-text conversion (and the unit of the signal it
    qualifies, as DBC files do) was refused as 'not a numeric 1-D signal (dtype |S3 ...)';
    now it says what it is."""
    from asammdf import MDF, Signal
    t = np.arange(0.0, DURATION, 1.0 / FS)
    m = MDF(version='4.10')
    m.append([Signal(rpm_of(t), t, name='EngSpd', unit='rpm'),
              Signal((np.arange(len(t)) % 3).astype(np.uint8), t, name='EngSpd_Stat',
                     unit='rpm', conversion={'val_0': 0, 'text_0': b'ok', 'val_1': 1,
                                             'text_1': b'init', 'val_2': 2, 'text_2': b'err',
                                             'default': b'?'})])
    path = save(m, str(tmp_path / 'status.mf4'))
    one_line_error(['track', path, '--primary', 'EngSpd_Stat', '--out',
                    str(tmp_path / 'o.csv')], capsys,
                   ["channel 'EngSpd_Stat' holds text values", 'value-to-text', 'status.mf4'])
    tracked(path, 'EngSpd', capsys, tmp_path)


def _mdf_with_master(path, t, n, unit=None, sync=None, virtual=None):
    from asammdf import MDF, Signal
    from asammdf.blocks import v4_constants as v4c
    from asammdf.blocks.v4_blocks import ChannelConversion
    m = MDF(version='4.10')
    m.append([Signal(n, t, name='EngSpd', unit='rpm')])
    master = m.groups[0].channels[m.masters_db[0]]
    if unit is not None:
        master.unit = unit
    if sync is not None:
        master.sync_type = sync
    if virtual is not None:                      # t = a * record index + b, no bytes stored
        master.channel_type = v4c.CHANNEL_TYPE_VIRTUAL_MASTER
        master.conversion = ChannelConversion(conversion_type=v4c.CONVERSION_TYPE_LIN,
                                              a=virtual[0], b=virtual[1])
    return save(m, path)


def test_mdf_time_master_in_ms_virtual_or_not_a_time(tmp_path, capsys):
    """A master channel in ms was read as seconds: a 1 kHz channel became 1 Hz and was
    refused as too slow for the order.  Now its unit converts it; a master that is an angle
    or a distance (sync type 2 / 3) is refused; a virtual master (time from the record
    index) is asammdf's own and works."""
    t = np.arange(0.0, DURATION, 1.0 / FS)
    ms = _mdf_with_master(str(tmp_path / 'ms.mf4'), t * 1000.0, rpm_of(t), unit='ms')
    tracked(ms, 'EngSpd', capsys, tmp_path)
    deg = _mdf_with_master(str(tmp_path / 'deg.mf4'), t * 9000.0, rpm_of(t), unit='deg',
                           sync=2)
    one_line_error(['track', deg, '--primary', 'EngSpd', '--out', str(tmp_path / 'o.csv')],
                   capsys, ["channel 'EngSpd' has no usable time base", 'is an angle',
                            "unit 'deg'"])
    virt = _mdf_with_master(str(tmp_path / 'virtual.mf4'), t, rpm_of(t),
                            virtual=(1.0 / FS, 5.0))
    res = tracked(virt, 'EngSpd', capsys, tmp_path)
    assert 5.0 < res['t_s'][0] < 5.1


def test_mdf_invalidation_bits(tmp_path, capsys):
    """Samples flagged invalid by the DAQ (MDF 4 invalidation bits: a CAN signal not
    received) were dropped by asammdf and refused as 'no usable time base (sample intervals
    0.001 .. 0.006 s ...)', or bridged by --lenient as a hole ('no signal').  Now they are
    named as invalid samples, and --lenient bridges them flagged 'bad input' (bit 2)."""
    from asammdf import MDF, Signal
    t = np.arange(0.0, DURATION, 1.0 / FS)
    n = rpm_of(t)
    bits = np.zeros(len(t), dtype=bool)
    bits[1000] = True
    bits[2000:2005] = True
    n[bits] = 0.0                                  # what a logger stores there
    m = MDF(version='4.10')
    m.append([Signal(n, t, name='EngSpd', unit='rpm', invalidation_bits=bits)])
    path = save(m, str(tmp_path / 'invalid.mf4'))
    one_line_error(['track', path, '--primary', 'EngSpd', '--out', str(tmp_path / 'o.csv')],
                   capsys, ["channel 'EngSpd': sample 1000 (t = 1.000000 s) is marked invalid",
                            '6 invalid samples', '--lenient'])
    res = tracked(path, 'EngSpd', capsys, tmp_path, extra=['--lenient'])
    flags = res['flags'].astype(int)
    assert np.all(np.isin(flags, (0, 4)))
    dist = np.minimum(np.abs(res['t_s'] - 1.0), np.abs(res['t_s'] - 2.002))
    window = 2 * 60.0 / 1500.0                  # 2 revolutions: 80 ms, centred
    assert np.all(flags[dist < 0.3 * window] == 4)
    assert not np.any(flags[dist > window])


def _bad_recording(form, tmp_path):
    """A 2 kHz speed recording with bad samples at 1.0 s and 2.0 s, as each format holds
    them: MDF 4 invalidation bits, blank CSV cells, NaN in a UFF 58b record, or (csv-hole)
    samples missing from the time stamps.  -> (path, channel, what strict refuses, bit)."""
    fs = 2000.0
    t = np.arange(0.0, DURATION, 1.0 / fs)
    n = rpm_of(t)
    bad = np.zeros(len(t), dtype=bool)
    bad[2000] = True
    bad[4000:4004] = True
    if form == 'mdf-invalidation-bits':
        from asammdf import MDF, Signal
        n[bad] = 0.0
        m = MDF(version='4.10')
        m.append([Signal(n, t, name='EngSpd', unit='rpm', invalidation_bits=bad)])
        return (save(m, str(tmp_path / 'invalid.mf4')), 'EngSpd',
                'sample 2000 (t = 1.000000 s) is marked invalid', 4)
    if form == 'uff-nan':
        n[bad] = np.nan
        path = tmp_path / 'nan.uff'
        path.write_bytes(uff58(t, n, binary='<'))
        return str(path), 'EngSpd', 'non-finite value at sample 2000 (t = 1.000000 s)', 4
    w = n * math.pi / 30.0
    lines = ['t_s,omega_rad_s']
    for k in range(len(t)):
        if bad[k] and form == 'csv-hole':
            continue                                # dropped: a hole in the time stamps
        lines.append(f'{t[k]:.6f},' + ('' if bad[k] else f'{w[k]:.9f}'))
    path = tmp_path / f'{form}.csv'
    path.write_text('\n'.join(lines) + '\n')
    if form == 'csv-hole':
        return str(path), None, 'expected uniform sampling', 2
    return str(path), None, 'non-finite value at sample 2000 (t = 1.000000 s)', 4


@pytest.mark.parametrize('form', ['mdf-invalidation-bits', 'csv-blank', 'uff-nan',
                                  'csv-hole'])
def test_import_lenient_bridges_bad_samples_as_track_does(form, tmp_path, capsys):
    """import had no --lenient: a recording with invalid samples, blank cells, NaN or
    dropped samples was refused with "track --lenient bridges it", a flag import did not
    have (and a blank CSV cell was "a value is not a number").  Now import refuses naming
    its own --lenient, and import --lenient writes the bag with the bad stretches bridged
    and flagged in the flags rows (bit 2 bad input, bit 1 no signal), as track flags them;
    tracking the bag flags the estimates around them and keeps the exact amplitude
    elsewhere."""
    from dmf_cpva_ros.bag.reader import read_speed_topic
    path, channel, refusal, bit = _bad_recording(form, tmp_path)
    pick = ['--primary', channel] if channel else []
    bag = str(tmp_path / 'bag')
    line = one_line_error(['import', path, '--out', bag] + pick, capsys,
                          [refusal, 'import --lenient bridges it, flagging the samples'])
    assert 'track --lenient' not in line and not os.path.exists(bag)
    code, text, err = run(['import', path, '--out', bag, '--lenient'] + pick, capsys)
    assert code == 0, err
    assert 'bridged (--lenient)' in text, text
    t, w, flags = read_speed_topic(bag, '/dmf/speeds')
    assert np.all(np.isfinite(w)) and len(t) == 6000
    flagged = flags != 0
    assert np.all(np.isin(flags, (0, bit)))
    near = (np.abs(t - 1.0) < 0.01) | (np.abs(t - 2.0) < 0.01)
    assert flagged[(np.abs(t - 1.0) < 5e-4) | (np.abs(t - 2.0015) < 5e-4)].all()
    assert not flagged[~near].any()
    np.testing.assert_allclose(w[~near], rpm_of(t)[~near] * math.pi / 30.0, rtol=1e-7)
    # track's own refusal names track's flag; the bag it imported is tracked as is
    one_line_error(['track', path, '--out', str(tmp_path / 'x.csv')] + pick, capsys,
                   'track --lenient' if channel else '--lenient tracks through')
    out = str(tmp_path / 'o.csv')
    code, _, err = run(['track', bag, '--out', out], capsys)
    assert code == 0, err
    res = read_csv(out)
    window = 2 * 60.0 / 1500.0                  # 2 revolutions: 80 ms, centred
    dist = np.minimum(np.abs(res['t_s'] - 1.0), np.abs(res['t_s'] - 2.0))
    assert np.all(res['flags'][dist < 0.3 * window] != 0)
    inner = (res['t_s'] > 0.3) & (res['t_s'] < DURATION - 0.3) & (dist > window)
    assert not np.any(res['flags'][inner])
    np.testing.assert_allclose(res['o2_J8_rad_s2'][inner], AMP, rtol=2e-3)


def test_a_clock_that_does_not_start_at_zero_keeps_its_resolution(tmp_path, capsys):
    """A logger's clock at 1e5 s (a day since power-up): the CSV wrote t_s to 9 significant
    digits, 100000.042, a millisecond, while the estimates are 0.5 ms apart on the 2 kHz
    grid.  Now the CSV times equal the MDF4 ones (binary doubles)."""
    from asammdf import MDF, Signal
    t = 1e5 + np.arange(0.0, DURATION, 1.0 / FS)
    m = MDF(version='4.10')
    m.append([Signal(rpm_of(t), t, name='EngSpd', unit='rpm')])
    path = save(m, str(tmp_path / 'clock.mf4'))
    res = tracked(path, 'EngSpd', capsys, tmp_path)
    mf4 = str(tmp_path / 'o.mf4')
    code, _, err = run(['track', path, '--primary', 'EngSpd', '--out', mf4], capsys)
    assert code == 0, err
    with MDF(mf4) as out:
        ref = out.get('rpm').timestamps
    assert len(ref) == len(res) and np.all(np.diff(res['t_s']) > 0)
    np.testing.assert_array_equal(res['t_s'], ref)
    np.testing.assert_allclose(ref * 2000.0, np.round(ref * 2000.0), atol=1e-4)


# -------------------------------------------------------------------------------------------
# UFF as other tools write it (by hand, to the UFF 58 / 58b layout)
# -------------------------------------------------------------------------------------------
def uff58(x, y, id1='EngSpd', unit='rpm', func=1, x_type=17, x_unit='s', even=True,
          single=False, binary=None, eol='\n', pad=True):
    """One type-58 record as bytes: ``binary`` None (ASCII), '<' or '>' (58b byte order)."""
    ord_type = 2 if single else 4
    n = len(y)
    lines = ['    -1']
    nbytes = n * (4 if single else 8) * (1 if even else 2)
    if binary:
        lines.append('    58b%6i%6i%12i%12i%6i%6i%12i%12i' % (
            1 if binary == '<' else 2, 2, 11, nbytes, 0, 0, 0, 0))
    else:
        lines.append('    58')
    idl = (lambda s: f'{s:<80}') if pad else (lambda s: s)
    lines += [idl(id1), idl('hand-written, as other tools do'), idl('17-Dec-26 11:00:00'),
              idl('NONE'), idl('NONE')]
    lines.append('%5i%10i%5i%10i %-10s%10i%4i %-10s%10i%4i' % (
        func, 1, 1, 0, 'EngSpd', 1, 1, 'NONE', 0, 0))
    lines.append('%10i%10i%10i%13.5E%13.5E%13.5E' % (
        ord_type, n, 1 if even else 0, x[0] if even else 0.0,
        (x[1] - x[0]) if even else 0.0, 0.0))
    lines.append('%10i%5i%5i%5i %-20s %-20s' % (x_type, 0, 0, 1 if x_unit == 's' else 0,
                                                 'Time' if x_type == 17 else 'NONE', x_unit))
    lines.append('%10i%5i%5i%5i %-20s %-20s' % (0, 0, 0, 0, 'Speed', unit))
    lines.append('%10i%5i%5i%5i %-20s %-20s' % (0, 0, 0, 0, 'NONE', ''))
    lines.append('%10i%5i%5i%5i %-20s %-20s' % (0, 0, 0, 0, 'NONE', ''))
    head = (eol.join(lines) + eol).encode()
    vals = np.asarray(y, float) if even else np.column_stack([x, y]).ravel()
    if binary:
        body = struct.pack(f'{binary}{len(vals)}{"f" if single else "d"}', *vals)
        body += eol.encode()
    elif single:
        rows = [vals[k:k + 6] for k in range(0, len(vals), 6)]
        body = ''.join(''.join('%13.5E' % v for v in r) + eol for r in rows).encode()
    elif even:
        rows = [vals[k:k + 4] for k in range(0, len(vals), 4)]
        body = ''.join(''.join('%20.12E' % v for v in r) + eol for r in rows).encode()
    else:
        rows = [vals[k:k + 4] for k in range(0, len(vals), 4)]
        body = ''.join(''.join(('%13.5E' if j % 2 == 0 else '%20.12E') % v
                               for j, v in enumerate(r)) + eol for r in rows).encode()
    return head + body + f'    -1{eol}'.encode()


UFF_FORMS = {
    'ascii single even RPM': dict(single=True, unit='RPM'),
    'ascii single uneven rev/min': dict(single=True, even=False, unit='rev/min'),
    'ascii double uneven CRLF unpadded': dict(even=False, eol='\r\n', pad=False, unit='1/min'),
    'ascii double even rad/s': dict(unit='rad/s'),
    '58b single even big-endian': dict(single=True, binary='>'),
    '58b double uneven little-endian': dict(even=False, binary='<', unit='RPM'),
    '58b double even big-endian CRLF': dict(binary='>', eol='\r\n'),
}


@pytest.mark.parametrize('form', sorted(UFF_FORMS))
def test_uff_forms_other_tools_write(form, tmp_path, capsys):
    kw = UFF_FORMS[form]
    t = np.arange(0.0, DURATION, 1.0 / FS)
    y = rpm_of(t) * (math.pi / 30.0 if kw.get('unit') == 'rad/s' else 1.0)
    path = tmp_path / 'hand.unv'
    path.write_bytes(uff58(t, y, **kw))
    tracked(str(path), 'EngSpd', capsys, tmp_path)


def test_uff_with_the_header_records_test_systems_write(tmp_path, capsys):
    """An export as LMS Test.Lab writes it: a 151 header, 164 units, and a 1858 qualifier
    record before each 58; the primary in 58b, the gearbox in ASCII 58 (1500 rpm, 200)."""
    t = np.arange(0.0, DURATION, 1.0 / FS)
    h151 = (b'    -1\n   151\nrunup\nNONE\nTest.Lab\n17-Dec-26 10:00:00\n17-Dec-26 10:00:00\n'
            b'17-Dec-26 10:00:00\n    -1\n')
    h164 = (b'    -1\n   164\n         1SI - mks (Newton)       2\n  1.0e+00  1.0e+00  1.0e+00\n'
            b'  2.7315e+02\n    -1\n')
    h1858 = (b'    -1\n  1858\n' + b'         1         1         0         0         0'
             b'         0\n' + b'         0         0         0         0\n' * 2
             + b'  0.00000e+00' * 6 + b'\n' + b'  0.00000e+00' * 6 + b'\n' + b'NONE\n' * 6
             + b'    -1\n')
    path = tmp_path / 'testlab.uff'
    path.write_bytes(h151 + h164 + h1858 + uff58(t, rpm_of(t), binary='<') + h1858
                     + uff58(t, rpm_of(t, amp=200.0, phi=1.0), id1='GbxSpd', unit='RPM'))
    res = tracked(str(path), 'EngSpd', capsys, tmp_path, extra=['--gearbox', 'GbxSpd'])
    ok = res['flags'] == 0
    np.testing.assert_allclose(res['o2_J10_rad_s2'][ok][20:-20], 200.0, rtol=2e-3)


def test_uff_spectra_and_other_functions_are_refused(tmp_path, capsys):
    """A spectrum (function type 12) whose abscissa says neither 'frequency' nor 'Hz' (data
    type 0, blank unit, as some exports write it) was tracked as if it were a time signal;
    an FRF, a PSD likewise.  Now the function type is checked and named."""
    f = np.arange(0.0, 400.0, 0.5)
    for func, what in ((12, 'a spectrum'), (4, 'a frequency response function'),
                       (9, 'a power spectral density')):
        path = tmp_path / f'func{func}.uff'
        path.write_bytes(uff58(f, np.abs(np.sin(f)) + 1.0, id1='acc_x', unit='rpm', func=func,
                               x_type=0, x_unit=''))
        one_line_error(['track', str(path), '--primary', 'acc_x', '--out',
                        str(tmp_path / 'o.csv')], capsys,
                       [f"channel 'acc_x' is {what} (UFF 58 function type {func})",
                        'expected function type 1 (time response)'])
    t = np.arange(0.0, DURATION, 1.0 / FS)
    for unit in ('Hz', 'm/s^2'):
        path = tmp_path / 'unit.uff'
        path.write_bytes(uff58(t, rpm_of(t), unit=unit))
        one_line_error(['track', str(path), '--primary', 'EngSpd', '--out',
                        str(tmp_path / 'o.csv')], capsys, f'unit {unit!r} cannot be converted')


def test_uff_records_with_the_same_name(tmp_path, capsys):
    """Two records with the same ID line 1 (two runs of one channel): --primary took the
    first without a word.  Now refused listing NAME@RECORD; each picks its own record."""
    t = np.arange(0.0, DURATION, 1.0 / FS)
    path = tmp_path / 'runs.uff'
    path.write_bytes(uff58(t, rpm_of(t), binary='<') + uff58(t, rpm_of(t, amp=200.0)))
    one_line_error(['track', str(path), '--primary', 'EngSpd', '--out',
                    str(tmp_path / 'o.csv')], capsys,
                   "channel 'EngSpd' is in 2 records; choose one of EngSpd@0, EngSpd@1")
    tracked(str(path), 'EngSpd@0', capsys, tmp_path)
    tracked(str(path), 'EngSpd@1', capsys, tmp_path, amp=200.0)


# -------------------------------------------------------------------------------------------
# our outputs read back by independent readers
# -------------------------------------------------------------------------------------------
def _results_with_gaps():
    t = 0.25 + np.arange(40) * 0.01
    rpm = np.linspace(1000.0, 1400.0, 40)
    o8 = 800.0 + rpm / 10.0
    o10 = 0.25 * o8
    o8[[5, 6]] = np.nan                       # no estimate there (no signal)
    o10[[5, 6]] = np.nan
    flags = np.zeros(40)
    flags[[5, 6]] = 2
    att = 100.0 * (1.0 - o10 / o8)
    return export.make_results({'t_s': t, 'rpm': rpm, 'flags': flags,
                                'overall_J8_rad_s2': o8 * 1.3, 'overall_J10_rad_s2': o10 * 1.3,
                                'o2_J8_rad_s2': o8, 'o2_J10_rad_s2': o10,
                                'o2_attenuation_pct': att}, {'source': '/x/run.mf4'})


def test_exports_read_back_by_asammdf_pyuff_and_numpy(tmp_path):
    """UFF: the estimates without a value were written as 0.0 rad/s^2 (np.nan_to_num), a
    plausible amplitude in another tool; now left out of the uneven-abscissa record.  MDF4
    and CSV keep them as NaN.  Units, function types, abscissae, master and comments as
    docs/measurement_formats.md says."""
    from asammdf import MDF
    import pyuff
    res = _results_with_gaps()
    t, o8 = res.columns['t_s'], res.columns['o2_J8_rad_s2']
    good = np.isfinite(o8)
    paths = {fmt: str(tmp_path / f'o2.{fmt}') for fmt in ('uff', 'mf4', 'csv')}
    for p in paths.values():
        export.write(p, res)
    sets = {s['id1'].strip(): s for s in pyuff.UFF(paths['uff']).read_sets()}
    s = sets['o2_J8_rad_s2 vs time']
    assert s['func_type'] == 1 and s['abscissa_spec_data_type'] == 17
    assert s['abscissa_spacing'] == 0 and s['ordinate_spec_data_type'] == 12
    assert s['abscissa_axis_units_lab'].strip() == 's'
    assert s['ordinate_axis_units_lab'].strip() == 'rad/s^2'
    np.testing.assert_array_equal(s['x'], t[good])
    np.testing.assert_array_equal(s['data'], o8[good])
    cut = sets['o2_J8_rad_s2 vs rpm']
    assert cut['func_type'] == 0 and cut['abscissa_spec_data_type'] == 19
    assert cut['abscissa_axis_units_lab'].strip() == 'rpm'
    np.testing.assert_array_equal(cut['x'], res.columns['rpm'][good])
    assert sets['rpm vs time']['ordinate_axis_units_lab'].strip() == 'rpm'
    assert sets['o2_attenuation_pct vs time']['ordinate_axis_units_lab'].strip() == '%'
    assert len(sets['flags vs time']['data']) == res.n
    assert all(np.all(np.isfinite(v['data'])) for v in sets.values())
    with MDF(paths['mf4']) as m:
        assert m.version == '4.10'
        master = m.groups[0].channels[m.masters_db[0]]
        assert master.name == 'time' and m.get_channel_unit('time', 0) == 's'
        for name in res.columns:
            if name == 't_s':
                continue
            sig = m.get(name)
            assert sig.unit == res.units[name] and sig.comment
            np.testing.assert_array_equal(sig.timestamps, t)
            np.testing.assert_array_equal(sig.samples, res.columns[name])   # NaN where NaN
    csv = read_csv(paths['csv'])
    assert csv.dtype.names == tuple(res.columns)
    for name in res.columns:
        np.testing.assert_allclose(csv[name], res.columns[name], rtol=1e-8, equal_nan=True)
    np.testing.assert_array_equal(csv['t_s'], t)


def test_out_mdf_is_written_where_asked(tmp_path):
    """--out o2.mdf wrote o2.mf4 (asammdf names a 4.x file .mf4 whatever it is given) and
    said it wrote o2.mdf.  Now .mdf is written there, as MDF 3.30 (the version tools expect
    of that extension), with the units, comments and NaN of the MDF4."""
    from asammdf import MDF
    res = _results_with_gaps()
    path = str(tmp_path / 'o2.mdf')
    export.write(path, res)
    assert os.listdir(tmp_path) == ['o2.mdf']
    with MDF(path) as m:
        assert m.version == '3.30'
        assert m.get_channel_unit(m.groups[0].channels[m.masters_db[0]].name, 0) == 's'
        for name in res.columns:
            if name != 't_s':
                sig = m.get(name)
                assert sig.unit == res.units[name] and sig.comment
                np.testing.assert_array_equal(sig.timestamps, res.columns['t_s'])
                np.testing.assert_array_equal(sig.samples, res.columns[name])


def test_a_failed_write_leaves_no_output(tmp_path, monkeypatch):
    """pyuff writes a record's header, then fails on its data (a value it cannot format, a
    full disk): the half-written file stayed at --out looking like a result.  Now the result
    is written under a temporary name and renamed when complete."""
    import pyuff
    res = _results_with_gaps()

    def broken(self, sets, mode='add', force_double=True):
        with open(self._filename, 'w') as fh:
            fh.write('    -1\n    58\nrpm vs time\n')
        raise Exception('Error writing data-set #58')

    monkeypatch.setattr(pyuff.UFF, 'write_sets', broken)
    out = tmp_path / 'o2.uff'
    with pytest.raises(DmfCpvaError, match='writing UFF failed'):
        export.write(str(out), res)
    assert os.listdir(tmp_path) == []


# -------------------------------------------------------------------------------------------
# bad input
# -------------------------------------------------------------------------------------------
def test_bad_channels_and_truncated_files_get_one_line(tmp_path, capsys):
    from asammdf import MDF, Signal
    t = np.arange(0.0, DURATION, 1.0 / FS)
    m = MDF(version='4.10')
    m.append([Signal(rpm_of(t), t, name='EngSpd', unit='rpm'),
              Signal(np.full(len(t), np.nan), t, name='nan_spd', unit='rpm')])
    m.append([Signal(np.array([1500.0]), np.array([0.0]), name='one', unit='rpm')])
    m.append([Signal(np.array([], float), np.array([], float), name='empty', unit='rpm')])
    path = save(m, str(tmp_path / 'bad.mf4'), compression=2)
    out = tmp_path / 'o.csv'
    for extra in ([], ['--lenient']):
        one_line_error(['track', path, '--primary', 'nan_spd', '--out', str(out)] + extra,
                       capsys, ['bad.mf4', "channel 'nan_spd': non-finite value at sample 0"])
    one_line_error(['track', path, '--primary', 'one', '--out', str(out)], capsys,
                   ['bad.mf4', "channel 'one' has 1 sample; a sampled signal needs at least 8"])
    one_line_error(['import', path, '--primary', 'empty', '--out', str(tmp_path / 'bag')],
                   capsys, ["channel 'empty' has 0 samples"])
    data = open(path, 'rb').read()
    for cut in (64, 1000, len(data) // 2, len(data) - 10):
        (tmp_path / 'cut.mf4').write_bytes(data[:cut])
        one_line_error(['track', str(tmp_path / 'cut.mf4'), '--primary', 'EngSpd', '--out',
                        str(out)], capsys, ['cut.mf4', 'not a readable MDF file'])
    rec = uff58(t, rpm_of(t), binary='<')
    for cut in (300, len(rec) // 2, len(rec) - 8):
        (tmp_path / 'cut.uff').write_bytes(rec[:cut])
        one_line_error(['track', str(tmp_path / 'cut.uff'), '--primary', 'EngSpd', '--out',
                        str(out)], capsys, ['cut.uff', 'no complete UFF data set'])
    assert not out.exists() and not (tmp_path / 'bag').exists()


@pytest.mark.parametrize('binary', ['<', None])
def test_uff_cut_in_its_last_record_says_so(binary, tmp_path, capsys):
    """A UFF file cut inside its second record: pyuff drops the incomplete set silently, and
    the answer was "no channel 'GbxSpd'; channels: EngSpd", as if the name were wrong.  Now
    the line says the channel's record is incomplete (the file truncated); a name not in the
    file still lists the channels, noting the incomplete set; the complete record reads."""
    t = np.arange(0.0, DURATION, 1.0 / FS)
    first = uff58(t, rpm_of(t), binary=binary)
    second = uff58(t, rpm_of(t, amp=200.0), id1='GbxSpd', binary=binary)
    out = tmp_path / 'o.csv'
    path = tmp_path / 'cut.uff'
    for cut in (len(second) // 2, 1200, len(second) - 8):
        path.write_bytes(first + second[:cut])
        one_line_error(['track', str(path), '--primary', 'EngSpd', '--gearbox', 'GbxSpd',
                        '--out', str(out)], capsys,
                       ["channel 'GbxSpd' is in the last data set, which is incomplete",
                        'truncated', 'complete channels: EngSpd'])
        one_line_error(['import', str(path), '--primary', 'EngSpd', '--gearbox', 'GbxSpd',
                        '--out', str(tmp_path / 'bag')], capsys, 'which is incomplete')
        one_line_error(['track', str(path), '--primary', 'EngSpd', '--gearbox', 'nope',
                        '--out', str(out)], capsys,
                       ["no channel 'nope'; channels: EngSpd", 'incomplete data set'])
    assert not out.exists() and not (tmp_path / 'bag').exists()
    path.write_bytes(first + second)
    one_line_error(['track', str(path), '--primary', 'EngSpd', '--gearbox', 'nope',
                    '--out', str(out)], capsys, "no channel 'nope'; channels: EngSpd, GbxSpd")
    path.write_bytes(first + second[:1200])
    tracked(str(path), 'EngSpd', capsys, tmp_path)


def test_track_calibration_applies_to_every_output_format(tmp_path, capsys):
    """``track edges.csv --teeth 60 --calibration cal.csv --out o.mf4`` (or .uff) dropped the
    tooth calibration without a word (the recording path never read it): the .mf4 held the
    uncalibrated estimates, the .csv the calibrated ones.  Now every output carries the
    calibrated ones; where it cannot apply (a speed channel, a bag) it is refused."""
    from asammdf import MDF

    from vehicle_data import Truth
    truth = Truth(t0=1.0, t_ramp=2.0, t1=1.0)
    edges = truth.edges('primary', 60)
    src = tmp_path / 'edges.csv'
    src.write_text('t_s\n' + ''.join(f'{e:.9f}\n' for e in edges))
    rng = np.random.default_rng(1)
    pitch = 2 * np.pi / 60 * (1.0 + 0.01 * rng.standard_normal(60))
    pitch *= 2 * np.pi / pitch.sum()
    cal = tmp_path / 'cal.csv'
    cal.write_text('tooth,pitch_rad\n' + ''.join(f'{k},{p:.15f}\n' for k, p in enumerate(pitch)))
    base = ['track', str(src), '--teeth', '60']
    got = {}
    for name, extra in (('plain.csv', []), ('cal.csv', ['--calibration', str(cal)]),
                        ('cal.mf4', ['--calibration', str(cal)])):
        out = tmp_path / f'o_{name}'
        code, text, err = run(base + extra + ['--out', str(out)], capsys)
        assert code == 0, err
        if name.endswith('.csv'):
            got[name] = read_csv(str(out))['amplitude_rad_s2']
        else:
            assert 'tooth calibration' in text
            with MDF(str(out)) as m:
                got[name] = np.asarray(m.get('o2_J8_rad_s2').samples)
    assert len(got['cal.mf4']) == len(got['cal.csv'])
    np.testing.assert_allclose(got['cal.mf4'], got['cal.csv'], rtol=1e-5)
    assert np.median(np.abs(got['cal.csv'] / got['plain.csv'] - 1.0)) > 0.05
    speed = tmp_path / 'speed.mf4'
    t = np.arange(0.0, DURATION, 1.0 / FS)
    with MDF(version='4.10') as m:
        from asammdf import Signal
        m.append([Signal(rpm_of(t), t, name='EngSpd', unit='rpm')])
        save(m, str(speed))
    one_line_error(['track', str(speed), '--primary', 'EngSpd', '--teeth-primary', '60',
                    '--calibration', str(cal), '--out', str(tmp_path / 'o.csv')], capsys,
                   '--calibration applies to tooth edges; ')
    one_line_error(['track', os.path.join(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__))), 'bags', 'runup_dmf'), '--calibration', str(cal),
        '--out', str(tmp_path / 'o.uff')], capsys, 'is a bag of speeds')


def test_a_calibration_that_is_not_one_revolution_is_refused_naming_flag_and_file(tmp_path,
                                                                                   capsys):
    """A tooth calibration whose pitches do not sum to one revolution ended in the tacho's
    'pitches: need 60 positive tooth angles summing to 2 pi' (neither the flag nor the file);
    one whose sum is off by 0.002 % (a tool's rounding of its total) was refused the same
    way.  Now the first is refused naming --calibration, the file and the sum; the second is
    scaled onto 2 pi and tracks as the exact one does."""
    from vehicle_data import Truth
    edges = Truth(t0=1.0, t_ramp=2.0, t1=1.0).edges('primary', 60)
    src = tmp_path / 'edges.csv'
    src.write_text('t_s\n' + ''.join(f'{e:.9f}\n' for e in edges))
    rng = np.random.default_rng(2)
    pitch = 2 * np.pi / 60 * (1.0 + 0.01 * rng.standard_normal(60))
    pitch *= 2 * np.pi / pitch.sum()
    out = {}
    for name, values, fmt in (('exact', pitch, '.15f'), ('rounded', pitch * (1 + 2e-5), '.15f'),
                              ('short', pitch * 0.99, '.15f')):
        cal = tmp_path / f'{name}.csv'
        cal.write_text('tooth,pitch_rad\n' +
                       ''.join(f'{k},{p:{fmt}}\n' for k, p in enumerate(values)))
        argv = ['track', str(src), '--teeth', '60', '--calibration', str(cal),
                '--out', str(tmp_path / f'o_{name}.csv')]
        if name == 'short':
            one_line_error(argv, capsys, f'--calibration {cal}: the 60 pitches sum to ')
        else:
            code, _, err = run(argv, capsys)
            assert code == 0, err
            out[name] = read_csv(str(tmp_path / f'o_{name}.csv'))['amplitude_rad_s2']
    assert abs(np.sum(pitch * (1 + 2e-5)) - 2 * np.pi) > 1e-6     # the case the tacho refused
    np.testing.assert_allclose(out['rounded'], out['exact'], rtol=1e-9)


def test_an_import_too_short_for_a_batch_names_its_recording(tmp_path, capsys):
    """'59 speed samples; need at least one batch of 100' did not say of which file."""
    src = tmp_path / 'short.csv'
    t = np.arange(50) / 2000.0
    src.write_text('t_s,omega_rad_s\n' + ''.join(f'{a:.6f},100.0\n' for a in t))
    one_line_error(['import', str(src), '--out', str(tmp_path / 'bag')], capsys,
                   f'{src}: 50 speed samples; need at least one batch of 100')
    assert not os.path.exists(tmp_path / 'bag')


def test_import_of_tooth_edges_takes_teeth_as_track_does(tmp_path, capsys):
    """``track edges.csv --teeth 60`` tracked; ``import edges.csv --teeth 60`` was refused
    ('unrecognized arguments'), import taking only --teeth-primary: both now take --teeth,
    the same speeds in the bag either way."""
    from dmf_cpva_ros.bag.reader import read_speed_topic

    from vehicle_data import Truth
    edges = Truth(t0=1.0, t_ramp=2.0, t1=1.0).edges('primary', 60)
    src = tmp_path / 'edges.csv'
    src.write_text('t_s\n' + ''.join(f'{e:.9f}\n' for e in edges))
    speeds = {}
    for flag in ('--teeth', '--teeth-primary'):
        bag = str(tmp_path / flag.strip('-'))
        code, _, err = run(['import', str(src), flag, '60', '--out', bag], capsys)
        assert code == 0, err
        speeds[flag] = read_speed_topic(bag, '/dmf/speeds')[1]
    assert len(speeds['--teeth']) > 1000
    np.testing.assert_array_equal(speeds['--teeth'], speeds['--teeth-primary'])

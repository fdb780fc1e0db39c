"""Measurement files as DAQ and test-lab tools write them, beyond audit 8 (session 26): MDF
from asammdf's writer as a logger stores it (raw int16 / uint16 / int32 with linear, rational
and interpolating table conversions, float32, compressed blocks, groups at other rates or on
an angle master, INCA-style ``NAME\\SOURCE`` names, a master with a conversion or in int64
ns) and UFF 58 from pyuff's writer (ASCII and 58b, even and uneven, single and double, the
ordinate unit spellings, two shafts at different rates, records named by their response
node).  The truth: a run-up 1000 -> 3000 rpm in 6 s with an exact 2nd order of the angular
acceleration (speed W + A / (2 W) cos(2 Theta + phi), A = 1000 rad/s^2 on the primary, 250 on
the gearbox), tracked against A (0.5 %) and against the same signal in the project's CSV."""
import math

import numpy as np
import pytest
from test_audit7_inputs import read_csv, run  # noqa: E402 - the suite's CLI helpers
from test_audit8_formats import one_line_error, save  # noqa: E402

AMP, AMP_G = 1000.0, 250.0
W0, W1, T = 1000.0 * math.pi / 30.0, 3000.0 * math.pi / 30.0, 6.0
ALPHA = (W1 - W0) / T


def speed(t, amp=AMP, phi=0.3):
    """rad/s of the run-up; its acceleration's 2nd order is amp (to 1e-3: A alpha / 2 W^2)."""
    w = W0 + ALPHA * t
    theta = W0 * t + 0.5 * ALPHA * t * t
    return w + amp / (2.0 * w) * np.cos(2.0 * theta + phi)


def clean(res):
    t = res['t_s']
    return (res['flags'] == 0) & (t > t[0] + 0.3) & (t < t[-1] - 0.3)


def tracked(path, capsys, tmp_path, primary, gearbox=None):
    out = str(tmp_path / 'o.csv')
    argv = ['track', path, '--out', out, '--primary', primary]
    code, _, err = run(argv + (['--gearbox', gearbox] if gearbox else []), capsys)
    assert code == 0, (primary, err)
    res = read_csv(out)
    ok = clean(res)
    assert ok.sum() > 0.8 * len(ok)
    np.testing.assert_allclose(res['o2_J8_rad_s2'][ok], AMP, rtol=5e-3, err_msg=primary)
    rpm = (W0 + ALPHA * res['t_s'][ok]) * 30.0 / math.pi
    np.testing.assert_allclose(res['rpm'][ok], rpm, rtol=1e-3)
    if gearbox:
        np.testing.assert_allclose(res['o2_J10_rad_s2'][ok], AMP_G, rtol=5e-3)
    return res


@pytest.fixture(scope='module')
def csv_reference(tmp_path_factory):
    """track of the primary's signal in the project's own CSV (t_s,omega_rad_s)."""
    import contextlib
    import io

    from dmf_cpva_ros import cli
    d = tmp_path_factory.mktemp('ref')
    t = np.arange(0.0, T, 1.0 / 2000.0)
    np.savetxt(d / 'ref.csv', np.column_stack([t, speed(t)]), delimiter=',', fmt='%.12g',
               header='t_s,omega_rad_s', comments='')
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        assert cli.main(['track', str(d / 'ref.csv'), '--out', str(d / 'o.csv')]) == 0
    return read_csv(str(d / 'o.csv'))


def same_as_csv(res, ref, rtol):
    """The estimates of a file against those of the CSV of the same signal (interpolated to
    the file's estimate times: a quantised channel's windows fall a few us apart)."""
    ok_ref = clean(ref)
    ok = clean(res) & (res['t_s'] > ref['t_s'][ok_ref][0]) & (res['t_s'] <
                                                             ref['t_s'][ok_ref][-1])
    assert ok.sum() > 0.8 * ok_ref.sum()
    want = np.interp(res['t_s'][ok], ref['t_s'][ok_ref], ref['amplitude_rad_s2'][ok_ref])
    np.testing.assert_allclose(res['o2_J8_rad_s2'][ok], want, rtol=rtol)


# -------------------------------------------------------------------------------------------
# UFF from pyuff's writer
# -------------------------------------------------------------------------------------------
def uff_record(x, y, unit='rpm', even=True, binary=0, single=False, id1='EngSpd', node=1,
               direction=1, func=1, complex_=False, x_unit='s', x_type=17):
    import pyuff
    return pyuff.prepare_58(
        binary=binary, id1=id1, func_type=func, rsp_node=node, rsp_dir=direction, ref_node=0,
        ref_dir=0, ord_data_type=(5 if single else 6) if complex_ else (2 if single else 4),
        num_pts=len(y), abscissa_spacing=1 if even else 0, abscissa_min=float(x[0]),
        abscissa_inc=float(x[1] - x[0]), abscissa_spec_data_type=x_type,
        abscissa_axis_units_lab=x_unit, ordinate_spec_data_type=0, ordinate_axis_units_lab=unit,
        orddenom_spec_data_type=0, z_axis_spec_data_type=0, data=y, x=x)


def write_uff(path, records, force_double=True):
    import pyuff
    pyuff.UFF(str(path)).write_sets(records, mode='add', force_double=force_double)
    return str(path)


def test_uff_58b_whose_data_is_not_what_its_header_says(tmp_path, capsys):
    """pyuff's reader takes whatever the data block holds: a 58b record of doubles under a
    single-precision header (pyuff 2.5.8 writes 58b so with force_double=False) came back
    with twice its points, values made of half doubles and a time axis twice as long, and was
    refused for 'non-finite value at sample 394' (or tracked, where the halves were finite).
    Now the count is checked against the header's and the refusal says what does not fit."""
    t = np.arange(0.0, T, 1.0 / 2000.0)
    rpm = speed(t) * 30.0 / math.pi
    path = write_uff(tmp_path / 'single58b.uff', [uff_record(t, rpm, single=True, binary=1)],
                     force_double=False)
    one_line_error(['track', path, '--primary', 'EngSpd', '--out', str(tmp_path / 'o.csv')],
                   capsys, ['single58b.uff', "channel 'EngSpd'", f'holds {2 * len(t)} values '
                            f'where its header says {len(t)} points', 'single precision',
                            'doubles under a single-precision header'])
    one_line_error(['import', path, '--primary', 'EngSpd', '--out', str(tmp_path / 'bag')],
                   capsys, ['single58b.uff', 'header says'])
    # the ASCII single-precision record pyuff writes is what its header says, and right
    ascii_ = write_uff(tmp_path / 'single.uff', [uff_record(t, rpm, single=True)],
                       force_double=False)
    tracked(ascii_, capsys, tmp_path, 'EngSpd')


def test_uff_records_named_by_their_response_node(tmp_path, capsys, csv_reference):
    """Records whose ID line 1 is UFF's 'NONE' (pyuff's default; exports that name a channel
    by its point only) were all named 'NONE', offered as NONE@0 and NONE@1: the two shafts
    told apart by their order in the file.  Now 'node N' by the response node, 'node N:D'
    where one node has records in several directions."""
    t = np.arange(0.0, T, 1.0 / 2000.0)
    t_g = np.arange(0.5, T - 0.5, 1.0 / 1000.0)         # another length and rate
    path = write_uff(tmp_path / 'nodes.uff', [
        uff_record(t, speed(t) * 30.0 / math.pi, id1='NONE', node=8, direction=4),
        uff_record(t_g, speed(t_g, AMP_G, 1.0), unit='rad/s', id1='NONE', node=10,
                   direction=4, binary=1)])
    one_line_error(['track', path, '--out', str(tmp_path / 'o.csv')], capsys,
                   'channels: node 8, node 10')
    res = tracked(path, capsys, tmp_path, 'node 8', 'node 10')
    assert res['t_s'][0] > 0.5
    path = write_uff(tmp_path / 'dirs.uff', [
        uff_record(t, speed(t) * 30.0 / math.pi, id1='NONE', node=8, direction=4),
        uff_record(t, speed(t, AMP_G, 1.0), unit='rad/s', id1='  ', node=8, direction=5)])
    res = tracked(path, capsys, tmp_path, 'node 8:4', 'node 8:5')
    same_as_csv(res, csv_reference, 1e-6)


def test_uff_time_axis_labelled_none(tmp_path, capsys, csv_reference):
    """pyuff writes an abscissa given no unit label as 'NONE' (UFF's null, as test-lab
    exports write it where the data type says time): refused as "no usable time base
    (abscissa unit 'NONE'; expected s)", where a blank label was read as s.  Now 'NONE' is
    no label, as it already was for the ordinate."""
    t = np.arange(0.0, T, 1.0 / 2000.0)
    for x_type in (17, 0):
        path = write_uff(tmp_path / f'x{x_type}.uff', [uff_record(
            t, speed(t) * 30.0 / math.pi, x_unit='NONE', x_type=x_type)])
        same_as_csv(tracked(path, capsys, tmp_path, 'EngSpd'), csv_reference, 1e-6)
    path = write_uff(tmp_path / 'hz.uff', [uff_record(t, speed(t) / (2 * math.pi),
                                                      x_unit='Hz', x_type=18)])
    one_line_error(['track', path, '--primary', 'EngSpd', '--out', str(tmp_path / 'o.csv')],
                   capsys, ['hz.uff', "channel 'EngSpd' has no usable time base"])


UFF_FORMS = {'ascii even double rpm': dict(), 'ascii uneven double RPM': dict(even=False,
                                                                              unit='RPM'),
             'ascii even rad/s': dict(unit='rad/s'), 'ascii even 1/min': dict(unit='1/min'),
             'ascii even deg/s': dict(unit='deg/s'), '58b even': dict(binary=1),
             '58b uneven 1/min': dict(binary=1, even=False, unit='1/min'),
             'ascii single uneven': dict(single=True, even=False)}


def test_uff_forms_pyuff_writes(tmp_path, capsys, csv_reference):
    """Every form of a time response pyuff writes, tracked to the truth and to the CSV."""
    t = np.arange(0.0, T, 1.0 / 2000.0)
    for k, kw in enumerate(UFF_FORMS[form] for form in sorted(UFF_FORMS)):
        unit = kw.get('unit', 'rpm')
        y = speed(t) * {'rad/s': 1.0, 'deg/s': 180.0 / math.pi}.get(unit, 30.0 / math.pi)
        path = write_uff(tmp_path / f'f{k}.uff', [uff_record(t, y, **kw)],
                         force_double=not kw.get('single'))
        res = tracked(path, capsys, tmp_path, 'EngSpd')
        same_as_csv(res, csv_reference, 2e-4 if kw.get('single') else 1e-6)
    for binary in (0, 1):
        path = write_uff(tmp_path / f'c{binary}.uff', [uff_record(
            t, speed(t) * (1 + 1j), complex_=True, binary=binary)])
        one_line_error(['track', path, '--primary', 'EngSpd', '--out',
                        str(tmp_path / 'o.csv')], capsys,
                       [f'c{binary}.uff', "channel 'EngSpd' holds complex values"])


# -------------------------------------------------------------------------------------------
# MDF from asammdf's writer
# -------------------------------------------------------------------------------------------
@pytest.mark.parametrize('version', ['3.30', '4.00', '4.10', '4.20'])
def test_mdf_as_a_logger_writes_it(version, tmp_path, capsys, csv_reference):
    """Raw int16 / int32 / uint16 samples with linear, rational and interpolating-table
    conversions, float32 samples, a gearbox group at 1 kHz with its own master, a group on an
    angle master beside them, INCA-style NAME\\SOURCE names (and NAME alone), compressed
    blocks (4.x): all within 0.5 % of the truth (the int16's 0.25 rpm steps: 0.2 %)."""
    from asammdf import MDF, Signal
    t = np.arange(0.0, T, 1.0 / 2000.0)
    t_g = np.arange(0.0, T, 1.0 / 1000.0) + 3e-4
    rpm = speed(t) * 30.0 / math.pi
    w = speed(t)
    m = MDF(version=version)
    m.append([Signal(np.round(rpm / 0.25).astype(np.int16), t, name='n_i16', unit='rpm',
                     conversion={'a': 0.25, 'b': 0.0}),
              Signal(np.round((rpm - 2000.0) / 0.1).astype(np.int16), t, name='n_off',
                     unit='rpm', conversion={'a': 0.1, 'b': 2000.0}),
              Signal(np.round(rpm / 0.01).astype(np.int32), t, name='n_i32', unit='1/min',
                     conversion={'a': 0.01, 'b': 0.0}),
              Signal(np.round(w / 0.005).astype(np.uint16), t, name='w_u16', unit='rad/s',
                     conversion={'a': 0.005, 'b': 0.0}),
              Signal(np.round(rpm * 20).astype(np.uint16), t, name='n_rat', unit='rpm',
                     conversion={'P1': 0, 'P2': 1, 'P3': 0, 'P4': 0, 'P5': 0, 'P6': 20}),
              Signal(np.round(rpm / 0.05).astype(np.uint16), t, name='n_tab', unit='rpm',
                     conversion={'raw_0': 0.0, 'phys_0': 0.0, 'raw_1': 80000.0,
                                 'phys_1': 4000.0, 'interpolation': True}),
              Signal(rpm.astype(np.float32), t, name='EngSpd\\ETK:1', unit='rpm')])
    m.append([Signal(speed(t_g, AMP_G, 1.0).astype(np.float32), t_g, name='GbxSpd\\CCP:1',
                     unit='rad/s')])
    m.append([Signal(np.ones(720), np.arange(720.0), name='CylPress', unit='bar')])
    if not version.startswith('3'):
        master = m.groups[2].channels[m.masters_db[2]]
        master.sync_type, master.unit = 2, 'deg'
    path = save(m, str(tmp_path / ('daq.mdf' if version.startswith('3') else 'daq.mf4')))
    paths = [path]
    if not version.startswith('3'):
        for comp in (1, 2):
            paths.append(save(MDF(path), str(tmp_path / f'daq_c{comp}.mf4'),
                              compression=comp))
    for name, rtol in (('n_i16', 3e-3), ('n_off', 1e-3), ('n_i32', 2e-4), ('w_u16', 3e-3),
                       ('n_rat', 2e-3), ('n_tab', 1e-3), ('EngSpd\\ETK:1', 1e-5),
                       ('EngSpd', 1e-5)):
        same_as_csv(tracked(path, capsys, tmp_path, name), csv_reference, rtol)
    for p in paths[1:]:
        same_as_csv(tracked(p, capsys, tmp_path, 'n_off', 'GbxSpd'), csv_reference, 1e-3)


def test_mdf_channel_by_name_and_source(tmp_path, capsys, csv_reference):
    """A speed logged in two groups by two sources (the ECU's at 2 kHz, CAN2's at 1 kHz):
    ``EngSpd\\ECU``, the way INCA, MDA and CANape show a channel and its source, was 'no
    channel' (only asammdf's ``ECU.EngSpd`` was), and the refusal of ``EngSpd`` offered only
    EngSpd@0 / EngSpd@1.  Now NAME\\SOURCE picks it, and the refusal offers the source names
    too (INCA's own ``EngSpd\\ETK:1`` names likewise)."""
    from asammdf import MDF, Signal
    from asammdf.blocks.source_utils import Source
    t = np.arange(0.0, T, 1.0 / 2000.0)
    t_c = np.arange(0.0, T, 1.0 / 1000.0)
    m = MDF(version='4.10')
    for name, tt in (('ECU', t), ('CAN2', t_c)):
        src = Source(name=name, path=name, comment='', source_type=2, bus_type=2)
        m.append([Signal(speed(tt) * 30.0 / math.pi, tt, name='EngSpd', unit='rpm',
                         source=src)], acq_name=name, acq_source=src)
    path = save(m, str(tmp_path / 'two_sources.mf4'))
    one_line_error(['track', path, '--primary', 'EngSpd', '--out', str(tmp_path / 'o.csv')],
                   capsys, ['two_sources.mf4', "channel 'EngSpd' is in 2 groups",
                            'EngSpd@0, EngSpd@1 (NAME@GROUP)',
                            'or by its source: ECU.EngSpd, CAN2.EngSpd'])
    same_as_csv(tracked(path, capsys, tmp_path, 'EngSpd\\ECU'), csv_reference, 1e-6)
    res = tracked(path, capsys, tmp_path, 'EngSpd\\CAN2')
    assert np.all(np.diff(res['t_s']) > 0)
    code, _, err = run(['import', path, '--primary', 'EngSpd\\ECU', '--gearbox',
                        'EngSpd\\CAN2', '--out', str(tmp_path / 'bag')], capsys)
    assert code == 0, err
    one_line_error(['track', path, '--primary', 'EngSpd\\CAN3', '--out',
                    str(tmp_path / 'o.csv')], capsys, "no channel 'EngSpd\\\\CAN3'")
    m = MDF(version='4.10')
    m.append([Signal(speed(t) * 30.0 / math.pi, t, name='EngSpd\\ETK:1', unit='rpm')])
    m.append([Signal(speed(t_c), t_c, name='EngSpd\\CCP:1', unit='rad/s')])
    path = save(m, str(tmp_path / 'inca.mf4'))
    one_line_error(['track', path, '--primary', 'EngSpd', '--out', str(tmp_path / 'o.csv')],
                   capsys, 'or by its source: EngSpd\\ETK:1, EngSpd\\CCP:1')
    same_as_csv(tracked(path, capsys, tmp_path, 'EngSpd\\ETK:1'), csv_reference, 1e-6)



def _unsorted_mdf3(path, groups):
    """An unsorted MDF 3.30 file, as older loggers write it (asammdf writes sorted files
    only): one data group, a channel group per rate with a 1-byte record ID before each
    record, the records of all groups in one block in time order.  ``groups``: (time,
    values, name, unit, 'd' | 'f') per group; the time master is a double in s."""
    import struct
    buf = bytearray(struct.pack('<8s8s8sHHHH', b'MDF     ', b'3.30    ', b'handmade', 0, 0,
                                330, 0).ljust(64, b'\0') + b'\0' * 208)   # HD: filled last

    def add(block):
        buf.extend(block)
        return len(buf) - len(block)

    def cn(name, master, bits, dtype, unit, nxt=0):
        cc = add(struct.pack('<2sHHdd20sHH', b'CC', 46, 0, 0, 0, unit.encode(), 65535, 0))
        return add(struct.pack('<2sHIIIIIH32s128sHHHHdddIIH', b'CN', 228, nxt, cc, 0, 0, 0,
                               1 if master else 0, name.encode(), b'', 0 if master else 64,
                               bits, dtype, 0, 0, 0, 0, 0, 0, 0))
    cg, recs = 0, []
    for rid, (t, v, name, unit, fmt) in reversed(list(enumerate(groups, 1))):
        value = cn(name, False, 64 if fmt == 'd' else 32, 3 if fmt == 'd' else 2, unit)
        master = cn('time', True, 64, 3, 's', nxt=value)
        cg = add(struct.pack('<2sHIIIHHHII', b'CG', 30, cg, master, 0, rid, 2,
                             8 + struct.calcsize(fmt), len(t), 0))
        recs += [(a, struct.pack(f'<Bd{fmt}', rid, a, b)) for a, b in zip(t, v)]
    data = add(b''.join(r for _, r in sorted(recs, key=lambda r: r[0])))
    dg = add(struct.pack('<2sHIIIIHHI', b'DG', 28, 0, cg, 0, data, len(groups), 1, 0))
    buf[64:272] = struct.pack('<2sHIIIH10s8s32s32s32s32sQhH32s', b'HD', 208, dg, 0, 0, 1,
                              b'25:12:2026', b'12:00:00', b'', b'', b'', b'', 0, 0, 0, b'')
    with open(path, 'wb') as fh:
        fh.write(bytes(buf))
    return str(path)


def test_unsorted_mdf3_with_two_rates(tmp_path, capsys, csv_reference):
    """An unsorted MDF 3 (two channel groups, 2 kHz and 1 kHz, records interleaved in one
    data block): asammdf sorts it on reading; both shafts are tracked to the truth."""
    t = np.arange(0.0, T, 1.0 / 2000.0)
    t_g = np.arange(0.0, T, 1.0 / 1000.0) + 2e-4
    path = _unsorted_mdf3(tmp_path / 'unsorted.mdf', [
        (t, speed(t) * 30.0 / math.pi, 'EngSpd', 'rpm', 'd'),
        (t_g, speed(t_g, AMP_G, 1.0), 'GbxSpd', 'rad/s', 'f')])
    with open(path, 'rb') as fh:
        assert fh.read(8) == b'MDF     '
    res = tracked(path, capsys, tmp_path, 'EngSpd', 'GbxSpd')
    same_as_csv(res, csv_reference, 1e-4)

"""MDF files as loggers write them, beyond test_audit8_formats: time in nanoseconds."""
import numpy as np
from test_audit7_inputs import read_csv, run  # noqa: E402 - the suite's CLI helpers
import test_audit8_formats as a8  # noqa: E402 - audit 8's MDF helpers and signal


def edge_times(z):
    """Tooth edges of theta(t) = W0 t + AMP / (4 W0^2) sin(2 W0 t): a 2nd order of AMP in
    the angular acceleration (Newton on theta(t_k) = 2 pi k / z)."""
    k = np.arange(1, int(a8.W0 * a8.DURATION / (2 * np.pi) * z))
    t = 2 * np.pi * k / z / a8.W0
    for _ in range(30):
        th = a8.W0 * t + a8.AMP / (4 * a8.W0 ** 2) * np.sin(2 * a8.W0 * t)
        w = a8.W0 + a8.AMP / (2 * a8.W0) * np.cos(2 * a8.W0 * t)
        t = t - (th - 2 * np.pi * k / z) / w
    return t


def test_mdf_time_master_in_ns(tmp_path, capsys):
    """An int64-style master in ns (as counter and CAN hardware stamps) was refused: 'the
    master channel 'time' of group 0 is not a time, unit 'ns''."""
    t = np.arange(0.0, a8.DURATION, 1.0 / a8.FS)
    ns = a8._mdf_with_master(str(tmp_path / 'ns.mf4'), np.round(t * 1e9), a8.rpm_of(t), unit='ns')
    res = a8.tracked(ns, 'EngSpd', capsys, tmp_path)
    assert 0.0 < res['t_s'][0] < 0.1


def test_mdf_tooth_edges_in_ns(tmp_path, capsys):
    """Edge times of a counter channel as int64 ns: 'unit 'ns' cannot be converted'."""
    from asammdf import MDF, Signal
    e = edge_times(60)
    m = MDF(version='4.10')
    m.append([Signal(np.round(e * 1e9).astype(np.int64), e, name='edges', unit='ns')])
    path = a8.save(m, str(tmp_path / 'edges_ns.mf4'))
    out = str(tmp_path / 'o.csv')
    code, _, err = run(['track', path, '--primary', 'edges', '--teeth-primary', '60',
                        '--out', out], capsys)
    assert code == 0, err
    res = read_csv(out)
    ok = res['flags'] == 0
    assert ok.sum() > 100
    np.testing.assert_allclose(res['o2_J8_rad_s2'][ok], a8.AMP, rtol=2e-3)


def test_units_in_brackets_and_din_superscripts(tmp_path, capsys):
    """'(rpm)' and 'min⁻¹' (how loggers bracket a unit and DIN writes 1/min) were refused as
    'unit ... cannot be converted'; '[rpm]' was already read."""
    from asammdf import MDF, Signal
    t = np.arange(0.0, a8.DURATION, 1.0 / a8.FS)
    for k, unit in enumerate(('(rpm)', 'min⁻¹', '[U/min]')):
        m = MDF(version='4.10')
        m.append([Signal(a8.rpm_of(t), t, name='EngSpd', unit=unit)])
        a8.tracked(a8.save(m, str(tmp_path / f'u{k}.mf4')), 'EngSpd', capsys, tmp_path)
    m = MDF(version='4.10')
    m.append([Signal(a8.rpm_of(t) * np.pi / 30.0, t, name='w', unit='rad·s⁻¹')])
    a8.tracked(a8.save(m, str(tmp_path / 'w.mf4')), 'w', capsys, tmp_path)


def test_a_cut_mdf_is_named_cut_short(tmp_path, capsys):
    """An MDF 4 or 3 file cut short (a logger that did not finish, a partial copy) said 'not a
    readable MDF file (ValueError: seek out of range)'; it says cut short, and where (MDF 4:
    anywhere, its blocks walked; MDF 3: in the data, which asammdf writes before the header's
    links to it)."""
    import os

    from asammdf import MDF, Signal
    t = np.arange(0.0, a8.DURATION, 1.0 / a8.FS)
    for version, ext, cuts in (('4.10', 'mf4', (3, 2, 1.001)), ('3.30', 'mdf', (3,))):
        m = MDF(version=version)
        m.append([Signal(a8.rpm_of(t), t, name='EngSpd', unit='rpm')])
        path = a8.save(m, str(tmp_path / f'whole.{ext}'))
        data = open(path, 'rb').read()
        for cut in (int(len(data) / c) for c in cuts):
            (tmp_path / f'cut.{ext}').write_bytes(data[:cut])
            out = tmp_path / 'o.csv'
            code, _, err = run(['track', str(tmp_path / f'cut.{ext}'), '--primary', 'EngSpd',
                                '--out', str(out)], capsys)
            assert code == 2 and len(err.strip().splitlines()) == 1, err
            assert f'cut.{ext}: not a readable MDF file, cut short: it links to byte' \
                in err and f'the file ends at byte {cut}' in err, err
            assert not os.path.exists(out)

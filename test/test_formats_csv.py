"""CSV files as loggers and scripts write them, beyond test_audit7_inputs: comment lines."""
import numpy as np
from test_audit7_inputs import run  # noqa: E402 - the suite's CLI helper


def _text(units=False):
    t = np.arange(4000) / 2000.0
    w = 157.0 + 0.5 * np.sin(2.0 * 157.0 * t)
    rows = [f'{a:.6f},{b:.9f}' for a, b in zip(t, w)]
    return ['t_s,omega_rad_s'] + (['s,rad/s'] if units else []) + rows


def _tracked(path, capsys, tmp_path):
    out = tmp_path / f'o_{path.stem}.csv'
    code, _, err = run(['track', str(path), '--out', str(out)], capsys)
    assert code == 0, err
    return out.read_text()


def test_comment_lines_above_the_header_and_among_the_rows_are_passed_over(tmp_path, capsys):
    """'# logger X v1' above the header was refused as the header ("header '# logger X v1';
    expected t_s ..."), and a '# gear change' line among the rows as 'row N: 1 columns'.
    Both are passed over; the estimates are those of the file without them."""
    plain = tmp_path / 'plain.csv'
    plain.write_text('\n'.join(_text()) + '\n')
    want = _tracked(plain, capsys, tmp_path)
    lines = _text()
    cases = {
        'above': ['# logger X v1.2', '# 2026-12-25 10:00'] + lines,
        'sep_hint': ['sep=,', '# exported by a script'] + lines,
        'among': lines[:1000] + ['# gear change'] + lines[1000:],
        'units': ['# a comment'] + _text(units=True)}
    for name, text in cases.items():
        path = tmp_path / f'{name}.csv'
        path.write_text('\n'.join(text) + '\n')
        assert _tracked(path, capsys, tmp_path) == want, name


def test_a_bad_row_after_comment_and_units_lines_is_named_by_its_line_in_the_file(tmp_path,
                                                                                  capsys):
    """The rows keep the file's numbering with comment lines and a units row before them (a
    units row after a skipped line had numbered the rows from 3 regardless)."""
    text = ['# one', '# two'] + _text(units=True)
    text[10] = '0.003500,abc'                   # the file's line 11
    path = tmp_path / 'bad.csv'
    path.write_text('\n'.join(text) + '\n')
    code, _, err = run(['track', str(path), '--out', str(tmp_path / 'o.csv')], capsys)
    assert code == 2 and "row 11: a value is not a number (omega_rad_s 'abc')" in err, err


def _table(path, header, rows_fmt, units_row=None, sep=',', decimal='.'):
    import math
    w0, amp = 1500 * math.pi / 30, 1000.0
    t = np.arange(0, 6, 1 / 2000.0)
    rpm = (w0 + amp / (2 * w0) * np.sin(2 * w0 * t + 0.3)) * 30 / math.pi
    gbx = (w0 + 0.2 * amp / (2 * w0) * np.sin(2 * w0 * t + 1.0)) * 30 / math.pi
    lines = ['# DAQ export, 2026-12-25', sep.join(header)] + (
        [sep.join(units_row)] if units_row else [])
    lines += [sep.join(f % v for f, v in zip(rows_fmt, row)).replace('.', decimal)
              for row in zip(t, rpm, gbx * math.pi / 30 if 'rad/s' in str(units_row) else gbx)]
    path.write_text('\n'.join(lines) + '\n')
    return path


def test_another_tools_csv_table_of_channels_is_tracked_by_name(tmp_path, capsys):
    """A logger's or DAQ's CSV ('Time [s];EngSpd [rpm];GbxSpd [rpm]' with decimal commas, or
    a units row under the header) was refused ("header ...; expected t_s"); its columns are
    channels picked by name with --primary / --gearbox, as an MDF's, converted by their units.
    The signal: a 2nd order of 1000 rad/s^2 on the primary, 200 on the gearbox shaft."""
    from test_audit7_inputs import read_csv
    cases = [
        _table(tmp_path / 'brackets.csv', ['Time [s]', 'EngSpd [rpm]', 'GbxSpd [rpm]'],
               ['%.4f', '%.5f', '%.5f'], sep=';', decimal=','),
        _table(tmp_path / 'units_row.csv', ['Time', 'EngSpd', 'GbxSpd'],
               ['%.4f', '%.5f', '%.7f'], units_row=['s', '1/min', 'rad/s'])]
    for path in cases:
        out = tmp_path / f'o_{path.stem}.csv'
        code, _, err = run(['track', str(path), '--primary', 'EngSpd', '--gearbox', 'GbxSpd',
                            '--out', str(out)], capsys)
        assert code == 0, err
        res = read_csv(str(out))
        inner = res['flags'] == 0
        assert inner.sum() > 400, path
        np.testing.assert_allclose(res['o2_J8_rad_s2'][inner], 1000.0, rtol=1e-3)
        np.testing.assert_allclose(res['o2_J10_rad_s2'][inner], 200.0, rtol=1e-3)
        np.testing.assert_allclose(res['rpm'][inner], 1500.0, rtol=1e-4)
        # without a channel named: the channels listed, as for an MDF
        code, _, err = run(['track', str(path), '--out', str(out)], capsys)
        assert code == 2 and 'channels: EngSpd, GbxSpd' in err, err


def test_another_tools_csv_without_a_time_column_or_units_is_refused_naming_it(tmp_path,
                                                                               capsys):
    bad = {'a,b\n1,2\n3,4\n5,6\n': 'no time column among a, b',
           'Time [s],EngSpd\n0,1\n0.0005,1\n0.001,1\n': "channel 'EngSpd' has no unit",
           'Time [s],EngSpd [furlong]\n0,1\n0.0005,1\n0.001,1\n': "unit 'furlong' cannot be "
                                                                   'converted',
           'Time [s],EngSpd [rpm]\n0,1500\n0.0005,abc\n0.001,1500\n':
               "row 3: a value is not a number (EngSpd 'abc')"}
    for k, (text, want) in enumerate(bad.items()):
        path = tmp_path / f'bad{k}.csv'
        path.write_text(text)
        out = tmp_path / 'o.csv'
        code, _, err = run(['track', str(path), '--primary', 'EngSpd', '--out', str(out)],
                           capsys)
        assert code == 2 and want in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()

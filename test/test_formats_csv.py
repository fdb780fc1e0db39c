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

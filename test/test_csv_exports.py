"""CSV files as spreadsheets write them (session 20's interop audit): several empty trailing
columns, Excel's "sep=;" first line, a UTF-16 "Unicode text" export; and refusals that quote
the header as the file has it and name the file's row (a units row and blank rows counted)."""
import numpy as np
import pytest

from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.formats.csv_files import read_signal_csv
from dmf_cpva_ros.formats.readers import detect_format

T = np.arange(400) / 2000.0
W = 157.08 + 2.0 * np.cos(2 * 157.08 * T)


def rows(sep=',', dec='.'):
    return [f'{t:.6f}{sep}{w:.5f}'.replace('.', dec) if dec != '.' else
            f'{t:.6f}{sep}{w:.5f}' for t, w in zip(T, W)]


@pytest.mark.parametrize('name, text, encoding', [
    ('trailing', 't_s;omega_rad_s;;\n' + '\n'.join(r + ';;' for r in rows(';', ',')) + '\n',
     'utf-8'),
    ('sep_hint', 'sep=;\nt_s;omega_rad_s\n' + '\n'.join(rows(';', ',')) + '\n', 'utf-8'),
    ('quoted_hint', '"sep=,"\r\nt_s,omega_rad_s\r\n' + '\r\n'.join(rows()) + '\r\n', 'utf-8'),
    ('utf16', 't_s\tomega_rad_s\r\n' + '\r\n'.join(rows('\t', ',')) + '\r\n', 'utf-16'),
])
def test_spreadsheet_exports_read_as_the_plain_file(tmp_path, name, text, encoding):
    path = tmp_path / f'{name}.txt'                 # not named .csv: told by its content
    path.write_text(text, encoding=encoding)
    assert detect_format(str(path)) == 'csv'
    kind, t, w, flags = read_signal_csv(str(path))
    assert kind == 'speed' and flags is None
    np.testing.assert_allclose(t, T, atol=1e-9)
    np.testing.assert_allclose(w, W, atol=1e-5)


def test_a_header_is_quoted_as_the_file_has_it(tmp_path):
    path = tmp_path / 'other.csv'
    path.write_text('Time [s];Speed [rpm]\n0,0;1500\n0,0005;1500\n')
    with pytest.raises(SignalError, match=r"header 'Time \[s\];Speed \[rpm\]'; expected t_s"):
        read_signal_csv(str(path))


@pytest.mark.parametrize('units', [True, False])
def test_a_bad_row_is_named_by_its_line_in_the_file(tmp_path, units):
    lines = ['t_s,omega_rad_s'] + (['s,rad/s'] if units else []) + rows()[:10] + [''] + \
        rows()[10:20]
    lines[-5] = 'nan,157.0'
    path = tmp_path / 'bad.csv'
    path.write_text('\n'.join(lines) + '\n')
    line = len(lines) - 4                          # 1-based line number of lines[-5]
    with pytest.raises(SignalError, match=rf'row {line}: t_s is not finite'):
        read_signal_csv(str(path))
    lines[-5] = f'{T[15]:.6f},157.0,'
    lines[0] = 't_s,omega_rad_s,flags'
    if units:
        lines[1] = 's,rad/s,-'
    body = [x + ',0' if k and x and not x.startswith('s,') and not x.endswith(',') else
            (x + '1.5' if x.endswith(',') else x) for k, x in enumerate(lines)]
    path.write_text('\n'.join(body) + '\n')
    with pytest.raises(SignalError, match=rf'row {line}: flags 1.5 is not a flag word'):
        read_signal_csv(str(path))

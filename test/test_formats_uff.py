"""The UFF 58b files ``track`` writes, read as the format defines them (not only by pyuff).

A 58b record is ``    -1``, the identifier line ``    58b  bo  fp  11  nbytes  0 0 0 0``, 11
ASCII header lines, then exactly ``nbytes`` bytes of binary data and the closing ``    -1``
right after them.  pyuff's own reader splits records at the ``-1`` lines and never looks at
``nbytes``; other tools read that many bytes.
"""
import struct

import numpy as np
import pytest
import pyuff

from dmf_cpva_ros.formats import export


def _results(n=101):
    t = 0.05 + 0.01 * np.arange(n)
    rpm = np.linspace(1000.0, 3000.0, n)
    amp = 900.0 + 0.1 * rpm
    flags = np.zeros(n)
    flags[7] = 1.0
    amp10 = 0.3 * amp
    amp10[3] = np.nan                         # an estimate without a value: left out
    return export.make_results({'t_s': t, 'rpm': rpm, 'flags': flags,
                                'overall_J8_rad_s2': amp, 'o2_J8_rad_s2': amp,
                                'o2_J10_rad_s2': amp10},
                               {'source': '/data/run.mf4'})


def _strict_58b(path):
    """Records of a 58b file read by the byte counts in their identifier lines."""
    raw = open(path, 'rb').read()
    pos, out = 0, []
    while raw.find(b'    -1\n', pos) == pos:
        head = pos + 7
        ident = raw[head:raw.index(b'\n', head)].decode()
        assert ident[:7] == '    58b', ident
        ascii_lines = int(ident[19:31])
        nbytes = int(ident[31:43])
        lines, p = [], raw.index(b'\n', head) + 1
        for _ in range(ascii_lines):
            e = raw.index(b'\n', p)
            lines.append(raw[p:e].decode())
            p = e + 1
        num_pts = int(lines[6][10:20])
        spacing = int(lines[6][20:30])
        block = raw[p:p + nbytes]
        # the closing delimiter must follow the counted bytes
        assert raw[p + nbytes:p + nbytes + 7] == b'    -1\n', (lines[0].strip(), nbytes)
        values = np.array(struct.unpack(f'<{nbytes // 8}d', block))
        assert spacing == 0 and values.size == 2 * num_pts, (lines[0].strip(), values.size)
        out.append((lines[0].strip(), values[0::2], values[1::2]))
        pos = p + nbytes + 7
    assert pos == len(raw)
    return out


def test_uff_58b_byte_counts_match_the_data(tmp_path):
    """Before: each header said num_pts * 8 bytes while num_pts * 16 followed (pyuff 2.5.8
    on uneven double data), so a reader going by the count got half of every record."""
    res = _results()
    path = tmp_path / 'o2.uff'
    export.write(str(path), res)
    records = _strict_58b(str(path))
    names = [r[0] for r in records]
    assert names[:2] == ['rpm vs time', 'flags vs time']
    got = dict((r[0], (r[1], r[2])) for r in records)
    x, y = got['o2_J8_rad_s2 vs time']
    assert np.array_equal(x, res.columns['t_s'])
    assert np.array_equal(y, res.columns['o2_J8_rad_s2'])
    x, y = got['o2_J10_rad_s2 vs time']
    assert x.size == res.n - 1 and 0.08 not in x      # the NaN left out
    x, y = got['o2_J8_rad_s2 vs rpm']
    assert x.size == res.n - 1 and np.all(np.diff(x) >= 0)
    # pyuff still reads the same records and points
    sets = pyuff.UFF(str(path)).read_sets()
    assert [s['id1'].strip() for s in sets] == names
    for s, (_, x, y) in zip(sets, records):
        assert np.array_equal(s['x'], x) and np.array_equal(s['data'], y)
        assert int(s['n_bytes']) == 16 * len(s['data'])


def _ascii_58_uneven(t, y, pair_fmt, per_line):
    head = ['    -1', '    58', 'EngSpd', 'another tool', '20-07-24T07:23:45Z', 'NONE', 'NONE',
            '    1         0    0         0 Channel_11         1   0 NONE               0   0',
            '         4%10d         0  0.00000E+00  0.00000E+00  0.00000E+00' % len(t),
            '        17    0    0    0 Time                 s                   ',
            '        19    0    0    0 Speed                rpm                 ',
            '         0    0    0    0 NONE                 NONE                ',
            '         0    0    0    0 NONE                 NONE                ']
    pairs = [pair_fmt % (a, b) for a, b in zip(t, y)]
    body = [''.join(pairs[k:k + per_line]) for k in range(0, len(pairs), per_line)]
    return ('\n'.join(head + body + ['    -1']) + '\n').encode()


@pytest.mark.parametrize('pair_fmt, per_line', [('%20.12E%20.12E', 2), ('%20.12E%20.12E', 1),
                                                ('%25.16D%25.16D', 1)])
def test_ascii_uneven_records_with_wide_abscissa_fields(pair_fmt, per_line, tmp_path,
                                                        capsys):
    """An uneven ASCII 58 record whose abscissa is written E20.12 like its ordinate (not the
    format's E13.5), two or one pair a line, as some tools export (pyuff issue 31), was
    refused as 'not a readable UFF file (Exception: Error when reading data-set(s).)'."""
    import test_audit8_formats as a8  # noqa: E402 - audit 8's signal and checks
    t = np.arange(0.0, a8.DURATION, 1.0 / a8.FS)
    text = _ascii_58_uneven(t, a8.rpm_of(t), pair_fmt.replace('D', 'E'), per_line)
    if 'D' in pair_fmt:                      # Fortran's D exponent in the data lines
        head, _, body = text.partition(b'NONE                \n' * 2)
        text = head + b'NONE                \n' * 2 + body.replace(b'E', b'D')
    path = tmp_path / 'wide.unv'
    path.write_bytes(text)
    a8.tracked(str(path), 'EngSpd', capsys, tmp_path)

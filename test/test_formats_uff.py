"""The UFF 58b files ``track`` writes, read as the format defines them (not only by pyuff).

A 58b record is ``    -1``, the identifier line ``    58b  bo  fp  11  nbytes  0 0 0 0``, 11
ASCII header lines, then exactly ``nbytes`` bytes of binary data and the closing ``    -1``
right after them.  pyuff's own reader splits records at the ``-1`` lines and never looks at
``nbytes``; other tools read that many bytes.
"""
import struct

import numpy as np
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

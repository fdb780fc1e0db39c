"""Reading the measured-signal formats the ``track`` command accepts.

- tooth-edge CSV: header ``t_s`` (optionally ``t_s,tooth``), one edge time [s] per row;
- speed CSV: header ``t_s,omega_rad_s`` (optionally a third column ``flags``), uniform samples.
"""
import csv
import math
import os
import re
import sys

import numpy as np

from ..errors import DmfCpvaError, SignalError


def _is_number(text, blank_ok=False):
    if blank_ok and not text.strip():
        return True
    try:
        float(text)
    except ValueError:
        return False
    return True


def _ends_with_line_break(path):
    try:
        with open(path, 'rb') as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() == 0:
                return True
            fh.seek(-1, os.SEEK_END)
            return fh.read(1) in (b'\n', b'\r')
    except OSError:
        return True


def _cut_last_row(path, rows, window=20):
    """Index of the last row when a write cut off inside it: the file ends without a line
    break (every CSV writer ends its last row with one) and one of the row's cells is shorter
    than that cell in each of the up to ``window`` rows before it (``0.1234,2`` after rows of
    ``0.1233,2091.4``); None otherwise, and for a row that is merely the last one."""
    last = max((k for k, r in enumerate(rows) if r), default=None)
    if last is None or _ends_with_line_break(path):
        return None
    before = [r for r in rows[max(0, last - window):last] if len(r) == len(rows[last])]
    if not before:
        return None if len(rows[last]) == len(rows[0]) else last
    for j, cell in enumerate(rows[last]):
        if all(len(cell.strip()) < len(r[j].strip()) for r in before):
            return last
    return None


_DECIMAL_COMMA = re.compile(r'^\s*[-+]?\d+,\d+([eE][-+]?\d+)?\s*$')
_SEP_HINT = re.compile(r'^\ufeff?"?sep=(.)"?\s*$')      # Excel's first line naming the separator


UNITS = {'t_s': ('s', 'sec'), 'omega_rad_s': ('rad/s', 'rad/sec', 'rad s^-1'),
         'flags': ('', '-', '1'), 'tooth': ('', '-', '1')}


def _shown(text, limit=60):
    """``text`` quoted for a message, cut to ``limit`` characters: a row of a file whose tail
    a crash left as NUL bytes (37 kB of them) was a message line of 150 kB of '\\x00'."""
    text = str(text)
    if len(repr(text)) <= limit + 2:
        return repr(text)
    cut = limit
    while cut > 1 and len(repr(text[:cut])) > limit + 2:   # '\x00' is 4 characters
        cut //= 2
    return f'{text[:cut]!r}... ({len(text)} characters)'


def _drop_cut_row(path, rows, base):
    """The last row taken out of ``rows`` (numbered from ``base`` in the file) when the file
    ends inside it (:func:`_cut_last_row`), with a note saying so."""
    cut = _cut_last_row(path, rows)
    if cut is not None:
        print(f'note: {path}: row {cut + base} ({_shown(",".join(rows[cut]))}) is not used: '
              f'the file ends inside it without a line break, as a write cut off does (its '
              f'values are shorter than those of the rows before)', file=sys.stderr)
        del rows[cut]


def _units_row(path, header, row):
    """Whether the first row after the header is a units row (``s,rad/s``, ``[s];[rad/s]``, as
    loggers and spreadsheets add one): its units must be those the header names; a row of
    other units (``s,rpm``) is refused naming the column, never read as rad/s."""
    cells = [c.strip() for c in row]
    if len(cells) != len(header) or not cells or _is_number(cells[0], blank_ok=False):
        return False
    if any(c and _is_number(c) for c in cells):
        return False                           # text among numbers: a bad value, not units
    units = [c.strip('[]()').strip() for c in cells]
    for name, unit in zip(header, units):
        if name in UNITS and unit.lower() not in UNITS[name]:
            want = UNITS[name][0] or 'none'
            raise SignalError(f'{path}: row 2 gives the units {", ".join(cells)}, but column '
                              f'{name} is in {want}: its unit {unit!r} does not match the '
                              f"header (a units row must repeat the header's units; other "
                              f'text there is not a sample either)')
    return True


def _delimiter(first_line):
    """',' as the project writes them; ';' or a tab when the header has no comma but one of
    those (``t_s;omega_rad_s``, what a spreadsheet saves in a locale with a decimal comma)."""
    if ',' not in first_line:
        for d in (';', '\t'):
            if d in first_line:
                return d
    return ','


def _read_table(path, header_only=False):
    """(header_line, header cells, rows, lines skipped above the header, delimiter) of a CSV:
    its dialect read (a BOM or UTF-16, Excel's sep= line, ';' or tab with decimal commas,
    quoted decimal commas), comment lines above the header skipped and among the rows
    blanked (their places kept, so that a row's number is the file's); ``header_only``: the
    rows not read."""
    if not os.path.isfile(path):
        raise SignalError(f'{path}: no such file or bag directory (it does not exist)')
    try:
        with open(path, 'rb') as fh:
            bom = fh.read(2)
        # utf-8-sig: a spreadsheet's UTF-8 export starts with a byte-order mark; its
        # "Unicode text" export is UTF-16 with one
        encoding = 'utf-16' if bom in (b'\xff\xfe', b'\xfe\xff') else 'utf-8-sig'
        with open(path, newline='', encoding=encoding) as fh:
            first = fh.readline()
            skip = 0
            delimiter = None
            while True:
                hint = _SEP_HINT.match(first)
                if hint and delimiter is None:   # Excel's "sep=;" line: the separator
                    delimiter = hint.group(1)
                elif not first.lstrip().startswith('#'):
                    break
                # a comment line above the header ('# logger X v1.2, 2026-12-25'), as loggers
                # and scripts write them: skipped (it was refused as the header)
                skip += 1
                first = fh.readline()
            if delimiter is None:
                delimiter = _delimiter(first)
            header_line = first.strip('\r\n')
            fh.seek(0)
            reader = csv.reader(fh, delimiter=delimiter)
            for _ in range(skip):
                next(reader, None)
            header = next(reader, None)
            rows = [] if header_only else list(reader)
    except (OSError, UnicodeError) as err:
        raise SignalError(f'{path}: cannot read: {err}') from None
    # a comment line among the rows ('# gear change', as a logger marks an event) is passed
    # over as a blank line is (a '#' is no number, so no sample is lost); the rows keep their
    # places, so that a message's row number is the file's
    rows = [[] if r and r[0].lstrip().startswith('#') else r for r in rows]
    if delimiter != ',':
        # a spreadsheet of a locale with a decimal comma (de, fr, ...) separates its cells
        # with ';' (or a tab) and writes 0,0005: the comma is the decimal point there
        rows = [[x.replace(',', '.') for x in r] for r in rows]
    elif len(header or ()) == 1 and rows and all(
            _DECIMAL_COMMA.match(','.join(r)) for r in rows if r):
        # one column (tooth edges) in such a locale: 0,0066 split at its decimal comma
        rows = [[','.join(r).replace(',', '.')] if r else r for r in rows]
    else:
        # comma separated with quoted decimal commas ("0,0005","157,08"): a cell holds a
        # comma only when quoted, so there it is the decimal point
        rows = [[x.replace(',', '.') if ',' in x and _DECIMAL_COMMA.match(x) else x
                 for x in r] for r in rows]
    if header is None:
        raise SignalError(f'{path}: empty file')
    header = [h.strip() for h in header]
    while len(header) > 1 and header[-1] == '' and all(
            len(r) == len(header) and not r[-1].strip() for r in rows if r):
        # a separator after every row's last cell (what some loggers and exports write), or
        # several (a spreadsheet's formatted but empty columns): empty last columns, not
        # columns of blank samples
        header = header[:-1]
        rows = [r[:-1] if r else r for r in rows]
    return header_line, header, rows, skip, delimiter


_NAME_UNIT = re.compile(r'^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$')     # 'EngSpd [rpm]', 'Zeit (s)'


def is_project_csv(path):
    """Whether ``path`` is one of the project's CSVs (header ``t_s...``), or unreadable (its
    reader names the fault); False for another tool's table of channels."""
    try:
        header = _read_table(path, header_only=True)[1]
    except SignalError:
        return True
    return header[:1] == ['t_s']


def read_table_csv(path):
    """Another tool's CSV: a table of columns, each named ``name [unit]`` or ``name (unit)`` in
    the header or with a units row under it (``Time,EngSpd`` then ``s,rpm``), as loggers and
    DAQ exports write them.  -> (names, units ('' where none is given), values [rows x
    columns], blanks NaN).  Which column is the time and what each unit means is the
    reader's (formats/readers.py)."""
    header_line, header, rows, skip, _ = _read_table(path)
    split = [_NAME_UNIT.match(h) for h in header]
    names = [m.group(1).strip() if m else h for m, h in zip(split, header)]
    units = [m.group(2).strip() if m else '' for m in split]
    if any(not n for n in names):
        raise SignalError(f'{path}: header {_shown(header_line)}: column '
                          f'{names.index("") + 1} has no name')
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SignalError(f'{path}: column {dup[0]!r} appears twice in the header '
                          f'{_shown(header_line)}')
    base = 2 + skip                             # the file's row number of rows[0]
    first = next((k for k, r in enumerate(rows) if r), None)
    if first is None:
        raise SignalError(f'{path}: no data rows after the header')
    cells = [c.strip() for c in rows[first]]
    if not any(units) and len(cells) == len(names) and not any(
            _is_number(c) for c in cells if c):
        # a units row under the header ('s;rpm;rpm', '[s],[rpm]')
        units = [c.strip('[]()').strip() for c in cells]
        rows = rows[first + 1:]
        base += first + 1
    _drop_cut_row(path, rows, base)
    values = []
    for k, r in enumerate(rows):
        if not r:
            continue
        if len(r) != len(names):
            raise SignalError(f'{path}: row {k + base}: {len(r)} columns; every row needs '
                              f'{len(names)} ({",".join(names)})')
        try:
            values.append([math.nan if not x.strip() else float(x) for x in r])
        except ValueError:
            col = next(j for j, x in enumerate(r) if not _is_number(x, True))
            raise SignalError(f'{path}: row {k + base}: a value is not a number '
                              f'({names[col]} {_shown(r[col])})') from None
    if len(values) < 2:
        raise SignalError(f'{path}: {len(values)} data row(s); a signal needs many samples')
    return names, units, np.array(values, dtype=float)


def read_signal_csv(path):
    """Return ('edges', times, None) or ('speed', t, omega, flags) from a CSV file."""
    header_line, header, rows, skip, _ = _read_table(path)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise SignalError(f'{path}: column {dup[0]} appears twice in the header '
                          f'{_shown(header_line)}; expected t_s[,tooth] or '
                          f't_s,omega_rad_s[,flags]')
    if header[:1] != ['t_s']:
        raise SignalError(f'{path}: header {_shown(header_line)}; expected t_s (tooth edges) or '
                          f't_s,omega_rad_s (speeds)')
    if not rows:
        raise SignalError(f'{path}: no data rows after the header')
    base = 2 + skip                             # the file's row number of rows[0]
    if _units_row(path, header, rows[0]):
        rows, base = rows[1:], base + 1
    _drop_cut_row(path, rows, base)
    if sum(1 for r in rows if r) < 2:
        raise SignalError(f'{path}: a single data row; a signal needs many samples')
    # a blank speed cell is a missing sample (a logger's dropout, a spreadsheet's empty
    # cell): NaN, refused or bridged (--lenient) where the speeds are checked
    blank_ok = [h == 'omega_rad_s' for h in header]
    values, row_of = [], []                     # row_of: the file's row of each value row
    for k, r in enumerate(rows):
        if not r:
            continue
        row_of.append(k + base)
        if len(r) != len(header):
            raise SignalError(f'{path}: row {k + base}: {len(r)} columns; every row needs '
                              f'{len(header)} ({",".join(header)})')
        try:
            values.append([math.nan if ok and not x.strip() else float(x)
                           for x, ok in zip(r, blank_ok)])
        except ValueError:
            col = next(j for j, x in enumerate(r) if not _is_number(x, blank_ok[j]))
            raise SignalError(f'{path}: row {k + base}: a value is not a number ({header[col]} '
                              f'{_shown(r[col])})') from None
    data = np.array(values, dtype=float)
    if not np.all(np.isfinite(data[:, 0])):
        k = int(np.nonzero(~np.isfinite(data[:, 0]))[0][0])
        raise SignalError(f'{path}: row {row_of[k]}: t_s is not finite')
    if header in (['t_s'], ['t_s', 'tooth']):
        return 'edges', data[:, 0], None, None
    if header[:2] == ['t_s', 'omega_rad_s'] and header[2:] in ([], ['flags']):
        flags = None
        if len(header) > 2:
            f = data[:, 2]
            bad = ~np.isfinite(f) | (f < 0) | (f != np.floor(f)) | (f >= 2.0 ** 62)
            if bad.any():
                k = int(np.nonzero(bad)[0][0])
                raise SignalError(f'{path}: row {row_of[k]}: flags {f[k]:g} is not a flag word; '
                                  f'expected an integer >= 0 (bits: 0 dropout, 1 gap / no '
                                  f'signal, 2 bad input, 3 below minimum speed)')
            flags = f.astype(np.int64)
        return 'speed', data[:, 0], data[:, 1], flags
    raise SignalError(f'{path}: header {_shown(header_line)}; expected t_s[,tooth] or '
                      f't_s,omega_rad_s[,flags]')


def write_track_csv(path, result, orders):
    """``t_s,rpm,amplitude_rad_s2,flags`` for one order; ``t_s,rpm,o2_rad_s2,o4_rad_s2,...,
    flags`` for several; times in full, the rest to 9 significant digits (it wrote 0.01 rpm
    and 6 digits, where a bag's track wrote 9)."""
    orders = [orders] if np.isscalar(orders) else list(orders)
    cols = [result.orders.index(float(k)) for k in orders]
    names = (['amplitude_rad_s2'] if len(orders) == 1 else
             [f'o{k:g}_rad_s2' for k in orders])
    from .export import _csv_value  # as a bag's or recording's track writes its columns
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(['t_s', 'rpm'] + names + ['flags'])
        for i in range(len(result.t)):
            w.writerow([_csv_value('t_s', result.t[i]), _csv_value('rpm', result.rpm[i])]
                       + [_csv_value(n, result.amplitude[i, c]) for n, c in zip(names, cols)]
                       + [_csv_value('flags', result.flags[i])])


def order_cut_figure(result, orders, title):
    """The Figure of :func:`plot_order_cut` (:func:`..figures.order_cut`: against rpm, or
    time for a steady record; clean estimates scale the axis, log where they span a decade;
    flagged ones drawn apart)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from ..figures import order_cut
    orders = [orders] if np.isscalar(orders) else list(orders)
    fig, ax = plt.subplots(figsize=(8, 4.6))
    order_cut(ax, result.t, result.rpm, result.flags,
              [(f'order {k:g}', result.amplitude[:, result.orders.index(float(k))])
               for k in orders], title)
    fig.tight_layout()
    return fig


def plot_order_cut(path, result, orders, title):
    """Order cut(s) against rpm (a run-up or coast-down) or against time (a steady record),
    written to ``path`` (PNG)."""
    import matplotlib.pyplot as plt
    fig = order_cut_figure(result, orders, title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def read_pitches(path, teeth):
    """The tooth calibration CSV ``tooth,pitch_rad``: ``teeth`` finite positive pitches [rad]
    that sum to one revolution (within 0.1 %; scaled onto 2 pi exactly)."""
    try:
        with open(path, encoding='utf-8') as fh:
            rows = [ln.split(',') for ln in fh.read().splitlines()[1:] if ln.strip()]
        pitches = np.array([float(r[1]) for r in rows])
    except (OSError, UnicodeDecodeError, ValueError, IndexError):
        raise DmfCpvaError(f'--calibration {path}: not a CSV tooth,pitch_rad (a header, then '
                           f'one tooth number and pitch in rad per row)') from None
    if len(pitches) != teeth or not np.all(np.isfinite(pitches) & (pitches > 0)):
        raise DmfCpvaError(f'--calibration {path}: {len(pitches)} pitches; expected {teeth} '
                           f'finite positive pitches (--teeth {teeth})')
    # the pitches go once round the wheel: a sum off by rounding (a CSV of 6 decimals) is
    # scaled onto 2 pi, one off by more is not a calibration of this wheel
    total = float(np.sum(pitches))
    if abs(total / (2.0 * math.pi) - 1.0) > 1e-3:
        raise DmfCpvaError(f'--calibration {path}: the {teeth} pitches sum to {total:.6g} rad; '
                           f'expected 2 pi = {2.0 * math.pi:.6g} rad (one revolution) within '
                           f'0.1 %')
    return pitches * (2.0 * math.pi / total)

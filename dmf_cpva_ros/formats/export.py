"""Tracking results out: CSV, UFF type 58 (pyuff) and ASAM MDF4 (asammdf); the format from
the output's extension (``.csv``, ``.uff`` / ``.unv``, ``.mf4`` / ``.mdf``).

The results are a :class:`Results` table, one row per estimate, columns as on the
``/dmf/orders`` topic (:func:`topics.order_fields`): ``t_s`` (window centre), ``rpm`` (mean
speed over the window), ``flags``, ``overall_J8_rad_s2`` (half peak-to-peak of the
acceleration in the window), per order ``o<k>_J8_rad_s2`` and, with a gearbox channel,
``overall_J10_rad_s2``, ``o<k>_J10_rad_s2``, ``o<k>_attenuation_pct``.

- CSV: that table.
- UFF: per quantity one record against time (abscissa data type 17, s; every estimate) and
  one against speed (abscissa 19, rpm; the clean estimates sorted by speed, the order cut),
  plus rpm and flags against time; type 58b (binary), double precision, uneven abscissa
  (an estimate without a value is left out of its record, not written as 0).
- MDF (``.mf4``: 4.10, ``.mdf``: 3.30): one channel group, time master = ``t_s``, one
  channel per column with its unit (``rpm``, ``rad/s^2``, ``%``); the order cut against speed
  is a channel plotted over the ``rpm`` channel.
- Every format is written under a temporary name beside ``path`` and renamed when complete.
"""
import csv
from dataclasses import dataclass
import os

import numpy as np

from ..errors import DmfCpvaError

FORMATS = {'.csv': 'csv', '.uff': 'uff', '.unv': 'uff', '.mf4': 'mdf', '.mdf': 'mdf'}
# UFF data-type codes (abscissa / ordinate specific data type) and function types
UFF_GENERAL, UFF_ACCEL, UFF_TIME, UFF_RPM = 0, 12, 17, 19
UFF_TIME_RESPONSE = 1          # pyuff writes function types 0-4, 6, 9 (no 27, order)


@dataclass
class Results:
    columns: dict            # name -> 1-D array, in output order
    units: dict              # name -> unit string
    meta: dict               # what was tracked: source, channels, settings

    @property
    def n(self):
        return len(self.columns['t_s'])


def unit_of(name):
    if name == 't_s':
        return 's'
    if name == 'rpm':
        return 'rpm'
    if name == 'flags':
        return ''
    if name.endswith('_pct'):
        return '%'
    return 'rad/s^2'


def make_results(columns, meta=None):
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    return Results(cols, {k: unit_of(k) for k in cols}, dict(meta or {}))


def output_format(path):
    ext = os.path.splitext(path)[1].lower()
    if ext not in FORMATS:
        raise DmfCpvaError(f'--out {path}: unknown extension {ext or "(none)"!r}; expected '
                           f'{", ".join(sorted(FORMATS))}')
    return FORMATS[ext]


def write(path, res):
    """Write ``res`` in the format of the extension; returns the format name."""
    fmt = output_format(path)
    folder, base = os.path.split(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    # written beside it under a temporary name and renamed when complete: a failed or
    # interrupted write leaves no file that looks like a result (nor half of an old one)
    ext = os.path.splitext(base)[1]
    part = os.path.join(folder, f'.{base}.{os.getpid()}.partial{ext}')
    try:
        write_format(part, res, fmt)
        os.replace(part, path)
    except BaseException:
        if os.path.exists(part):
            os.remove(part)
        raise
    return fmt


def write_format(path, res, fmt):
    """Write ``res`` to ``path`` as ``fmt`` (csv, uff, mdf) directly, no temporary: for a
    caller that writes through its own (:func:`..outputs.atomic_set`)."""
    {'csv': write_csv, 'uff': write_uff, 'mdf': write_mdf}[fmt](path, res)


def write_csv(path, res):
    names = list(res.columns)
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(names)
        for i in range(res.n):
            w.writerow([_csv_value(k, res.columns[k][i]) for k in names])


def _csv_value(name, v):
    """flags as an integer; times in full (a recording's clock may start at 1e5 s or more,
    where 9 significant digits are milliseconds); the rest to 9 significant digits."""
    if name == 'flags':
        return str(int(v))
    if name == 't_s':
        return repr(float(v))
    return f'{v:.9g}'


def _quantities(res):
    return [k for k in res.columns if k not in ('t_s', 'rpm', 'flags')]


def write_uff(path, res):
    import pyuff
    t = res.columns['t_s']
    rpm = res.columns['rpm']
    ok = (res.columns['flags'] == 0) & np.isfinite(rpm)
    order = np.argsort(rpm[ok], kind='stable')
    sets = []
    node = 1

    def record(name, x, y, x_type, x_unit, y_type, y_unit, func):
        nonlocal node
        # uneven abscissa: an estimate without a value (NaN: no signal, J8 amplitude 0 for
        # the attenuation) is left out rather than written as a number another tool plots
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        keep = np.isfinite(x) & np.isfinite(y)
        if keep.sum() < 2:
            return
        x, y = x[keep], y[keep]
        sets.append(pyuff.prepare_58(
            binary=1, id1=name[:80], id2=os.path.basename(str(res.meta.get('source', '')))[:80],
            id3='dmf_cpva_ros order tracking', func_type=func, rsp_node=node, rsp_dir=0,
            ref_node=0, ref_dir=0, rsp_ent_name=name.split()[0][:10], ref_ent_name='NONE',
            abscissa_spacing=0, abscissa_spec_data_type=x_type, abscissa_axis_units_lab=x_unit,
            ordinate_spec_data_type=y_type, ordinate_axis_units_lab=y_unit,
            x=np.asarray(x, dtype=float), data=np.asarray(y, dtype=float),
            orddenom_spec_data_type=0, z_axis_spec_data_type=0))
        node += 1

    record('rpm vs time', t, rpm, UFF_TIME, 's', UFF_RPM, 'rpm', UFF_TIME_RESPONSE)
    record('flags vs time', t, res.columns['flags'], UFF_TIME, 's', UFF_GENERAL, '',
           UFF_TIME_RESPONSE)
    for q in _quantities(res):
        unit = res.units[q]
        y_type = UFF_ACCEL if unit == 'rad/s^2' else UFF_GENERAL
        y = res.columns[q]
        record(f'{q} vs time', t, y, UFF_TIME, 's', y_type, unit,
               UFF_TIME_RESPONSE)
        if ok.any():
            record(f'{q} vs rpm', rpm[ok][order], y[ok][order], UFF_RPM, 'rpm',
                   y_type, unit, UFF_GENERAL)
    # pyuff 2.5.8 truncates a 58b set written in mode 'overwrite' (it reopens the file 'wb'
    # between header and data): add every set to a new file instead
    if os.path.exists(path):
        os.remove(path)
    try:
        pyuff.UFF(path).write_sets(sets, mode='add')
    except Exception as err:          # pyuff raises bare Exceptions on bad values
        cause = err
        while cause is not None and not isinstance(cause, OSError):
            cause = cause.__context__
        if cause is not None:
            # and on a full disk too ("Error writing data-set #58", its OSError as the
            # context): that one, for the caller's "writing failed (No space left on device)"
            raise cause from None
        raise DmfCpvaError(f'{path}: writing UFF failed ({err})') from None
    _fix_58b_sizes(path, [len(s['data']) for s in sets])


def _fix_58b_sizes(path, points):
    """Put the true byte count into each 58b header pyuff wrote.

    The 58b identifier line (``    58b     1     2          11        3136 ...``) gives the
    number of binary bytes that follow the 11 ASCII lines; a reader that follows the format
    (the closing ``    -1`` right after that many bytes) reads exactly those.  pyuff 2.5.8
    writes ``num_pts * 8`` there for real double data, but an uneven abscissa stores each
    point as an (abscissa, ordinate) pair of doubles, 16 bytes: every record said it held
    half its data.  ``points`` are the records' point counts, in file order."""
    with open(path, 'rb') as fh:
        data = bytearray(fh.read())
    pos = 0
    for n in points:
        start = data.index(b'    58b', pos)
        line_end = data.index(b'\n', start)
        body = start
        for _ in range(12):                       # the 58b line and the 11 ASCII lines
            body = data.index(b'\n', body) + 1
        size = 16 * n                             # (x, y) doubles per point, uneven
        if data[body + size:body + size + 6] != b'    -1' or line_end - start < 43:
            raise DmfCpvaError(f'{path}: writing UFF failed (a 58b record of {n} points is '
                               f'not {size} bytes long)')
        data[start + 31:start + 43] = b'%12d' % size
        pos = body + size
    with open(path, 'wb') as fh:
        fh.write(data)


def write_mdf(path, res):
    import datetime as dt

    from asammdf import MDF, Signal
    t = res.columns['t_s']
    if res.n < 1 or np.any(np.diff(t) <= 0):
        raise DmfCpvaError(f'{path}: MDF needs increasing estimate times')
    sigs = []
    for k, v in res.columns.items():
        if k == 't_s':
            continue
        samples = v.astype(np.uint32) if k == 'flags' else v
        sigs.append(Signal(samples=samples, timestamps=t, name=k, unit=res.units[k],
                           comment=_comment(k)))
    # asammdf names the file by its version (4.x: .mf4, 3.x: .mdf, whatever was asked):
    # .mdf is written as MDF 3.30, as the tools that want that extension expect
    version = '3.30' if path.lower().endswith('.mdf') else '4.10'
    mdf = MDF(version=version)
    # the channels' times are relative to the header's start: the recording's own, not the
    # moment of the export (asammdf's default), or every absolute time is wrong; where the
    # recording has none (simulation time, a CSV or UFF file without one) the epoch,
    # 1970-01-01 00:00 UTC, which no tool takes for a real date
    start = _start_time(res.meta.get('start_time'))
    mdf.header.start_time = start if start is not None else \
        dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
    mdf.append(sigs, comment='dmf_cpva_ros order tracking: estimates over time (window '
                             'centre); order cuts vs speed = a channel over rpm; source '
                             f'{res.meta.get("source", "")}')
    try:
        saved = str(mdf.save(path, overwrite=True))
    finally:
        mdf.close()
    if os.path.abspath(saved) != os.path.abspath(path):
        os.replace(saved, path)


def _start_time(text):
    """The recording's start (an ISO time, as the readers take it from an MDF header or an
    imported bag's custom_data) as an aware datetime, or None where it is unknown."""
    import datetime as dt
    try:
        start = dt.datetime.fromisoformat(str(text or ''))
    except ValueError:
        return None
    return start if start.tzinfo is not None else start.replace(tzinfo=dt.timezone.utc)


def _comment(name):
    if name == 'rpm':
        return 'mean speed over the tracking window'
    if name == 'flags':
        return 'bit 0 dropout, 1 no signal, 2 bad input, 3 below minimum speed'
    if name.startswith('overall'):
        return 'half peak-to-peak of the angular acceleration in the window'
    if name.endswith('_pct'):
        return 'attenuation J8 -> J10: 100 (1 - A10 / A8)'
    return 'order amplitude, half peak-to-peak of the angular acceleration'

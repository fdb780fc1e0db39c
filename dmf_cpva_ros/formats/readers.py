"""Vehicle-test recordings in: ASAM MDF4 / MDF3 (asammdf), UFF type 58 / 58b (pyuff), the
project's CSVs (:mod:`.csv_files`); no ROS.

The format is told by the file's content (MDF identification block ``MDF     `` or
``UnFinMF ``; UFF: a ``-1`` delimiter line then a dataset number; CSV: a ``t_s`` header), not
by its extension.  A channel is picked by name and becomes a :class:`Channel` of one of three
kinds, decided by its unit (read from the file's metadata):

- ``speed``: rpm (``rpm``, ``1/min``, ``rev/min``, ``U/min``), rad/s, rev/s, deg/s -> rad/s;
- ``edges``: tooth-edge times (``s``, ``ms``, ``us``, ``ns``) -> s;
- ``voltage``: an analog pickup / tacho (``V``, ``mV``) -> V, edges found by
  :mod:`..measure.analog`.

Any other unit is refused, naming the channel and the unit.  :func:`speed_pair` turns one or
two channels into speeds on the common 2 kHz time line of the tacho chain (:mod:`..measure.tacho`).
"""
import contextlib
from dataclasses import dataclass, field
import gc
import math
import os
import sys

import numpy as np

from ..errors import SignalError
from ..units import DEG_TO_RAD, RPM_TO_RAD_S
from . import BAG_FILES

FS = 2000.0            # the tacho chain's output rate [Hz]
BANDWIDTH = 800.0      # and its anti-alias bandwidth [Hz]
RESAMPLE_MARGIN = 5.0  # a speed channel sampled below 2 FS carries orders up to fs / 5

SPEED_UNITS = {'rpm': RPM_TO_RAD_S, '1/min': RPM_TO_RAD_S, 'rev/min': RPM_TO_RAD_S,
               'r/min': RPM_TO_RAD_S, 'u/min': RPM_TO_RAD_S, 'min^-1': RPM_TO_RAD_S,
               'min-1': RPM_TO_RAD_S, 'rad/s': 1.0, 'rad/sec': 1.0, 'rad s^-1': 1.0,
               'rad*s^-1': 1.0, 'rev/s': 2.0 * math.pi, 'rps': 2.0 * math.pi,
               'deg/s': DEG_TO_RAD, '°/s': DEG_TO_RAD}
TIME_UNITS = {'s': 1.0, 'sec': 1.0, 'ms': 1e-3, 'us': 1e-6, 'µs': 1e-6, 'μs': 1e-6,
              'ns': 1e-9}    # ns: counter cards' edge stamps, int64 time masters
VOLT_UNITS = {'v': 1.0, 'mv': 1e-3, 'volt': 1.0}
UFF_FUNCTIONS = {2: 'an auto spectrum', 3: 'a cross spectrum', 4: 'a frequency response '
                 'function', 5: 'a transmissibility', 6: 'a coherence', 7: 'an auto '
                 'correlation', 8: 'a cross correlation', 9: 'a power spectral density',
                 10: 'an energy spectral density', 11: 'a probability density function',
                 12: 'a spectrum', 13: 'a cumulative frequency distribution', 14: 'a '
                 'peaks valley', 15: 'a stress/cycles', 16: 'a strain/cycles', 17: 'an orbit',
                 18: 'a mode indicator function', 19: 'a force pattern', 20: 'a partial power',
                 21: 'a partial coherence', 22: 'an eigenvalue', 23: 'an eigenvector',
                 24: 'a shock response spectrum', 25: 'a finite impulse response filter',
                 26: 'a multiple coherence', 27: 'an order function', 28: 'a phase '
                 'compensation'}
UFF_DATA_TYPE_UNITS = {19: 'rpm', 17: 's'}     # UFF specific data types with one unit
TIME_COLUMNS = ('time', 't', 'zeit', 'timestamp', 'times')   # a CSV's time column, no unit
KNOWN_UNITS = ('rpm, 1/min, rad/s, rev/s, deg/s (speed), s, ms, us, ns (edge times), V, mV '
               '(voltage)')


@dataclass
class Channel:
    """One signal of a recording, converted to SI: ``t`` [s] the time base (None for edge
    times, whose values are the times), ``values`` in rad/s, s or V."""

    name: str
    kind: str              # speed | edges | voltage
    unit: str              # as written in the file
    values: np.ndarray
    t: np.ndarray = None
    source: str = ''
    info: dict = field(default_factory=dict)


def unit_kind(unit):
    """(kind, factor to SI) for a unit string, or None."""
    u = (unit or '').strip().lower().replace(' ', '')
    # '[rpm]' and '(rpm)' as loggers bracket units; 'min⁻¹', 'rad·s⁻¹' as DIN writes them
    u = u.strip('[]()').replace('⁻¹', '^-1').replace('·', '*')
    for table, kind in ((SPEED_UNITS, 'speed'), (TIME_UNITS, 'edges'), (VOLT_UNITS, 'voltage')):
        if u in {k.replace(' ', '') for k in table}:
            return kind, {k.replace(' ', ''): v for k, v in table.items()}[u]
    return None


# -------------------------------------------------------------------------------------------
# format detection
# -------------------------------------------------------------------------------------------
def detect_format(path):
    """'bag' | 'mdf' | 'uff' | 'csv' by content; a one-line :class:`SignalError` otherwise."""
    if os.path.isdir(path):
        # a bag directory, with or without metadata.yaml (the bag reader takes both; one
        # killed before it wrote metadata.yaml gets the reader's hint to repair it)
        if os.path.isfile(os.path.join(path, 'metadata.yaml')) or any(
                f.endswith(BAG_FILES) for f in os.listdir(path)):
            return 'bag'
        raise SignalError(f'{path}: a directory but not a bag (no metadata.yaml and no .mcap '
                          f'or .db3 file)')
    if not os.path.isfile(path):
        raise SignalError(f'{path}: no such file or bag directory (it does not exist)')
    try:
        with open(path, 'rb') as fh:
            head = fh.read(4096)
    except OSError as err:
        raise SignalError(f'{path}: cannot read: {err.strerror}') from None
    if not head:
        raise SignalError(f'{path}: empty file')
    if head[:8] in (b'MDF     ', b'UnFinMF '):
        return 'mdf'
    if head.startswith(b'\x89MCAP') or path.lower().endswith(BAG_FILES):
        return 'bag'          # a bare storage file; the bag reader names what is wrong in it
    lines = head.split(b'\n')
    nonblank = [ln.strip() for ln in lines if ln.strip()]
    if len(nonblank) >= 2 and nonblank[0] == b'-1':
        tok = nonblank[1].split()[:1]
        if tok and tok[0].rstrip(b'b').isdigit():
            return 'uff'
    if head.lstrip(b'\xef\xbb\xbf').lstrip().startswith(b't_s'):
        return 'csv'
    if head[:2] in (b'\xff\xfe', b'\xfe\xff'):
        # UTF-16 with its byte-order mark: a spreadsheet's "Unicode text" export
        return 'csv'
    try:
        text = head.decode('utf-8')
    except UnicodeDecodeError:
        text = None
    if text is not None and (path.lower().endswith('.csv') or ',' in text.split('\n')[0]
                             or text.lstrip('\ufeff').startswith(('sep=', '"sep='))):
        return 'csv'          # a CSV with another header: io.read_signal_csv names it
    from ..bag.reader import ROS1_MAGIC, ros1_bag_error
    if head.startswith(ROS1_MAGIC):
        raise SignalError(ros1_bag_error(path))
    shown = head[:8]
    raise SignalError(f'{path}: not an MDF, UFF or CSV recording (starts with {shown!r}); '
                      f'expected ASAM MDF 3/4, UFF type 58/58b, or a CSV with header t_s')


def is_bag(path):
    """Whether ``path`` is a bag (a bag directory or a bare storage file), told by its content
    as :func:`detect_format` tells it (an MCAP file named ``run.bin`` is one); by its name
    where it cannot be read (no such file, a directory that is not one: the bag reader then
    names what is wrong)."""
    try:
        return detect_format(path) == 'bag'
    except SignalError:
        return os.path.isdir(path) or path.lower().endswith(BAG_FILES)


# -------------------------------------------------------------------------------------------
# readers
# -------------------------------------------------------------------------------------------
class Recording:
    """An opened recording: ``names`` (channel names in file order), :meth:`channel`."""

    def __init__(self, path, unit=None):
        self.path = path
        self.unit = unit               # --unit: for a channel the file gives no unit
        self.format = detect_format(path)
        if self.format == 'bag':
            raise SignalError(f'{path}: a bag directory; read it with --topic (track) or '
                              f'replay it (dmf-cpva replay)')
        self._entries = {}             # name -> loader
        self._ambiguous = {}           # MDF: a name in several groups -> its NAME@GROUP keys
        self._aliases = {}             # MDF: NAME\\SOURCE -> SOURCE.NAME, not listed
        self._by_source = {}           # MDF: an ambiguous name -> its SOURCE.NAME keys
        self.start_time = ''
        getattr(self, f'_open_{self.format}')()
        self.names = list(self._entries)

    def channel(self, name, role='channel', lenient=False, command='track'):
        if name is None:
            if len(self.names) == 1:
                name = self.names[0]
            else:
                raise SignalError(f'{self.path}: choose the {role} by name (--{role} NAME); '
                                  f'channels: {", ".join(self.names)}')
        name = self._aliases.get(name, name)
        if name in self._ambiguous:
            where = ('groups', 'NAME@GROUP') if self.format == 'mdf' else \
                ('records', 'NAME@RECORD')
            raise SignalError(f'{self.path}: channel {name!r} is in '
                              f'{len(self._ambiguous[name])} {where[0]}; choose one of '
                              f'{", ".join(self._ambiguous[name])} ({where[1]})'
                              + (f', or by its source: {", ".join(self._by_source[name])}'
                                 if name in self._by_source else ''))
        if name not in self._entries:
            cut = getattr(self, '_incomplete_set', None)
            if cut is not None and name == cut:
                raise SignalError(f'{self.path}: channel {name!r} is in the last data set, '
                                  f'which is incomplete (the file is truncated or damaged); '
                                  f'complete channels: {", ".join(self.names) or "none"}')
            note = ('; the file also ends in an incomplete data set (truncated or damaged)'
                    if cut is not None else '')
            raise SignalError(f'{self.path}: no channel {name!r}; channels: '
                              f'{", ".join(self.names) or "none"}{note}')
        ch = self._entries[name]()
        ch.source = self.path
        return _checked(ch, self.path, lenient=lenient, command=command)

    # -- MDF -------------------------------------------------------------------------------
    def _open_mdf(self):
        from asammdf import MDF
        msg = None
        with _quiet_finalizers():
            try:
                self._mdf = MDF(self.path)
            except Exception as err:       # asammdf raises many kinds on a damaged file
                msg = f'{self.path}: not a readable MDF file' + (
                    _mdf_cut_short(self.path) or
                    f' ({type(err).__name__}: {str(err)[:120]})')
        if msg:
            raise SignalError(msg)
        try:
            self.start_time = self._mdf.header.start_time.isoformat()
        except Exception:
            self.start_time = ''
        self.version = str(self._mdf.version)
        masters = getattr(self._mdf, 'masters_db', {})
        for name, places in self._mdf.channels_db.items():
            places = [(g, i) for g, i in places if masters.get(g) != i]   # not a time master
            if not places:
                continue
            if len(places) == 1:
                g, i = places[0]
                self._entries[name] = (lambda n=name, g=g, i=i: self._mdf_channel(n, g, i))
                continue
            # the same name in several groups (a speed logged by the DAQ and on CAN, at two
            # rates): each is named NAME@GROUP, and NAME alone is refused listing them
            groups = [g for g, _ in places]
            keys = [f'{name}@{g}' if groups.count(g) == 1 else f'{name}@{g}.{i}'
                    for g, i in places]
            for key, (g, i) in zip(keys, places):
                self._entries[key] = (lambda n=name, g=g, i=i, k=key:
                                      self._mdf_channel(n, g, i, k))
            self._ambiguous[name] = keys
        self._mdf_source_names(masters)

    def _mdf_source_names(self, masters):
        """``NAME\\SOURCE`` for asammdf's ``SOURCE.NAME`` (the channel's or its group's
        acquisition source), as INCA, MDA and CANape show a channel: ``EngSpd\\ECU`` was
        'no channel' in a file that stores ``EngSpd`` with the source ``ECU``.  Not listed
        (the channel list has ``SOURCE.NAME`` already).  A name in several groups is refused
        offering those, and INCA's own ``NAME\\SOURCE`` names (which asammdf also files under
        ``NAME``), as well as ``NAME@GROUP``."""
        db = self._mdf.channels_db
        for key, places in db.items():
            src, dot, name = key.partition('.')
            if '\\' in key:                # INCA's own NAME\\SOURCE, also found as NAME
                name, dot = key.partition('\\')[0], None
            if dot == '' or key not in self._entries or name not in db:
                continue
            places = {(g, i) for g, i in places if masters.get(g) != i}
            if not places or not places <= set(db[name]):
                continue
            if dot:
                self._aliases.setdefault(f'{name}\\{src}', key)
            if name in self._ambiguous:
                self._by_source.setdefault(name, []).append(key)

    def _mdf_channel(self, name, group, index, key=None):
        label = key or name
        scale = self._mdf_time_scale(group, label)
        try:
            # the invalidation bits kept (asammdf would drop the invalid samples, leaving
            # holes that look like a DAQ dropout): an invalid sample becomes NaN below
            sig = self._mdf.get(name, group=group, index=index, ignore_invalidation_bits=True)
        except Exception as err:
            raise SignalError(f'{self.path}: channel {label!r} cannot be read '
                              f'({type(err).__name__}: {str(err)[:120]})') from None
        samples = np.asarray(sig.samples)
        if samples.dtype.kind in 'SUO':
            raise SignalError(f'{self.path}: channel {label!r} holds text values (a value-to-'
                              f'text conversion: a status channel), not a measured signal')
        invalid = getattr(sig, 'invalidation_bits', None)
        if invalid is not None:
            invalid = np.asarray(invalid, dtype=bool)
        if invalid is not None and invalid.any() and invalid.shape == samples.shape:
            samples = samples.astype(float)
            samples[invalid] = np.nan
        else:
            invalid = None
        unit = sig.unit
        if not str(unit or '').strip():
            # MDF 4: a channel without a unit of its own takes its conversion's (cc_md_unit),
            # which Signal.unit leaves out and get_channel_unit gives
            try:
                unit = self._mdf.get_channel_unit(name, group, index) or unit
            except Exception:
                pass
        ch = _make_channel(label, unit, samples, np.asarray(sig.timestamps) * scale,
                           self.path, self.unit)
        if invalid is not None:
            ch.info['invalid'] = invalid
        return ch

    def _mdf_time_scale(self, group, label):
        """The factor from the group's master channel to s: its unit (``ms`` masters exist),
        refused when the master is an angle, a distance or a plain index."""
        i = getattr(self._mdf, 'masters_db', {}).get(group)
        if i is None:
            return 1.0
        try:
            ch = self._mdf.groups[group].channels[i]
            sync = int(getattr(ch, 'sync_type', 1))
            unit = self._mdf.get_channel_unit(ch.name, group, i) or ''
        except Exception:
            return 1.0
        what = {2: 'an angle', 3: 'a distance', 4: 'a record index'}.get(sync)
        kind = unit_kind(unit) if unit.strip() else ('edges', 1.0)
        if what is None and (kind is None or kind[0] != 'edges'):
            what = 'not a time'
        if what:
            raise SignalError(f'{self.path}: channel {label!r} has no usable time base (the '
                              f'master channel {ch.name!r} of group {group} is {what}, unit '
                              f'{unit!r}; expected time in s)')
        return kind[1]

    # -- UFF -------------------------------------------------------------------------------
    def _open_uff(self):
        try:
            import pyuff
            uff = pyuff.UFF(self.path)
            types = list(uff.get_set_types())
            sets = [(k, _uff58(uff, k)) for k, t in enumerate(types) if int(t) == 58]
        except Exception as err:
            raise SignalError(f'{self.path}: not a readable UFF file ({type(err).__name__}: '
                              f'{str(err)[:120]})') from None
        if not types:
            raise SignalError(f'{self.path}: no complete UFF data set (truncated or damaged '
                              f'file)')
        self._incomplete_set = _uff_incomplete_tail(self.path, uff)
        if not sets:
            raise SignalError(f'{self.path}: UFF without type-58 data sets (types '
                              f'{sorted({int(t) for t in types})})')
        named = [(name, k, s) for name, (k, s) in zip(_uff_names([s for _, s in sets]), sets)]
        names = [n for n, _, _ in named]
        for name, k, s in named:
            if names.count(name) == 1:
                self._entries[name] = (lambda n=name, s=s: self._uff_channel(n, s))
                continue
            # the same ID line 1 on several records (runs, directions, a channel logged
            # twice): each is NAME@RECORD (its index in the file), NAME alone is refused
            key = f'{name}@{k}'
            self._entries[key] = (lambda n=key, s=s: self._uff_channel(n, s))
            self._ambiguous.setdefault(name, []).append(key)

    def _uff_channel(self, name, s):
        if int(s.get('abscissa_spec_data_type', 0)) not in (0, 17):
            raise SignalError(f'{self.path}: channel {name!r} has no usable time base (abscissa '
                              f'data type {s.get("abscissa_spec_data_type")}, unit '
                              f'{str(s.get("abscissa_axis_units_lab", "")).strip()!r}; '
                              f'expected time in s)')
        x_unit = str(s.get('abscissa_axis_units_lab', '')).strip()
        # UFF's 'NONE' is no label, as blank is (pyuff writes it when given none): the
        # abscissa is then the time in s of a time response (data type 17 or 0); it was
        # refused as 'abscissa unit 'NONE'; expected s'
        xk = unit_kind(x_unit) if x_unit.upper() not in ('', 'NONE') else ('edges', 1.0)
        if xk is None or xk[0] != 'edges':
            raise SignalError(f'{self.path}: channel {name!r} has no usable time base (abscissa '
                              f'unit {x_unit!r}; expected s)')
        # a spectrum, an FRF ... whose abscissa does not say so (data type 0, no unit)
        func = int(s.get('func_type', 0) or 0)
        if func not in (0, 1):
            what = UFF_FUNCTIONS.get(func, 'an unknown function')
            raise SignalError(f'{self.path}: channel {name!r} is {what} (UFF 58 function type '
                              f'{func}), not a time signal; expected function type 1 (time '
                              f'response) or 0 (general)')
        x = np.asarray(s.get('x'), dtype=float) * xk[1]
        data = np.asarray(s.get('data'))
        if np.iscomplexobj(data):
            raise SignalError(f'{self.path}: channel {name!r} holds complex values, not a '
                              f'time signal')
        x, data = _uff_points(self.path, name, s, x, data)
        unit = str(s.get('ordinate_axis_units_lab', '')).strip()
        if not unit or unit.upper() == 'NONE':
            # no unit label: the ordinate's specific data type may still say what it is
            # (UFF data type 19 rpm, 17 time): a speed or edge times written without a label
            unit = UFF_DATA_TYPE_UNITS.get(int(s.get('ordinate_spec_data_type', 0) or 0),
                                           unit)
        ch = _make_channel(name, unit, data, x, self.path, self.unit)
        if int(s.get('abscissa_spacing', 1) or 0) == 0 and not int(s.get('binary', 0) or 0):
            # an uneven abscissa in ASCII: each time in E13.5, 6 significant digits
            ch.info['stamp_hint'] = ('; an ASCII UFF 58 writes each time of an uneven '
                                     'abscissa with 6 significant digits (E13.5: 1 ms steps '
                                     'from 100 s on, 10 ms from 1000 s): write such a record '
                                     'with even spacing or as binary 58b')
        return ch

    # -- CSV ------------------------------------------------------------------------------
    def _open_csv(self):
        from .csv_files import is_project_csv, read_signal_csv
        if not is_project_csv(self.path):
            return self._open_csv_table()
        kind, t, omega, flags = read_signal_csv(self.path)
        if kind == 'edges':
            self._entries['t_s'] = lambda: Channel('t_s', 'edges', 's', t)
        else:
            self._entries['omega_rad_s'] = lambda: Channel(
                'omega_rad_s', 'speed', 'rad/s', omega, t, info={'flags': flags})

    def _open_csv_table(self):
        """Another tool's table (``Time [s],EngSpd [rpm],GbxSpd [rpm]``): its time column
        (the first in a time unit, or one named time / t / Zeit without a unit, in s) and
        every other column a channel of its unit, as an MDF group's."""
        from .csv_files import read_table_csv
        names, units, data = read_table_csv(self.path)
        k = next((i for i, u in enumerate(units) if u and (unit_kind(u) or ('',))[0] ==
                  'edges'), None)
        if k is None:
            k = next((i for i, (n, u) in enumerate(zip(names, units))
                      if not u and n.lower() in TIME_COLUMNS), None)
        if k is None:
            shown = ', '.join(f'{n} [{u}]' if u else n for n, u in zip(names, units))
            raise SignalError(f'{self.path}: no time column among {shown}; expected one in '
                              f's, ms, us or ns (Time [s]), or the header t_s,omega_rad_s '
                              f'the package writes')
        t = data[:, k] * (unit_kind(units[k])[1] if units[k] else 1.0)
        for i, (name, unit) in enumerate(zip(names, units)):
            if i != k:
                self._entries[name] = (lambda n=name, u=unit, i=i: _make_channel(
                    n, u, data[:, i], t, self.path, self.unit))


def _mdf_cut_short(path):
    """', cut short (...)' when the MDF file links to a block beyond its end, '' otherwise.
    A logger or a copy that did not finish leaves such a file: asammdf said only 'seek out
    of range'.  MDF 4: every block reachable from the header (id, length, links: the format's
    common block header) must lie inside the file; MDF 3, whose blocks' links differ by
    type: the header's (asammdf and most loggers write the data groups last)."""
    import struct
    try:
        size = os.path.getsize(path)
        with open(path, 'rb') as fh:
            head = fh.read(64 + 24)
            if head[64:68] == b'##HD':
                return _mdf4_beyond(fh, size)
            if head[64:66] == b'HD':
                beyond = max(struct.unpack_from('<3I', head, 68))
                return _cut_line(beyond, size) if beyond >= size else ''
    except (OSError, struct.error):
        pass
    return ''


def _cut_line(beyond, size):
    return (f', cut short: it links to byte {beyond} and the file ends at byte {size} (a '
            f'recording that did not finish, or a partial copy)')


def _mdf4_beyond(fh, size, limit=200000):
    """:func:`_mdf_cut_short` of an MDF 4 file: its blocks walked from the header along their
    links (at most ``limit`` blocks: a huge file is not read through for an error line)."""
    import struct
    todo, seen = [64], set()
    while todo and len(seen) < limit:
        at = todo.pop()
        if at in seen:
            continue
        seen.add(at)
        if at + 24 > size:
            return _cut_line(at, size)
        fh.seek(at)
        head = fh.read(24)
        if head[:2] != b'##':
            return ''                     # not a block where a link points: damaged, not cut
        length, n = struct.unpack_from('<QQ', head, 8)
        if at + length > size:
            return _cut_line(at + length - 1, size)
        if n > (length - 24) // 8:
            return ''
        todo.extend(x for x in struct.unpack(f'<{n}Q', fh.read(8 * n)) if x)
    return ''


def _uff_names(sets):
    """The channel name of each 58 record: its ID line 1, or where that is blank or UFF's
    ``NONE`` (pyuff's default, and test-lab exports that name a channel only by its point)
    ``node N`` by its response node, ``node N:D`` with its direction code D where that node
    has records in several directions.  They were all called ``NONE`` (``NONE@0``,
    ``NONE@1``: the two shafts told apart by their order in the file only)."""
    def id1(s):
        text = str(s.get('id1', '') or '').strip()
        return '' if text.upper() == 'NONE' else text
    def node(s):
        return s.get('rsp_node'), s.get('rsp_dir')
    dirs = {}
    for s in sets:
        if not id1(s):
            dirs.setdefault(node(s)[0], set()).add(node(s)[1])
    names = []
    for s in sets:
        n, d = node(s)
        names.append(id1(s) or (f'node {n}' if len(dirs[n]) == 1 else f'node {n}:{d}'))
    return names


def _uff_points(path, name, s, x, data):
    """A record's values checked against the point count of its header: pyuff reads
    whatever the data block holds, so a 58b record whose bytes are not those its header
    describes (doubles under a single-precision header, as pyuff 2.5.8 itself writes 58b with
    ``force_double=False``; a damaged block) came back with twice the points, a time axis twice
    as long and values made of half doubles: tracked, or refused for a 'non-finite value'.
    Padding zeros short of a line after the last point (pyuff issue 22) are dropped."""
    try:
        n = int(s.get('num_pts'))
    except (TypeError, ValueError):
        return x, data
    if data.size == n:
        return x, data
    if n < data.size < n + 6 and not np.any(data[n:]) and x.size >= n:
        return x[:n], data[:n]
    what = ''
    if int(s.get('binary', 0) or 0):
        ord_type = int(s.get('ord_data_type', 0) or 0)
        width = 4 if ord_type in (2, 5) else 8
        per = width * (1 if int(s.get('abscissa_spacing', 1) or 0) else 2)
        size = data.size * per
        what = (f' (its 58b data block is {size} bytes, {size / n:g} a point, where ordinate '
                f'data type {ord_type}, {"single" if width == 4 else "double"} precision, '
                f'is {per}' + (': doubles under a single-precision header, as pyuff 2.5.8 '
                               'writes 58b' if width == 4 and data.size == 2 * n else '') + ')')
    raise SignalError(f'{path}: channel {name!r}: the UFF 58 record holds {data.size} '
                      f'values where its header says {n} points{what}; the file is damaged '
                      f'or its header does not describe its data')


def _uff58(uff, k):
    """Data set ``k`` (a 58) as pyuff reads it, or, where pyuff cannot, an ASCII record whose
    numbers are laid out otherwise than the format's fixed fields: some tools write an
    uneven abscissa as E20.12 like the ordinate, or one pair a line (pyuff slices the
    2(E13.5,E20.12) columns and fails on those).  The numbers are then read as the
    blank-separated fields they are (Fortran D exponents too); pyuff's error stands when
    that does not give the record's point count either."""
    try:
        return uff.read_sets(k)
    except Exception:
        try:
            s = uff.read_sets(k, header_only=True)
            values = None if int(s.get('binary', 0) or 0) else _uff58_numbers(uff, k, s)
        except Exception:
            values = None
        if values is None:
            raise
    n = int(s['num_pts'])
    if int(s['abscissa_spacing']):
        s['x'] = float(s['abscissa_min']) + np.arange(n) * float(s['abscissa_inc'])
        s['data'] = values[:n]
    else:
        s['x'], s['data'] = values[0:2 * n:2], values[1:2 * n:2]
    return s


def _uff58_numbers(uff, k, s):
    """The data values of ASCII 58 record ``k`` (header ``s``) split at blanks, or None."""
    if int(s.get('ord_data_type', 0)) not in (2, 4):
        return None                          # complex data: refused as not a time signal
    start, end = (int(v) for v in uff._block_ind[k])
    with open(uff._filename, 'rb') as fh:
        fh.seek(start)
        block = fh.read(end - start + 1)
    lines = block.decode('latin-1').splitlines()[13:]
    while lines and lines[-1].strip() in ('', '-1'):
        lines.pop()
    try:
        values = np.array([float(v.replace('D', 'E').replace('d', 'e'))
                           for ln in lines for v in ln.split()])
    except ValueError:
        return None
    need = int(s['num_pts']) * (1 if int(s['abscissa_spacing']) else 2)
    # a record may end in padding zeros up to a full line (pyuff issue 22), never short
    if values.size < need or values.size >= need + 6:
        return None
    return values


def _uff_incomplete_tail(path, uff):
    """The ID line 1 of a data set the file ends in without its closing ``-1`` (a truncated
    file: pyuff reads the complete sets and drops that one silently), '' when its ID line is
    cut too, None when the file ends after a complete set."""
    try:
        ends = getattr(uff, '_block_ind', None)
        if ends is None or not len(ends):
            return None
        with open(path, 'rb') as fh:
            fh.seek(int(ends[-1][1]) + 7)          # past the last set's closing '    -1'
            tail = fh.read(4096)
    except (OSError, TypeError, ValueError, IndexError):
        return None
    rest = [ln for ln in tail.splitlines() if ln.strip()]
    if not rest or rest[0].strip() != b'-1':
        return None                        # nothing (or no data set) after the last set
    if len(rest) < 3:
        return ''
    return rest[2].decode('latin-1').strip()


@contextlib.contextmanager
def _quiet_finalizers():
    """asammdf's half-built MDF object fails in ``__del__`` after a failed open and would print
    an 'Exception ignored' traceback: collect it here with the unraisable hook silenced."""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda *_: None
    try:
        yield
    finally:
        gc.collect()
        sys.unraisablehook = hook


def _make_channel(name, unit, samples, t, path, fallback=None):
    """A Channel of ``samples``; ``fallback`` (--unit) is the unit of one the file gives
    none for (a blank unit, UFF's NONE)."""
    samples = np.asarray(samples)
    if samples.dtype.kind not in 'fiub' or samples.ndim != 1:
        raise SignalError(f'{path}: channel {name!r} is not a numeric 1-D signal '
                          f'(dtype {samples.dtype}, shape {samples.shape})')
    blank = str(unit or '').strip().upper() in ('', 'NONE')
    if blank and fallback:
        unit = fallback
    elif blank:
        raise SignalError(f'{path}: channel {name!r} has no unit in the file; name it with '
                          f'--unit: rpm or rad/s (a speed), s (tooth-edge times), V (a tacho '
                          f'voltage)')
    kind = unit_kind(unit)
    if kind is None:
        raise SignalError(f'{path}: channel {name!r}: unit {unit!r} cannot be converted; '
                          f'expected {KNOWN_UNITS}')
    values = samples.astype(float) * kind[1]
    if kind[0] == 'edges':
        return Channel(name, 'edges', unit, values)
    return Channel(name, kind[0], unit, values, np.asarray(t, dtype=float))


def lenient_hint(command='track'):
    """What a refusal of a bad sample or a hole adds: the flag of the command that was run
    (``track`` flags the estimates, ``import`` the samples it writes into the bag)."""
    what = 'estimates' if command == 'track' else 'samples'
    return f'; {command} --lenient bridges it, flagging the {what} around it'


LENIENT_HINT = lenient_hint('track')


def _stamp_defect(t):
    """What is wrong with time stamps ``t`` that are not finite and strictly increasing, at
    the first sample where it is (the words of tracking.core.check_speed_signal)."""
    bad = ~np.isfinite(t)
    if bad.any():
        return f'non-finite time at sample {int(np.argmax(bad))}, {int(bad.sum())} in the record'
    d = np.diff(t)
    k = int(np.nonzero(d <= 0)[0][0])
    n = int(np.count_nonzero(d <= 0))
    return (f'{"duplicate" if d[k] == 0 else "non-monotonic"} time stamp at sample {k + 1} '
            f'(t = {t[k + 1]:.6f} s after {t[k]:.6f} s), {n} in the record')


def _drop_stamps(ch):
    """--lenient: drop the samples of a speed channel whose time stamp does not increase
    (duplicates, time going back), as a CSV's are; the neighbourhood of each is flagged
    (``info['dropped']``, :func:`_bridged`).  Returns the channel's new time stamps."""
    t = ch.t
    keep = t > np.maximum.accumulate(np.r_[-np.inf, t[:-1]])
    gone = np.nonzero(~keep)[0]
    kept = np.nonzero(keep)[0]
    after = np.minimum(np.searchsorted(kept, gone), len(kept) - 1)
    ch.info['dropped'] = [(float(t[kept[max(a - 1, 0)]]), float(t[kept[a]])) for a in after]
    for key, value in list(ch.info.items()):       # per-sample marks follow their samples
        if isinstance(value, np.ndarray) and value.shape[:1] == t.shape:
            ch.info[key] = value[keep]
    ch.values, ch.t = ch.values[keep], t[keep]
    return ch.t


def _checked(ch, path, lenient=False, command='track'):
    """Time base checks: finite, strictly increasing, uniform enough to be a sampled signal.
    ``lenient`` (track / import --lenient) lets a speed channel through with non-finite values,
    holes in its time stamps (dropped samples) and stamps that do not increase (those samples
    dropped), marked in ``info['bad']`` / ``info['holes']`` / ``info['dropped']`` for
    :func:`channel_speed` to flag; ``command`` is the one named in the
    refusal's hint."""
    if ch.kind == 'edges':
        e = ch.values
        if e.size < 8:
            raise SignalError(f'{path}: channel {ch.name!r}: {e.size} edge times; need at '
                              f'least 8')
        if not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
            raise SignalError(f'{path}: channel {ch.name!r}: edge times are not finite and '
                              f'strictly increasing')
        return ch
    t = ch.t
    if ch.values.size < 8:
        raise SignalError(f'{path}: channel {ch.name!r} has {ch.values.size} sample'
                          f'{"" if ch.values.size == 1 else "s"}; a sampled signal needs at '
                          f'least 8')
    if t is None or t.size != ch.values.size:
        raise SignalError(f'{path}: channel {ch.name!r} has no usable time base '
                          f'({0 if t is None else t.size} time stamps for {ch.values.size} '
                          f'samples)')
    d = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(d <= 0):
        finite = bool(np.all(np.isfinite(t)))
        if not (lenient and ch.kind == 'speed' and finite):
            raise SignalError(f'{path}: channel {ch.name!r} has no usable time base '
                              f'({_stamp_defect(t)}; expected strictly increasing time '
                              f'stamps){ch.info.get("stamp_hint", "")}'
                              + (lenient_hint(command) if ch.kind == 'speed' and finite
                                 else ''))
        n = t.size
        t = _drop_stamps(ch)          # --lenient: as a CSV's (tracking.core.sanitize)
        if t.size < 8:                # every stamp equal: np.min of no intervals, a traceback
            raise SignalError(f'{path}: channel {ch.name!r} has no usable time base (only '
                              f'{t.size} of its {n} time stamps increase; a sampled signal '
                              f'needs at least 8)')
        d = np.diff(t)
    med = float(np.median(d))
    speed_ok = lenient and ch.kind == 'speed'
    if speed_ok and np.min(d) >= 0.5 * med and np.max(d) > 1.5 * med:
        k = np.nonzero(d > 1.5 * med)[0]
        ch.info['holes'] = list(zip(t[k], t[k + 1]))
    elif np.max(d) > 1.5 * med or np.min(d) < 0.5 * med:
        hole = ch.kind == 'speed' and np.min(d) >= 0.5 * med
        raise SignalError(f'{path}: channel {ch.name!r} has no usable time base (sample '
                          f'intervals {np.min(d):.3g} .. {np.max(d):.3g} s; expected uniform '
                          f'sampling)' + (lenient_hint(command) if hole else ''))
    ch.info.setdefault('fs_hz', 1.0 / med)
    bad = ~np.isfinite(ch.values)
    if speed_ok and bad.any() and (~bad).sum() >= 8:
        ch.info['bad'] = bad
    elif bad.any():
        k = int(np.nonzero(~np.isfinite(ch.values))[0][0])
        invalid = ch.info.get('invalid')
        what = (f'sample {k} (t = {t[k]:.6f} s) is marked invalid in the file (invalidation '
                f'bit; {int(invalid.sum())} invalid samples)'
                if invalid is not None and invalid[k] else
                f'non-finite value at sample {k} (t = {t[k]:.6f} s)')
        raise SignalError(f'{path}: channel {ch.name!r}: {what}'
                          + (lenient_hint(command) if ch.kind == 'speed' else ''))
    return ch


# -------------------------------------------------------------------------------------------
# channels -> speeds on the 2 kHz time line
# -------------------------------------------------------------------------------------------
@dataclass
class Tacho:
    """Options of one channel's conversion: teeth (None: estimate), trigger level and
    hysteresis [V] (None: from the signal), a speed channel for the teeth estimate."""

    teeth: int = None
    level: float = None
    hysteresis: float = None
    speed_hint: Channel = None
    pitches: np.ndarray = None          # a tooth calibration (track --calibration)
    orders: tuple = (0.5,)              # the orders wanted (a channel that carries none is
                                        # refused before any work)


def channel_speed(ch, opts=None):
    """One channel -> (t [s], omega [rad/s], flags, info, edges or None) at FS."""
    from ..measure import analog
    from ..measure.tacho import reconstruct_speed
    opts = opts or Tacho()
    info = {'name': ch.name, 'kind': ch.kind, 'unit': ch.unit}
    if ch.kind == 'speed' and opts.pitches is not None:
        raise SignalError(f'--calibration applies to tooth edges; {ch.source}: channel '
                          f'{ch.name!r} is a speed ({ch.unit})')
    if ch.kind == 'speed':
        fs = ch.info.get('fs_hz')
        if fs:
            from ..tracking.core import BAND_FRACTION, band_error
            limit = BAND_FRACTION * FS
            if fs < 2.0 * FS:
                limit = min(limit, float(fs) / RESAMPLE_MARGIN)
            err = band_error(ch.t, ch.values, opts.orders, max_hz=limit,
                             source=f'{ch.source}: channel {ch.name!r}')
            if err:
                raise SignalError(err)
        t_in, w_in, spans = _bridged(ch)
        t, w = _resample_speed(t_in, w_in, fs)
        if fs is not None:
            info['fs_hz'] = float(fs)
            if fs < 2.0 * FS and not (len(t) == len(ch.t) and np.allclose(t, ch.t)):
                # cubic resampling: an order within 0.5 % below fs / 5 (measured: -0.5 % at
                # fs / 5, -1.5 % at fs / 4, -70 % at fs / 2, aliased above)
                info['max_hz'] = float(fs) / RESAMPLE_MARGIN
        flags = np.zeros(len(t), dtype=np.int64)
        if ch.info.get('flags') is not None and len(ch.t) == len(t) and np.allclose(ch.t, t):
            flags = np.asarray(ch.info['flags'], dtype=np.int64)
        # --lenient: what was bridged is flagged, with the resampling's reach on either side
        reach = (len(speed_filter_taps(fs)) / fs if fs > 2.0 * FS else 3.0 / fs) if fs \
            else 0.0
        for (a, b), bit in spans:
            flags[(t >= a - reach) & (t <= b + reach)] |= bit
        if spans:
            info['bridged'] = len(spans)
        # a standstill (an engine started or stopped in the record) is a speed of 0: kept,
        # and flagged below the minimum speed by the tracker (track --min-rpm); it was
        # refused, the whole record with it.  Turning backwards is refused.
        if np.any(w_in < 0):
            k = int(np.nonzero(w_in < 0)[0][0])
            raise SignalError(f'{ch.source}: channel {ch.name!r}: speed {w_in[k]:.4g} rad/s < 0 '
                              f'at t = {t_in[k]:.6f} s (the shaft turning backwards)')
        w = np.maximum(w, 0.0)        # the cubic resampling's undershoot at a standstill
        return t, w, flags, info, None
    if ch.kind == 'voltage':
        edges, level, hyst = analog.find_edges(ch.t, ch.values, opts.level, opts.hysteresis,
                                               name=f'{ch.source}: channel {ch.name!r}',
                                               unit='V')
        info.update(level_V=level, hysteresis_V=hyst, fs_hz=ch.info.get('fs_hz'))
    else:
        edges = ch.values
    info['edges'] = int(len(edges))
    teeth = opts.teeth
    if teeth is not None:
        if int(teeth) != teeth or teeth < 2:
            raise SignalError(f'teeth {teeth!r}: expected an integer >= 2')
        teeth = int(teeth)
    # a once-per-revolution gap (a 60-2 wheel) is filled whether the teeth are given or not
    edges, teeth, missing = analog.gap_filled(edges, teeth,
                                              name=f'{ch.source}: channel {ch.name!r}')
    if missing:
        info['teeth'] = teeth
        info['teeth_from'] = (f'{"given, " if opts.teeth is not None else ""}gap: '
                              f'{teeth}-{missing} wheel, the missing teeth interpolated')
    elif teeth is not None:
        info['teeth'], info['teeth_from'] = teeth, 'given'
    elif opts.speed_hint is not None:
        h = opts.speed_hint
        if h.kind != 'speed':
            raise SignalError(f'speed channel {h.name!r} is not a speed (unit {h.unit!r})')
        teeth = analog.teeth_from_speed(edges, h.t, h.values)
        info['teeth'], info['teeth_from'] = teeth, f'mean speed of {h.name!r}'
    else:
        raise SignalError(f'{ch.source}: channel {ch.name!r} is a tacho ({len(edges)} '
                          f'edges, no once-per-revolution gap): give its teeth per '
                          f'revolution (--teeth-primary / --teeth-gearbox N) or a speed '
                          f'channel (--speed-channel NAME)')
    if opts.pitches is not None:
        if len(opts.pitches) != teeth:
            raise SignalError(f'--calibration: {len(opts.pitches)} pitches; channel '
                              f'{ch.name!r} has {teeth} teeth ({info["teeth_from"]})')
        info['calibrated'] = True
    t, w, flags = reconstruct_speed(edges, teeth, fs=FS, bandwidth=BANDWIDTH, strict=True,
                                    pitches=opts.pitches)
    return t, w, flags, info, edges


def _bridged(ch):
    """A lenient speed channel made whole for resampling: non-finite values replaced by the
    line between their neighbours, holes in the time stamps filled on the channel's own step.
    Returns (t, w, [((t_from, t_to), flag bit), ...]) of what was bridged."""
    from ..measure.tacho import FLAG_BAD_INPUT, FLAG_NO_SIGNAL, check_grid
    t, w = ch.t, ch.values
    bad, holes = ch.info.get('bad'), ch.info.get('holes') or []
    spans = [(span, FLAG_BAD_INPUT) for span in ch.info.get('dropped') or []]
    if bad is not None:
        w = np.interp(t, t[~bad], w[~bad])
        k = np.nonzero(bad)[0]
        starts = k[np.r_[True, np.diff(k) > 1]]
        ends = k[np.r_[np.diff(k) > 1, True]]
        spans += [((t[max(a - 1, 0)], t[min(b + 1, len(t) - 1)]), FLAG_BAD_INPUT)
                  for a, b in zip(starts, ends)]
    if holes:
        step = 1.0 / ch.info['fs_hz']
        # a hole of 1e6 s (one stamp off) filled at 2 kHz was 16 GB: the machine's OOM killer
        check_grid(t, (t[-1] - t[0]) / step, f'{ch.source}: channel {ch.name!r}')
        n = int(round((t[-1] - t[0]) / step)) + 1
        grid = t[0] + np.arange(n) * step
        w = np.interp(grid, t, w)
        t = grid
        spans += [((a, b), FLAG_NO_SIGNAL) for a, b in holes]
    return t, w, spans


def speed_filter_taps(fs):
    """The tacho chain's anti-alias FIR (:data:`..measure.tacho.FIR_TAPS` taps at the chain's
    fine rate OVERSAMPLE * FS, Kaiser 8, -6 dB at BANDWIDTH) designed for a channel sampled at
    ``fs``: the same length in time, so the same response (flat to 0.1 % up to 600 Hz).
    A fixed 129 taps at 51.2 kHz (2.5 ms) had a transition band some 2 kHz wide, and run
    twice (filtfilt) it took 5.5 % off a 200 Hz order (the 2nd at 6000 rpm)."""
    from ..measure.tacho import FIR_TAPS, OVERSAMPLE, lowpass_taps
    n = int(round((FIR_TAPS - 1) * fs / (OVERSAMPLE * FS))) // 2 * 2 + 1
    return lowpass_taps(max(n, FIR_TAPS), BANDWIDTH, fs)


def _resample_speed(t, w, fs):
    """A speed record onto the FS grid: low-passed at BANDWIDTH when sampled faster (the
    tacho chain's FIR, :func:`speed_filter_taps`, once, its delay taken out: zero phase; the
    ends extended by odd reflection), cubic interpolation onto k / FS."""
    from scipy.interpolate import CubicSpline
    from scipy.signal import oaconvolve
    if fs is not None and abs(fs - FS) < 1e-6 * FS and abs(t[0] * FS - round(t[0] * FS)) < 1e-6:
        return t, w
    if fs is not None and fs > 2.0 * FS:
        taps = speed_filter_taps(fs)
        half = len(taps) // 2
        if len(w) > 3 * len(taps):
            ext = np.concatenate([2.0 * w[0] - w[half:0:-1], w,
                                  2.0 * w[-1] - w[-2:-half - 2:-1]])
            w = oaconvolve(ext, taps, mode='valid')
    k0, k1 = int(math.ceil(t[0] * FS)), int(math.floor(t[-1] * FS))
    grid = np.arange(k0, k1 + 1) / FS
    return grid, CubicSpline(t, w)(grid)


def speed_pair(primary, gearbox=None):
    """Two (t, omega, flags) on the FS grid -> their common span: (t, omega (2, N),
    flags (2, N)); without a gearbox channel omega[1] is None."""
    tp, wp, fp = primary
    if gearbox is None:
        return tp, (wp, None), (fp, None)
    tg, wg, fg = gearbox
    kp = np.rint(tp * FS).astype(np.int64)
    kg = np.rint(tg * FS).astype(np.int64)
    lo, hi = max(kp[0], kg[0]), min(kp[-1], kg[-1])
    if hi - lo < 16:
        raise SignalError('primary and gearbox channels do not overlap in time')
    sp = (kp >= lo) & (kp <= hi)
    sg = (kg >= lo) & (kg <= hi)
    if sp.sum() != sg.sum():
        raise SignalError('primary and gearbox speeds are not on one time line')
    return tp[sp], (wp[sp], wg[sg]), (fp[sp], fg[sg])


def load_pair(path, primary=None, gearbox=None, teeth=(None, None), level=None,
              hysteresis=None, speed_channel=None, lenient=False, command='track',
              pitches=None, unit=None, orders=(0.5,)):
    """The whole input side of ``track`` / ``import`` (``command``, named in a refusal's
    --lenient hint): a recording, one or two channels -> (t, (omega_p, omega_g|None),
    (flags_p, flags_g|None), meta dict, edges (p, g)); ``pitches``: a tooth calibration of
    the primary wheel; ``orders``: those wanted (a speed channel that carries none of them
    is refused before it is resampled)."""
    rec = Recording(path, unit)
    # the teeth are counted by the speed channel's mean: read strictly, whatever --lenient
    hint = rec.channel(speed_channel, 'speed-channel', command=None) if speed_channel else None
    meta = {'source': os.path.abspath(path), 'format': rec.format,
            'start_time': rec.start_time}
    out, edges = [], []
    for role, name, z in (('primary', primary, teeth[0]), ('gearbox', gearbox, teeth[1])):
        if role == 'gearbox' and name is None:
            edges.append(None)
            continue
        ch = rec.channel(name, role, lenient=lenient, command=command)
        t, w, f, info, e = channel_speed(ch, Tacho(z, level, hysteresis, hint,
                                                   pitches if role == 'primary' else None,
                                                   tuple(orders)))
        meta[role] = info
        out.append((t, w, f))
        edges.append(e)
    t, omega, flags = speed_pair(out[0], out[1] if len(out) > 1 else None)
    return t, omega, flags, meta, edges

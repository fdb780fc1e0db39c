"""``dmf-cpva import`` and the recording side of ``dmf-cpva track`` (MDF / UFF / CSV / bag in;
CSV / UFF / MDF out).  No rclpy: the bag is written directly (:mod:`..bag.importer`).

Both shafts are tracked on the primary's angle (as the ``order_tracker`` node does), so the
windows coincide and the attenuation J8 -> J10 is formed estimate by estimate.
"""
import math
import os

import numpy as np

from ..errors import DmfCpvaError, SignalError
from . import export

TRIGGER_HELP = 'trigger level of the analog tacho channels [V] (default: middle of the range)'


def add_input_args(p):
    """The channel / tacho options, shared by ``track`` and ``import``."""
    p.add_argument('--primary', help='channel name of the primary (engine, J8) shaft')
    p.add_argument('--gearbox', help='channel name of the gearbox-input (J10) shaft')
    p.add_argument('--teeth-primary', type=int, help='teeth per revolution of the primary '
                                                     'wheel (default: estimated)')
    p.add_argument('--teeth-gearbox', type=int, help='teeth of the gearbox wheel')
    p.add_argument('--level', type=float, help=TRIGGER_HELP)
    p.add_argument('--hysteresis', type=float, help='trigger hysteresis [V] (default: 20 %% '
                                                    'of the range)')
    p.add_argument('--speed-channel', help='a speed channel (rpm, rad/s) to count the teeth '
                                           'of a tacho channel by')
    p.add_argument('--unit', help='unit of the chosen channels where the file gives none '
                                  '(MDF, UFF): rpm, rad/s (speeds), s (tooth-edge times) or V '
                                  '(a tacho voltage); a unit in the file is kept')


CHANNEL_OPTIONS = ('primary', 'gearbox', 'teeth_primary', 'teeth_gearbox', 'level', 'hysteresis',
                   'speed_channel', 'unit')


def wants_recording(args):
    """Whether ``track`` goes through this module: an MDF / UFF input or another tool's CSV
    table of channels, a channel option, an
    output that is not a CSV, or a bag without ``--topic`` (both shafts of /dmf/speeds).  The
    plain CSV -> CSV and bag --topic -> CSV paths of ``track`` stay as they are."""
    from .readers import detect_format, is_bag
    if any(getattr(args, k, None) is not None for k in CHANNEL_OPTIONS):
        return True
    if os.path.splitext(args.out)[1].lower() != '.csv':
        return True
    if is_bag(args.input) and not getattr(args, 'topic', None):
        return True
    try:
        fmt = detect_format(args.input)
        if fmt == 'csv':                      # another tool's table of named channels
            from .csv_files import is_project_csv
            return not is_project_csv(args.input)
        return fmt in ('mdf', 'uff')
    except DmfCpvaError:
        return True           # reported there in one line (another format, no such file)


def load(args):
    """-> t, (omega_p, omega_g|None), (flags_p, flags_g|None), meta, edges."""
    from .readers import KNOWN_UNITS, detect_format, load_pair, unit_kind
    unit = getattr(args, 'unit', None)
    if unit is not None and unit_kind(unit) is None:
        raise DmfCpvaError(f'--unit {unit!r}: not a unit the channels can have; expected '
                           f'{KNOWN_UNITS}')
    for flag in ('teeth_primary', 'teeth_gearbox'):
        z = getattr(args, flag, None)
        if z is not None and z < 2:
            raise DmfCpvaError(f'--{flag.replace("_", "-")} {z}: expected at least 2 teeth '
                               f'per revolution')
    if args.primary is not None and args.primary == args.gearbox:
        raise DmfCpvaError(f'--primary and --gearbox both name channel {args.primary!r}; '
                           f'expected two different shafts')
    for flag in ('level', 'hysteresis'):
        v = getattr(args, flag, None)
        if v is not None and not (np.isfinite(v) and (flag == 'level' or v >= 0)):
            raise DmfCpvaError(f'--{flag} {v:g}: expected a finite voltage'
                               + (' >= 0 V' if flag == 'hysteresis' else ' in V'))
    calibration = getattr(args, 'calibration', None)
    if detect_format(args.input) == 'bag':
        if calibration:
            raise DmfCpvaError(f'--calibration applies to tooth edges; {args.input} is a bag '
                               f'of speeds')
        given = [f'--{k.replace("_", "-")}' for k in CHANNEL_OPTIONS
                 if getattr(args, k, None) is not None]
        if given:
            raise DmfCpvaError(f'{" / ".join(given)}: name and convert the channels of a '
                               f'recording; {args.input} is a bag (its /dmf/speeds carry both '
                               f'shafts as speeds)')
        return _load_bag(args)
    teeth = (args.teeth_primary, args.teeth_gearbox)
    given = getattr(args, 'teeth', None)          # track's (and import's) --teeth: the primary's
    if given is not None and teeth[0] is not None and given != teeth[0]:
        raise DmfCpvaError(f'--teeth {given} and --teeth-primary {teeth[0]} both count the '
                           f"primary wheel's teeth; give one")
    if given is not None:
        teeth = (given, teeth[1])
    pitches = None
    if calibration:                 # the primary wheel's tooth calibration (it was ignored)
        if teeth[0] is None:
            raise DmfCpvaError(f'--calibration {calibration}: give the teeth of the primary '
                               f'wheel it calibrates (--teeth / --teeth-primary N)')
        from .csv_files import read_pitches
        pitches = read_pitches(calibration, teeth[0])
    out = load_pair(args.input, args.primary, args.gearbox, teeth=teeth, level=args.level,
                    hysteresis=args.hysteresis, speed_channel=args.speed_channel,
                    lenient=getattr(args, 'lenient', False),
                    command=getattr(args, 'command', None) or 'track', pitches=pitches,
                    unit=unit, orders=tuple(getattr(args, 'order', None) or (0.5,)))
    kinds = {r: (out[3].get(r) or {}).get('kind') for r in ('primary', 'gearbox')}
    if args.level is not None or args.hysteresis is not None:
        if 'voltage' not in kinds.values():
            raise DmfCpvaError('--level and --hysteresis apply to tacho voltage channels; '
                               f'{args.input} gives '
                               f'{" and ".join(k for k in kinds.values() if k)}')
    for role, z in zip(('primary', 'gearbox'), teeth):
        if z is not None and kinds[role] == 'speed':
            info = out[3][role]
            option = f'--teeth-{role}' if role == 'gearbox' or args.teeth_primary is not None \
                else '--teeth'                    # track's own, taken for the primary
            raise DmfCpvaError(f'{option} applies to tooth edges and tacho voltages; '
                               f'channel {info["name"]!r} is a speed ({info["unit"]})')
    if args.speed_channel is not None and all(k in ('speed', None) for k in kinds.values()):
        raise DmfCpvaError(f'--speed-channel {args.speed_channel}: counts the teeth of a tooth '
                           f'edge or tacho voltage channel; the channels read from '
                           f'{args.input} are speeds')
    return out


def _float(text):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return 0.0
    return value if math.isfinite(value) else 0.0


CALENDAR_S = 86400.0 * 365     # log times this far past the epoch are a calendar clock's


def _clock_start(log_ns, batches):
    """The wall-clock time of the samples' t = 0 in a bag recorded on a calendar clock (log
    times = receive times on the system clock, the samples' t_s on the simulator's or the
    bench's own time line): the median of log time - the batch's last sample time, as an ISO
    time; '' for a bag on simulation time (its log times are the samples' own: no calendar
    start is known)."""
    import datetime as dt
    last = np.array([b[0, -1] if b.shape[1] else np.nan for b in batches], dtype=float)
    lag = np.asarray(log_ns, dtype=float) * 1e-9 - last
    lag = lag[np.isfinite(lag)]
    if not lag.size or np.median(lag) < CALENDAR_S:
        return ''
    start = dt.datetime.fromtimestamp(float(np.median(lag)), tz=dt.timezone.utc)
    return start.isoformat()


def _load_bag(args):
    from .. import topics as tp
    from ..bag.reader import BagReader, check_sample_order, read_rows
    topic, rows = getattr(args, 'topic', None), None
    with BagReader(args.input) as bag:
        custom = dict(bag.custom_data)
        if not topic:             # /dmf/speeds, or the one recorded in a namespace
            topic = bag.contract_topic(tp.SPEEDS) or tp.SPEEDS
            rows = len(tp.SPEED_ROWS)             # checked as /dmf/speeds' are
    log_ns, batches, _ = read_rows(args.input, topic, rows=rows)
    if not batches:
        raise DmfCpvaError(f'{args.input}: topic {topic} has no messages')
    read_notes = []
    if batches[0].shape[0] == len(tp.SPEED_ROWS):
        batches = check_sample_order(args.input, topic, log_ns, batches, read_notes)
    t, omega, flags = tp.unpack_speeds(np.concatenate(batches, axis=1), topic)
    wg = omega[1] if np.isfinite(omega[1]).any() else None
    # an imported recording's time line, as its source had it (one with pre-trigger times
    # was shifted to start at 0 in the bag: custom_data time_offset_s), and its start
    offset = _float(custom.get('time_offset_s'))
    if offset:
        t = t + offset
    meta = {'source': os.path.abspath(args.input), 'format': 'bag', 'topic': topic,
            'start_time': custom.get('start_time') or _clock_start(log_ns, batches),
            'read_notes': read_notes}
    # the wheels of an imported bag (dmf-cpva import writes them into metadata.yaml): its
    # speeds came through the tacho chain with them, so their response is divided out as
    # when the recording itself is tracked
    wheels = {}
    for role in ('primary', 'gearbox'):
        try:
            z = int(custom.get(f'{role}_teeth', ''))
        except ValueError:
            continue
        if custom.get(f'{role}_kind') in ('edges', 'voltage') and z >= 2:
            wheels[role] = (custom.get(f'{role}_channel', role), z)
    if wheels:
        meta['wheels'] = wheels
    meta.update(imported_slow_speeds(custom))    # their band, as sampling_limit reads it
    return t, (omega[0], wg), (flags[0], flags[1] if wg is not None else None), meta, \
        (None, None)


def imported_slow_speeds(custom):
    """{role: channel info} of the speed channels ``import`` took from a recording sampled
    below 4 kHz (a bag's custom_data ``primary_fs_hz`` / ``gearbox_fs_hz``, kind speed):
    resampled onto 2 kHz, they carry orders up to fs / 5 (``max_hz``), as when the recording
    itself is tracked."""
    from .readers import FS, RESAMPLE_MARGIN
    out = {}
    for role in ('primary', 'gearbox'):
        fs = _float(custom.get(f'{role}_fs_hz'))
        if custom.get(f'{role}_kind') == 'speed' and 0 < fs < 2.0 * FS:
            out[role] = {'name': custom.get(f'{role}_channel', role), 'kind': 'speed',
                         'unit': custom.get(f'{role}_unit', 'rad/s'), 'fs_hz': fs,
                         'max_hz': fs / RESAMPLE_MARGIN}
    return out


def track_both(t, omega, flags, orders=(2.0,), method='angle', revs=2.0, min_speed=0.0,
               window='rect', hop=0.01):
    """Offline tracking of one or two shafts -> the results columns (see :mod:`.export`);
    an estimate whose window holds a primary speed below ``min_speed`` [rad/s] is flagged;
    ``window`` rect or hann, ``hop`` [s] of the streaming method (:func:`..tracking.track`)."""
    from ..tracking import attenuation, differentiate, track
    wp, wg = omega
    fp, fg = flags
    rp = track(t, wp, orders=orders, method=method, flags=fp, revs=revs, min_speed=min_speed,
               window=window, hop=hop)
    cols = {'t_s': rp.t, 'rpm': rp.rpm}
    from ..tracking.core import sample_rate
    fs = sample_rate(t)
    cols['flags'] = rp.flags.copy()
    cols['overall_J8_rad_s2'] = _overall(rp, t, differentiate(wp, fs), revs)
    rg = None
    if wg is not None:
        rg = track(t, wg, orders=orders, method=method, flags=fg, omega_ref=wp, revs=revs,
                   min_speed=min_speed, window=window, hop=hop)
        if len(rg.t) != len(rp.t) or not np.allclose(rg.t, rp.t):
            raise DmfCpvaError('the gearbox estimates do not line up with the primary ones')
        cols['flags'] = cols['flags'] | rg.flags
        cols['overall_J10_rad_s2'] = _overall(rg, t, differentiate(wg, fs), revs)
    for k in rp.orders:
        cols[f'o{k:g}_J8_rad_s2'] = rp.order(k)
        if rg is not None:
            cols[f'o{k:g}_J10_rad_s2'] = rg.order(k)
            with np.errstate(divide='ignore', invalid='ignore'):
                cols[f'o{k:g}_attenuation_pct'] = attenuation(rp.order(k), rg.order(k))
    return cols


def _overall(res, t, acc, revs):
    """Half peak-to-peak of the acceleration over each estimate's window (from the result's
    own when it has one)."""
    if res.overall is not None and len(res.overall) == len(res.t):
        return res.overall
    half = 0.5 * revs * 60.0 / np.maximum(res.rpm, 1e-9)
    lo = np.searchsorted(t, res.t - half)
    hi = np.searchsorted(t, res.t + half)
    out = np.full(len(res.t), np.nan)
    for i, (a, b) in enumerate(zip(lo, hi)):
        seg = acc[a:b]
        seg = seg[np.isfinite(seg)]
        if seg.size:
            out[i] = 0.5 * (seg.max() - seg.min())
    return out


def describe(meta):
    parts = []
    for role in ('primary', 'gearbox'):
        info = meta.get(role)
        if not info:
            continue
        s = f'{role} {info["name"]!r} ({info["kind"]}, {info["unit"]}'
        if 'teeth' in info:
            s += f', {info["teeth"]} teeth ({info["teeth_from"]})'
        if info.get('calibrated'):
            s += ', tooth calibration'
        if 'level_V' in info:
            s += f', level {info["level_V"]:.4g} V, hysteresis {info["hysteresis_V"]:.4g} V'
        parts.append(s + ')')
    return '; '.join(parts)


def track_recording(args):
    """``dmf-cpva track`` for recordings: tracks, then writes ``--out`` (+ a PNG)."""
    orders = tuple(args.order)
    fmt = export.output_format(args.out)
    from ..outputs import not_an_input, output_file
    output_file(args.out)
    not_an_input(args.out, (args.input,))
    t, omega, flags, meta, _ = load(args)
    from ..units import RPM_TO_RAD_S
    cols = track_both(t, omega, flags, orders=orders, method=args.method,
                      revs=args.revs, min_speed=getattr(args, 'min_rpm', 0.0) * RPM_TO_RAD_S,
                      window=getattr(args, 'window', None) or 'rect',
                      hop=getattr(args, 'hop', None) or 0.01)
    wheel = wheel_correction(cols, meta, orders)
    slow = sampling_limit(cols, meta, orders, args.input,
                          lenient=getattr(args, 'lenient', False))
    res = export.make_results(cols, meta)
    png = os.path.splitext(args.out)[0] + '.png'
    from ..outputs import atomic_set
    # the results and their figure appear together, or neither (an old pair stays)
    with atomic_set([args.out, png]) as (out_tmp, png_tmp):
        export.write_format(out_tmp, res, fmt)
        _plot(png_tmp, res, orders, os.path.basename(args.input))
    n_flag = int(np.sum(res.columns['flags'] != 0))
    names = ', '.join(f'{k:g}' for k in orders)
    print(f'{describe(meta) or meta["format"]}: {res.n} estimates of order {names} '
          f'({args.method}), {n_flag} flagged; wrote {args.out} ({fmt}) and {png}')
    for note in meta.get('read_notes', ()):
        print(note)
    if slow:
        print(slow)
    from ..tracking.core import band_notes
    from .readers import FS
    for note in band_notes(cols['rpm'], orders, FS) + wheel:
        print(note)


def wheel_correction(cols, meta, orders):
    """The order amplitudes of a shaft measured by a toothed wheel (tooth edges, a tacho
    voltage) divided by the wheel's response to each order (:func:`..measure.tacho.order_gain`:
    the tooth interval's average and the resampling between teeth), NaN above a quarter of
    its teeth; the attenuation formed again.  Returns the notes on the orders given no value."""
    from ..measure.tacho import wheel_corrected, wheel_notes
    from ..tracking import attenuation
    notes = []
    for role, shaft in (('primary', 'J8'), ('gearbox', 'J10')):
        info = meta.get(role) or {}
        if role in meta.get('wheels', {}):
            name, z = meta['wheels'][role]
            info = {'kind': 'edges', 'teeth': z, 'name': name}
        if info.get('kind') not in ('edges', 'voltage') or not info.get('teeth'):
            continue
        keys = [f'o{float(k):g}_{shaft}_rad_s2' for k in orders]
        if not all(k in cols for k in keys):
            continue
        amp = wheel_corrected(np.stack([cols[k] for k in keys], axis=1), orders, info['teeth'])
        for j, k in enumerate(keys):
            cols[k] = amp[:, j]
        notes += wheel_notes(orders, info['teeth'], f'channel {info["name"]!r}')
    for k in orders:
        a8, a10 = f'o{float(k):g}_J8_rad_s2', f'o{float(k):g}_J10_rad_s2'
        if a10 in cols:
            with np.errstate(divide='ignore', invalid='ignore'):
                cols[f'o{float(k):g}_attenuation_pct'] = attenuation(cols[a8], cols[a10])
    return notes


def sampling_limit(cols, meta, orders, source, lenient=False):
    """A speed channel sampled slowly (a CAN or DAQ speed at 100 Hz) carries orders only up
    to fs / 5 (cubic resampling onto 2 kHz loses 0.5 % there; at fs / 2 the order aliases):
    an estimate above is refused naming it, or with ``lenient`` flagged "bad input" (bit 2)
    and a note returned.  Channels at 4 kHz or faster (and the tacho / edge channels) go
    through the 800 Hz chain and are not limited here."""
    from ..measure.tacho import FLAG_BAD_INPUT
    top = max(orders)
    rpm = np.asarray(cols['rpm'], dtype=float)
    freq = top * rpm / 60.0
    notes = []
    for role in ('primary', 'gearbox'):
        info = meta.get(role) or {}
        limit = info.get('max_hz')
        if not limit:
            continue
        over = np.isfinite(freq) & (freq > limit)
        if not over.any():
            continue
        k = int(np.nonzero(over)[0][0])
        what = (f'channel {info["name"]!r} is sampled at {info["fs_hz"]:.6g} Hz: it carries '
                f'orders up to {limit:.4g} Hz (fs / 5; cubic resampling loses more above, at '
                f'fs / 2 the order aliases), but order {top:g} reaches {freq[k]:.4g} Hz at '
                f'{rpm[k]:.0f} rpm (t = {cols["t_s"][k]:.3f} s; {int(over.sum())} of '
                f'{len(rpm)} estimates)')
        if not lenient:
            raise DmfCpvaError(f'{source}: {what}; record the speed faster, track the tacho '
                               f'or edge channel, or --lenient to flag those estimates')
        cols['flags'] = np.asarray(cols['flags']).astype(np.int64) | \
            np.where(over, FLAG_BAD_INPUT, 0)
        notes.append(f'note: {what}: flagged as bad input')
    return '\n'.join(notes)


def figure(res, orders, name):
    """The order cut of a tracked recording: every tracked order of each shaft it has (one
    shaft: J8 only, and the title says so), as ``track``'s CSV figure draws one shaft
    (:func:`..figures.order_cut`: against time when steady, flagged estimates apart)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from ..figures import order_cut
    cols = res.columns
    shafts = [s for s in ('J8', 'J10') if f'o{orders[0]:g}_{s}_rad_s2' in cols]
    series = [(f'{s} order {k:g}', cols[f'o{k:g}_{s}_rad_s2'])
              for k in orders for s in shafts if f'o{k:g}_{s}_rad_s2' in cols]
    which = {('J8',): 'J8 (primary) only', ('J8', 'J10'): 'J8 (primary) and J10 (gearbox)'}
    names = ', '.join(f'{k:g}' for k in orders)
    fig, ax = plt.subplots(figsize=(8, 4.6))
    order_cut(ax, cols['t_s'], cols['rpm'], cols['flags'], series,
              f'{name}: order {names}, {which.get(tuple(shafts), " and ".join(shafts))}')
    fig.tight_layout()
    return fig


def _plot(path, res, orders, name):
    import matplotlib.pyplot as plt
    fig = figure(res, orders, name)
    fig.savefig(path, dpi=90)
    plt.close(fig)


# -------------------------------------------------------------------------------------------
# dmf-cpva import
# -------------------------------------------------------------------------------------------
def add_import_parser(sub):
    s = sub.add_parser('import', help='a vehicle-test recording (MDF4/MDF3, UFF58/58b, CSV) '
                                      '-> a rosbag2 bag in the topic contract')
    s.add_argument('input', help='MDF (.mf4/.mdf/.dat), UFF (.uff/.unv) or CSV file')
    s.add_argument('-o', '--out', required=True, help='bag directory to create')
    s.add_argument('--force', action='store_true', help='overwrite --out if it exists')
    s.add_argument('--teeth', type=int, help="teeth of the wheel of a tooth-edge CSV, as for "
                                             "track (the primary's: --teeth-primary)")
    s.add_argument('--lenient', action='store_true',
                   help='bridge bad samples (NaN, blanks, MDF invalidation bits) and holes of a '
                        "speed channel, flagging them in the bag's flags rows (default: refuse "
                        'them, naming the sample)')
    add_input_args(s)
    s.set_defaults(func=cmd_import)
    return s


def cmd_import(args):
    from ..bag.importer import write_bag
    from .readers import detect_format
    if detect_format(args.input) == 'bag':
        raise DmfCpvaError(f'{args.input} is a bag already')
    from ..outputs import new_dir, staged_dir
    new_dir(args.out, '--out', force=args.force, inputs=(args.input,))
    t, omega, flags, meta, edges = load(args)
    custom = {'importer': 'dmf-cpva import', 'source': meta['source'],
              'format': meta['format']}
    if meta.get('start_time'):
        custom['start_time'] = meta['start_time']
    shift = 0.0
    if len(t) and t[0] < 0:
        # pre-trigger samples (a triggered DAQ's time line starts before its trigger, at t < 0):
        # a bag's times are >= 0, so the bag's time line starts at 0 and custom_data keeps the
        # source's time of that 0 (track of the bag puts its estimates back on the source's
        # time line; start_time stays the source's zero)
        shift = float(-t[0])
        custom['time_offset_s'] = f'{t[0]:.9g}'
        t = t + shift
        edges = tuple(None if e is None else np.asarray(e, dtype=float) + shift for e in edges)
    for role in ('primary', 'gearbox'):
        info = meta.get(role)
        custom[f'{role}_channel'] = info['name'] if info else 'none'
        if info:
            custom[f'{role}_kind'] = info['kind']
            custom[f'{role}_unit'] = info['unit']
            for key in ('teeth', 'teeth_from', 'level_V', 'hysteresis_V', 'edges', 'fs_hz'):
                if info.get(key) is not None:
                    custom[f'{role}_{key}'] = (f'{info[key]:.9g}' if isinstance(info[key], float)
                                               else info[key])
    # written beside --out and renamed when complete: a bag that --force replaces stays as
    # it was when this one cannot be written
    with staged_dir(args.out) as staged:
        try:
            n = write_bag(staged, t, omega, flags, edges=edges, custom_data=custom)
        except SignalError as e:                  # which recording it is, not just the count
            raise SignalError(f'{args.input}: {e}') from None
    print(f'{describe(meta)}: {len(t)} samples at 2 kHz ({t[-1] - t[0]:.3f} s) -> {n} '
          f'/dmf/speeds batches; wrote {args.out}')
    if shift:
        print(f'note: the recording starts at {-shift:.6g} s (pre-trigger samples): the '
              f"bag's time line starts at 0, {shift:.6g} s later than the source's "
              f'(custom_data time_offset_s = {-shift:.9g}; track of the bag gives the '
              f"source's times)")
    for role, f in zip(('primary', 'gearbox'), flags):
        info = meta.get(role) or {}
        if info.get('bridged') and f is not None:
            print(f'note: channel {info["name"]!r}: {info["bridged"]} stretch(es) of bad '
                  f'samples or dropped ones bridged (--lenient); {int(np.sum(f != 0))} '
                  f'samples flagged in the bag (bit 2 bad input, bit 1 no signal)')
    for role, w in zip(('primary', 'gearbox'), omega):
        info = meta.get(role) or {}
        if info.get('max_hz') and w is not None:
            rpm = float(np.nanmax(w)) * 30.0 / math.pi
            if info['max_hz'] * 60.0 / rpm >= 2.0:
                continue          # the paper's order (the tracker's default) is carried
            print(f'note: channel {info["name"]!r} is sampled at {info["fs_hz"]:.6g} Hz: it '
                  f'carries orders up to {info["max_hz"]:.4g} Hz (fs / 5), at its top speed '
                  f'of {rpm:.0f} rpm orders up to {info["max_hz"] * 60.0 / rpm:.3g}; the '
                  f'tracker cannot tell higher ones from resampling loss or aliasing')

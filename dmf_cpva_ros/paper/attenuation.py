"""The vehicle-test attenuation tables (paper Tables 6-11) from tracked estimates; no rclpy.

Idle (Tables 6, 7, 10): attenuation J8 -> J10 of the overall and of the 2nd-order amplitude,
from the mean amplitudes over the clean estimates.  Run-up (Tables 8, 9, 11): 2nd-order
attenuation at 1000 ... 3400 rpm, from the clean estimates within +-``band`` rpm.
"""
import numpy as np

PAPER_IDLE = {'dmf': {'overall': 53.0, 'order2': 50.0},
              'bifilar': {'overall': 70.5, 'order2': 76.0}}
RUNUP_RPM = (1000, 1500, 2000, 2500, 3000, 3400)
PAPER_RUNUP = {'dmf': dict(zip(RUNUP_RPM, (62.0, 60.0, 71.0, 71.0, 68.0, 68.0))),
               'bifilar': dict(zip(RUNUP_RPM, (82.5, 80.8, 85.6, 91.1, 91.2, 92.0)))}
TABLE_NO = {('idle', 'dmf'): 6, ('idle', 'bifilar'): 7, ('runup', 'bifilar'): 8,
            ('runup', 'dmf'): 9}


def attenuation_pct(a8, a10):
    return 100.0 * (1.0 - a10 / a8) if a8 > 0 else float('nan')


def idle_table(est):
    """est: dict of arrays with keys flags, overall_J8, overall_J10, o2_J8, o2_J10."""
    ok = est['flags'] == 0
    if not ok.any():
        return None
    return {
        'rpm': float(np.mean(est['rpm'][ok])),
        'overall': (float(np.mean(est['overall_J8'][ok])), float(np.mean(est['overall_J10'][ok]))),
        'order2': (float(np.mean(est['o2_J8'][ok])), float(np.mean(est['o2_J10'][ok]))),
    }


def runup_table(est, rpms=RUNUP_RPM, band=30.0):
    ok = est['flags'] == 0
    rows = {}
    for rpm in rpms:
        sel = ok & (np.abs(est['rpm'] - rpm) <= band)
        if sel.sum() >= 2:
            rows[rpm] = (float(np.mean(est['o2_J8'][sel])), float(np.mean(est['o2_J10'][sel])))
    return rows


IDLE_RPM = (650.0, 900.0)          # the paper's idle: 750 rpm with its wander


STEADY_SPAN_RPM = 200.0   # a run whose clean estimates span less is at one speed


def detect_condition(est):
    """'idle' or 'steady' when the clean estimates stay within STEADY_SPAN_RPM (idle: inside
    the idle band), else 'runup': the speed was swept, and the table goes by speed - a run-up
    stopped early (an order_tracker ended at 1700 rpm) is a short run-up, not a steady run."""
    ok = est['flags'] == 0
    if not ok.any():                    # every estimate flagged: judged by the speeds it saw
        ok = np.isfinite(est['rpm'])
        if not ok.any():
            return 'steady'
    rpm = est['rpm'][ok]
    if np.ptp(rpm) >= STEADY_SPAN_RPM:
        return 'runup'
    mean = float(np.mean(rpm))
    return 'idle' if IDLE_RPM[0] <= mean <= IDLE_RPM[1] else 'steady'


RUN_BACK_S = 0.5     # [s] time going back by more than this: a new run (the tracker's rule)


def describe_run(est):
    """One line: what the run was (estimates, speeds covered, time span)."""
    n = len(est['t'])
    ok = est['flags'] == 0
    if not n:
        return '  run: no estimates'
    rpm = est['rpm'][ok] if ok.any() else est['rpm']
    # a source restarted (a simulator stopped and started again in a long session: its time
    # back to 0) makes several runs; the span was the last one's end minus the first one's
    # start (235.8 s for a 745 s session of three runs): each run's span, summed
    t = np.asarray(est['t'], dtype=float)
    cuts = np.flatnonzero(np.diff(t) < -RUN_BACK_S) + 1
    span = sum(float(seg[-1] - seg[0]) for seg in np.split(t, cuts))
    runs = f' in {len(cuts) + 1} runs of the source' if len(cuts) else ''
    return (f'  run: {n} estimates ({n - int(ok.sum())} flagged) over '
            f'{span:.1f} s{runs}, {np.min(rpm):.0f}-{np.max(rpm):.0f} rpm')


def one_shaft(est):
    """A recording of the primary shaft alone (an import without a gearbox channel: J10
    flagged "no signal" in every estimate, its values NaN): the estimates as if clean where
    that is their only flag and J8 has its values, so the table gives J8 (J10 and the
    attenuation '-'); None for any other run."""
    from ..measure.tacho import FLAG_NO_SIGNAL
    flags = est['flags']
    if not len(flags) or (flags == 0).any():
        return None
    j10 = [k for k in est if k.endswith('_J10')]
    if any(np.isfinite(est[k]).any() for k in j10):
        return None
    ok = (flags == FLAG_NO_SIGNAL) & np.isfinite(est['o2_J8'] if 'o2_J8' in est
                                                 else est['overall_J8'])
    if not ok.any():
        return None
    out = dict(est)
    out['flags'] = np.where(ok, 0, flags)
    return out


def format_report(est, damper='', condition='auto'):
    """Text table: model amplitudes and attenuation J8 -> J10, with the paper's columns only
    where the paper has a value for this condition and damper."""
    alone = one_shaft(est)
    if alone is not None:
        text = format_report(alone, damper, condition)
        head, _, rest = text.partition('\n')
        run, _, rest = rest.partition('\n')
        run = describe_run(est)
        return '\n'.join([head, run + '; no gearbox (J10) signal: J8 only', rest])
    if condition == 'auto':
        condition = detect_condition(est)
    paper_key = damper if damper in PAPER_IDLE and condition in ('idle', 'runup') else None
    no = TABLE_NO.get((condition, damper)) if paper_key else None
    title = {'idle': 'idle', 'runup': 'run-up, 2nd order',
             'steady': 'steady speed'}[condition]
    who = {'dmf': 'DMF', 'bifilar': 'DMF + bifilar CPVA', 'simple': 'DMF + simple CPVA'}.get(
        damper, 'damper not named')
    head = f'Table {no} analog' if no else 'Attenuation'
    lines = [f'{head} ({who}, {title}): attenuation J8 -> J10'
             + ('' if paper_key else '; the paper has no value for this run')]
    lines.append(describe_run(est))
    cols = f'{"J8 rad/s^2":>11s} {"J10 rad/s^2":>12s} {"model %":>8s}'
    if paper_key:
        cols += f' {"paper %":>8s} {"diff":>6s}'

    def cells(a8, a10, paper):
        pct = attenuation_pct(a8, a10)
        if not np.isfinite(a10):         # a recording of J8 alone (one_shaft)
            text = f'{a8:11.1f} {"-":>12s} {"-":>8s}'
            return text + (f' {paper:8.1f}' if paper_key else '')
        text = f'{a8:11.1f} {a10:12.2f} {pct:8.1f}'
        return text + (f' {paper:8.1f} {pct - paper:+6.1f}' if paper_key else '')

    if condition in ('idle', 'steady'):
        tab = idle_table(est)
        if tab is None:
            return '\n'.join(lines + ['  no clean estimates'])
        lines.append(f'  mean speed {tab["rpm"]:.0f} rpm')
        lines.append(f'  {"":9s} {cols}')
        for key, label in (('overall', 'overall'), ('order2', '2nd order')):
            paper = PAPER_IDLE[paper_key][key] if paper_key else None
            lines.append(f'  {label:9s} {cells(*tab[key], paper)}')
    else:
        rows = runup_table(est)
        lines.append(f'  {"rpm":>5s} {cols}')
        for rpm in RUNUP_RPM:
            paper = PAPER_RUNUP[paper_key][rpm] if paper_key else None
            if rpm not in rows:
                tail = f' {paper:8.1f}' if paper_key else ''
                lines.append(f'  {rpm:5d} {"-":>11s} {"-":>12s} {"-":>8s}{tail}  (not reached)')
                continue
            lines.append(f'  {rpm:5d} {cells(*rows[rpm], paper)}')
    return '\n'.join(lines)


def estimates_from_rows(rows, orders=(2.0,)):
    """/dmf/orders messages (each a field vector) -> dict of arrays with short keys."""
    from ..topics import order_fields
    names = order_fields(orders)
    data = np.array(rows, dtype=float).reshape(-1, len(names))
    out = {'t': data[:, 0], 'rpm': data[:, 1], 'flags': data[:, 2].astype(np.int64),
           'overall_J8': data[:, 3], 'overall_J10': data[:, 4]}
    for j, k in enumerate(orders):
        out[f'o{k:g}_J8'] = data[:, 5 + 3 * j]
        out[f'o{k:g}_J10'] = data[:, 6 + 3 * j]
    return out


def format_summary(runs):
    """Tables 10 and 11 analogs: DMF against DMF + bifilar side by side.  ``runs`` maps
    (condition, damper) -> estimates (dict of arrays) for idle and runup."""
    lines = ['Table 10 analog (idle): attenuation J8 -> J10 [%], model (paper)',
             f'  {"":10s} {"DMF":>16s} {"DMF + bifilar":>16s}']
    for key, label in (('overall', 'overall'), ('order2', '2nd order')):
        cells = []
        for damper in ('dmf', 'bifilar'):
            est = runs.get(('idle', damper))
            tab = idle_table(est) if est is not None else None
            if tab is None:
                cells.append(f'{"-":>16s}')
                continue
            pct = attenuation_pct(*tab[key])
            cells.append(f'{pct:8.1f} ({PAPER_IDLE[damper][key]:5.1f})')
        lines.append(f'  {label:10s} ' + ' '.join(cells))
    lines.append('Table 11 analog (run-up, 2nd order): attenuation J8 -> J10 [%], model (paper)')
    lines.append(f'  {"rpm":>10s} {"DMF":>16s} {"DMF + bifilar":>16s}')
    tabs = {d: runup_table(runs[('runup', d)]) if ('runup', d) in runs else {}
            for d in ('dmf', 'bifilar')}
    for rpm in RUNUP_RPM:
        cells = []
        for damper in ('dmf', 'bifilar'):
            if rpm in tabs[damper]:
                pct = attenuation_pct(*tabs[damper][rpm])
                cells.append(f'{pct:8.1f} ({PAPER_RUNUP[damper][rpm]:5.1f})')
            else:
                cells.append(f'{"-":>16s}')
        lines.append(f'  {rpm:10d} ' + ' '.join(cells))
    return '\n'.join(lines)

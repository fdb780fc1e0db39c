"""``dmf-cpva report``: the paper end to end in one command.

1. the simulation study (Tables 4, 5, the R + l study, Figs. 6-17 and 19) with the identified
   study chains (``config/calibrated/study``) if present, else the documented defaults;
2. the four vehicle tests (idle ~750 rpm for 20 s, run-up 1000 -> 3500 rpm in 17 s, DMF and
   DMF + bifilar) through the pickups, the tacho and the streaming tracker - the same code the
   nodes run - with the calibrated chains if ``config/calibrated/`` exists (else the defaults);
3. the identification (``dmf-cpva calibrate``, docs/model.md section 9): fitted values with
   bounds and Jacobian uncertainty, fit and held-out points, and the ablation table, read from
   ``config/calibrated/{calibration,fit_points,ablation}.csv``;
written to ``DIR/report.md`` with its figures and ``DIR/attenuation.csv``.
"""
import csv
import datetime
import os
import time

import numpy as np

from ..config import load_config
from ..figures import COLOURS, gapped
from ..live import LiveSimulator
from ..outputs import atomic_open, savefig, say
from ..tracking import DualTracker, differentiate, track
from ..units import RAD_S_TO_RPM
from . import calibration as cal
from .attenuation import (
    PAPER_IDLE,
    PAPER_RUNUP,
    RUNUP_RPM,
    estimates_from_rows,
    idle_table,
    runup_table,
)
from .study import DAMPERS, PAPER_TABLE4, SPEEDS, default_config_dir, run_study

RUNS = (('idle', 'dmf', 26), ('idle', 'bifilar', 29), ('runup', 'bifilar', 32),
        ('runup', 'dmf', 36))


def vehicle_test(config_path, profile):
    """One vehicle test in-process: LiveSimulator -> DualTracker; returns the streams."""
    sim = LiveSimulator(load_config(config_path), profile)
    tracker = DualTracker()
    rows, ts, ws = [], [], []
    while True:
        b = sim.next_batch(100)
        if b is None:
            break
        rows += tracker.push(b.t, b.omega, b.flags)
        ts.append(b.t)
        ws.append(b.omega)
    return {'est': estimates_from_rows(rows), 't': np.concatenate(ts),
            'omega': np.concatenate(ws, axis=1)}


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _band(ax, t, y, color, label, width=80):
    """The min-max envelope of a dense signal per ``width`` samples (40 ms at 2 kHz), drawn
    translucent so that an overlapping band stays visible."""
    n = len(y) // width * width
    if n < width:
        ax.plot(t, y, color=color, lw=0.6, label=label)
        return
    tb = t[:n].reshape(-1, width).mean(axis=1)
    yb = y[:n].reshape(-1, width)
    ax.fill_between(tb, yb.min(axis=1), yb.max(axis=1), color=color, alpha=0.4, lw=0,
                    label=f'{label} (min-max per {width / 2:.0f} ms)')


def run_figures(out, runs):
    plt = _plt()
    files = {}
    for (profile, damper, fig_no), data in runs.items():
        t, w = data['t'], data['omega']
        est = data['est']
        label = (f'{"idle ~750 rpm" if profile == "idle" else "run-up 1000 -> 3500 rpm"}, '
                 f'{"DMF" if damper == "dmf" else "DMF + bifilar CPVA"}')
        fig, axes = plt.subplots(3, 1, figsize=(11, 8.5))
        # J8 blue and J10 in its damper's colour, as in the study's and the bags' figures
        # (J8 had been red, the simple pendulum's colour there, and J10 green whatever
        # the damper, the DMF's colour there)
        c8, c10 = COLOURS['J8'], COLOURS[damper]
        _band(axes[0], t, w[0] * RAD_S_TO_RPM, c8, 'J8 primary (engine side)')
        _band(axes[0], t, w[1] * RAD_S_TO_RPM, c10, 'J10 gearbox input')
        axes[0].set_ylabel('speed [rpm]')
        axes[0].set_title(f'Fig. {fig_no} analog: speeds of J8 and J10, {label}')
        acc8, acc10 = differentiate(w[0], 2000.0), differentiate(w[1], 2000.0)
        _band(axes[1], t, acc8, c8, 'J8')
        _band(axes[1], t, acc10, c10, 'J10')
        axes[1].set_ylabel('angular acceleration [rad/s$^2$]')
        axes[1].set_title(f'Fig. {fig_no + 1} analog: overall angular acceleration of J8 and '
                          f'J10, {label}')
        ok = est['flags'] == 0
        x = est['t'] if profile == 'idle' else est['rpm']
        # broken where flagged (a line through the clean ones only bridged a dropout)
        axes[2].plot(x, gapped(est['o2_J8'], ok), color=c8, lw=0.8, label='J8 2nd order')
        axes[2].plot(x, gapped(est['o2_J10'], ok), color=c10, lw=0.8,
                     label='J10 2nd order')
        both = np.concatenate([est['o2_J8'][ok], est['o2_J10'][ok]])
        if len(both) and np.nanmin(both) > 0 and np.nanmax(both) / np.nanmin(both) > 10:
            axes[2].set_yscale('log')          # linear where the data span less than a decade
        axes[2].set_xlabel('time [s]' if profile == 'idle' else 'engine speed [rpm]')
        axes[2].set_ylabel('2nd-order amplitude [rad/s$^2$]')
        axes[2].set_title(f'Fig. {fig_no + 2} analog: 2nd order of J8 and J10 (streaming '
                          f'tracker), {label}')
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
        axes[0].set_xlabel('time [s]')
        axes[1].set_xlabel('time [s]')
        fig.tight_layout()
        name = f'fig{fig_no}_{profile}_{damper}.png'
        savefig(fig, os.path.join(out, name), dpi=80)
        plt.close(fig)
        files[profile, damper] = name
        if profile == 'runup':
            files['waterfall', damper] = waterfall(out, data, damper)
    return files


def waterfall(out, data, damper):
    """Order spectrum colour map of J10 (and J8) against rpm for a run-up."""
    plt = _plt()
    orders = tuple(np.arange(0.5, 10.01, 0.5))
    t, w = data['t'], data['omega']
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    maps = []
    for ch in (0, 1):
        res = track(t, w[ch], orders=orders, omega_ref=w[0], revs=2.0, hop_revs=2.0)
        amp = np.maximum(res.amplitude.T, 1e-2)
        rpm = np.maximum.accumulate(res.rpm)          # the run-up's speed axis, monotonic
        maps.append((rpm, np.log10(amp)))
    # one colour scale for both: J8 and J10 side by side are compared colour for colour (each
    # had been scaled to its own maximum, J10's yellow a fifth of J8's)
    lo = min(float(np.nanmin(m)) for _, m in maps)
    hi = max(float(np.nanmax(m)) for _, m in maps)
    for ax, (rpm, level), name in zip(axes, maps, ('J8', 'J10')):
        mesh = ax.pcolormesh(rpm, orders, level, shading='nearest', cmap='viridis',
                             vmin=lo, vmax=hi)
        ax.set_xlabel('engine speed [rpm]')
        ax.set_title(f'{name} order map, run-up 1000 -> 3500 rpm, '
                     f'{"DMF" if damper == "dmf" else "DMF + bifilar CPVA"}')
        fig.colorbar(mesh, ax=ax, label='log10 amplitude [rad/s$^2$]')
    axes[0].set_ylabel('order')
    fig.tight_layout()
    name = f'waterfall_runup_{damper}.png'
    savefig(fig, os.path.join(out, name), dpi=80)
    plt.close(fig)
    return name


def fig40_41(out, runs, second, attn):
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    for damper in ('dmf', 'bifilar'):
        colour = COLOURS[damper]
        est = runs['runup', damper, 36 if damper == 'dmf' else 32]['est']
        ok = est['flags'] == 0
        # broken where flagged (a line through the clean ones only bridged a dropout)
        axes[0].semilogy(est['rpm'], gapped(est['o2_J10'], ok), color=colour, lw=0.8,
                         label=f'J10 {damper}')
        with np.errstate(divide='ignore', invalid='ignore'):
            attn = 100 * (1 - gapped(est['o2_J10'], ok) / est['o2_J8'])
        axes[2].plot(est['rpm'], attn, color=colour, lw=0.6, label=f'model {damper}')
        fit = [r for r in RUNUP_RPM if r in cal.FIT_RPM]
        held = [r for r in RUNUP_RPM if r not in cal.FIT_RPM]
        axes[2].plot(fit, [PAPER_RUNUP[damper][r] for r in fit], 'o', color=colour,
                     label=f'paper {damper} (fit points)')
        axes[2].plot(held, [PAPER_RUNUP[damper][r] for r in held], 'o', mfc='none',
                     color=colour, label=f'paper {damper} (held out)')
        axes[1].semilogy(SPEEDS, [second[r, damper][1] for r in SPEEDS], 'o-', color=colour,
                         label=f'J10 {damper}')
    axes[0].set_title('Fig. 40 analog: J10 2nd order, run-up\n(vehicle-test chain: pickup, '
                      'tacho, tracker)', fontsize=10)
    axes[1].set_title('Fig. 41 analog: J10 2nd order, steady\nsimulation (Table 5; the '
                      "paper's values were lost)", fontsize=10)
    axes[2].set_title("attenuation J8 -> J10, 2nd order, run-up\n(model against the paper's "
                      'vehicle test)', fontsize=10)
    axes[2].set_ylabel('attenuation 1 - J10 / J8 [%]')
    for ax in axes:
        ax.set_xlabel('engine speed [rpm]')
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=7, loc='upper center', bbox_to_anchor=(0.5, -0.14), ncol=2)
    axes[0].set_ylabel('J10 2nd-order amplitude [rad/s$^2$]')
    axes[1].set_ylabel('J10 2nd-order amplitude [rad/s$^2$]')
    fig.tight_layout()
    savefig(fig, os.path.join(out, 'fig40_41.png'), dpi=80)
    plt.close(fig)
    return 'fig40_41.png'


def run_report(out, config_dir=None, calibrated_dir=None, use_default=False, progress=None):
    progress = progress or say
    t0 = time.perf_counter()
    config_dir = config_dir or default_config_dir()
    calibrated_dir = calibrated_dir or os.path.join(config_dir, 'calibrated')
    use_cal = (not use_default) and os.path.isfile(os.path.join(calibrated_dir,
                                                                'driving_bifilar.yaml'))
    test_dir = calibrated_dir if use_cal else config_dir
    os.makedirs(out, exist_ok=True)
    study_dir = os.path.join(calibrated_dir, cal.STUDY_SUBDIR) if use_cal else config_dir
    progress(f'1/3 simulation study ({"identified" if use_cal else "default"} chains) ...')
    overall, second, rl_rows = run_study(out, config_dir=study_dir, progress=progress)
    which = 'calibrated' if use_cal else 'default'
    progress(f'2/3 vehicle tests through the measurement chain ({which} chains) ...')
    runs = {}
    for profile, damper, fig_no in RUNS:
        cond = 'idle' if profile == 'idle' else 'driving'
        runs[profile, damper, fig_no] = vehicle_test(
            os.path.join(test_dir, f'{cond}_{damper}.yaml'), profile)
        progress(f'    {profile} {damper} done ({time.perf_counter() - t0:.0f} s)')
    files = run_figures(out, {k: v for k, v in runs.items()})
    attn = {}
    for (profile, damper, _), data in runs.items():
        if profile == 'idle':
            tab = idle_table(data['est'])
            for key in ('overall', 'order2'):
                a8, a10 = tab[key]
                attn['idle_' + key, 750, damper] = 100 * (1 - a10 / a8)
        else:
            for rpm, (a8, a10) in runup_table(data['est']).items():
                attn['runup_order2', rpm, damper] = 100 * (1 - a10 / a8)
    f4041 = fig40_41(out, runs, second, attn)
    progress('3/3 identification tables ...')
    ident = read_identification(calibrated_dir) if use_cal else None
    if ident is not None:
        ident['defaults'] = documented_defaults(config_dir)
    write_attenuation_csv(os.path.join(out, 'attenuation.csv'), attn)
    text = markdown(overall, second, rl_rows, attn, files, f4041, ident, use_cal, test_dir,
                    study_dir, time.perf_counter() - t0)
    with atomic_open(os.path.join(out, 'report.md'), 'w', encoding='utf-8') as fh:
        fh.write(text)
    progress(f'report.md done ({time.perf_counter() - t0:.0f} s)')
    return text, attn


def read_identification(calibrated_dir):
    """The three CSVs of ``dmf-cpva calibrate`` (missing ones as None)."""
    out = {}
    for key, name, reader in (('params', 'calibration.csv', cal.read_calibration_csv),
                              ('points', 'fit_points.csv', cal.read_points_csv),
                              ('ablation', 'ablation.csv', cal.read_points_csv)):
        path = os.path.join(calibrated_dir, name)
        out[key] = reader(path) if os.path.isfile(path) else None
    return out


def paper_pct(condition, rpm, damper):
    if condition == 'idle_overall':
        return PAPER_IDLE[damper]['overall']
    if condition == 'idle_order2':
        return PAPER_IDLE[damper]['order2']
    return PAPER_RUNUP[damper][rpm]


def write_attenuation_csv(path, attn):
    with atomic_open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(['condition', 'rpm', 'damper', 'paper_pct', 'model_pct'])
        for (cond, rpm, damper), pct in sorted(attn.items()):
            w.writerow([cond, rpm, damper, f'{paper_pct(cond, rpm, damper):.1f}', f'{pct:.2f}'])


def _shown(path):
    """A chain directory as the reader of report.md can find it: relative to the package's
    top level when it lies inside it (config/calibrated), else its own name."""
    top = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    full = os.path.abspath(path)
    if full.startswith(top + os.sep):
        return os.path.relpath(full, top)
    return full


def markdown(overall, second, rl_rows, attn, files, f4041, ident, use_cal, test_dir, study_dir,
             wall):
    L = []
    L.append('# dmf_cpva_ros: the paper reproduced end to end\n')
    kind = 'identified' if use_cal else 'default'
    L.append(f'Generated {datetime.datetime.now():%Y-%m-%d %H:%M} in {wall:.0f} s by '
             f'`dmf-cpva report`.  Equations, assumptions and sources: `docs/model.md`.  '
             f'Simulation tables: the **{kind}** study chains (`{_shown(study_dir)}`).  '
             f'Vehicle tests: the **{"calibrated" if use_cal else "default"}** '
             f'chains (`{_shown(test_dir)}`), through pickups (133 / 60 teeth, 20 MHz '
             f'counter), the 2 kHz / 800 Hz tacho and the streaming 2-revolution tracker.\n')
    L.append('## Table 4: overall amplitude, simulation (rad/s^2)\n')
    L.append("Absolute amplitudes are not comparable with the paper's: its excitation torques "
             'were themselves estimates and its Tables 1-3 (inertias, stiffnesses) were lost, '
             'so a difference of hundreds of rad/s^2 below says little.  The ratios J10 / J8 '
             'in the next table, the attenuations and the trends are what compare.\n')
    L.append("J8 model: the DMF run's (the paper's table has one J8; each absorber run's "
             'own is in `table4.csv` and within a few % of it).\n')
    L.append('| rpm | J8 model | J8 paper | diff | ' + ' | '.join(
        f'J10 {d} model | paper | diff' for d in DAMPERS) + ' |')
    L.append('|---' * 13 + '|')
    for rpm in SPEEDS:
        p = PAPER_TABLE4[rpm]
        cells = [f'{overall[rpm, "dmf"][0]:.0f}', f'{p[0]}',
                 f'{overall[rpm, "dmf"][0] - p[0]:+.0f}']
        for k, d in enumerate(DAMPERS):
            v = overall[rpm, d][1]
            cells += [f'{v:.1f}', f'{p[k + 1]}', f'{v - p[k + 1]:+.1f}']
        L.append(f'| {rpm} | ' + ' | '.join(cells) + ' |')
    L.append('\n### Table 4 as ratios J10 / J8 (what the identification fits; 1500 and 2500 rpm '
             "held out; each chain's J10 over the J8 of its own run; the simple's own ratio not "
             "fitted: it enters by its J10 over the DMF chain's, t4_simple_dmf below)\n")
    L.append('| rpm | role | ' + ' | '.join(f'{d} model | paper | error %' for d in DAMPERS) +
             ' |')
    L.append('|---' * 11 + '|')
    for rpm in SPEEDS:
        p = PAPER_TABLE4[rpm]
        role = 'held out' if rpm in cal.T4_HELD_OUT_RPM else 'fit'
        cells = []
        for k, d in enumerate(DAMPERS):
            m = overall[rpm, d][1] / overall[rpm, d][0]
            pr = p[k + 1] / p[0]
            cells += [f'{m:.3f}', f'{pr:.3f}', f'{100 * (m / pr - 1):+.0f}']
        L.append(f'| {rpm} | {role} | ' + ' | '.join(cells) + ' |')
    L.append("\n## Table 5: 2nd-order amplitude, simulation (rad/s^2; the paper's values "
             'did not survive)\n')
    L.append('| rpm | J8 (DMF run) | J10 DMF | J10 simple | J10 bifilar | J8 (bifilar run) | '
             'attenuation bifilar % (its own J8) |')
    L.append('|---|---|---|---|---|---|---|')
    for rpm in SPEEDS:
        j8 = second[rpm, 'dmf'][0]
        j8b, j10b = second[rpm, 'bifilar']
        L.append(f'| {rpm} | {j8:.0f} | ' + ' | '.join(f'{second[rpm, d][1]:.2f}'
                                                     for d in DAMPERS) +
                 f' | {j8b:.0f} | {100 * (1 - j10b / j8b):.1f} |')
    L.append('\n![Tables 4 and 5](tables_4_5.png)\n')
    L.append('Time histories and spectra (Figs. 6-17 analogs): ' + ', '.join(
        f'[{r} rpm](time_{r}rpm.png) / [FFT](fft_{r}rpm.png)' for r in SPEEDS) + '\n')
    L.append('## R + l study (Fig. 19 analog, R = 4 l)\n')
    L.append('| R + l [mm] | J10 2nd order [rad/s^2] |')
    L.append('|---|---|')
    for r, a in rl_rows:
        L.append(f'| {1000 * r:.1f} | {a:.3f} |')
    L.append('\n![R + l](fig19_rl_study.png)\n')
    L.append('## Vehicle tests: Tables 6-11 analogs (attenuation J8 -> J10, %)\n')
    L.append('| condition | rpm | damper | paper | model | diff | judged as |')
    L.append('|---|---|---|---|---|---|---|')
    for (cond, rpm, damper), pct in sorted(attn.items(), key=lambda kv: (kv[0][2], kv[0][0],
                                                                        kv[0][1])):
        p = paper_pct(cond, rpm, damper)
        role = 'held out' if cond == 'runup_order2' and rpm in cal.HELD_OUT_RPM else 'fit point'
        L.append(f'| {cond} | {rpm} | {damper} | {p:.1f} | {pct:.1f} | {pct - p:+.1f} | {role} |')
    fit_err = [attn[k] - paper_pct(*k) for k in attn
               if not (k[0] == 'runup_order2' and k[1] in cal.HELD_OUT_RPM)]
    held_err = [attn[k] - paper_pct(*k) for k in attn
                if k[0] == 'runup_order2' and k[1] in cal.HELD_OUT_RPM]
    L.append(f'\nRMS error at the fit points {cal.rms(fit_err):.1f} %-points; at the held-out '
             f'points 1500 / 2500 / 3400 rpm {cal.rms(held_err):.1f} %-points.\n')
    for key, name in files.items():
        label = ' '.join(str(k) for k in key) if isinstance(key, tuple) else str(key)
        L.append(f'![{label}]({name})')
    L.append(f'\n![Figs. 40, 41]({f4041})\n')
    L += identification_markdown(ident)
    L.append('\n## Limits\n')
    L.append("- The paper lost its Tables 1-3; the chain data are the documented assumptions of "
             "`docs/model.md` where not identified.  Absolute amplitudes are not comparable with "
             "the paper's (its excitation was itself an estimate); ratios, attenuations and "
             'trends are.\n- The identification fits steady simulations; the vehicle-test '
             'numbers above come from the run-up through the measurement chain, so they differ '
             'from the fit table by the run-up transient.\n')
    return '\n'.join(L) + '\n'


def documented_defaults(config_dir):
    """The parameters' values in the documented default chains (the fit's cold start);
    {} when the chains cannot be read."""
    from ..errors import DmfCpvaError
    try:
        return cal.defaults(cal.load_raws(config_dir))
    except (DmfCpvaError, OSError):
        return {}


def plausibility(name, value, std, lower, upper):
    """A short word on an identified value: where it sits in its bounds (and their source,
    docs/model.md section 9) and whether the published numbers determine it."""
    source = {p[0]: p[6] for p in cal.PARAMS}.get(name, '')
    if name == 'dmf_K1':
        where = (f'{value * np.pi / 180:.1f} N*m/deg, inside the production range '
                 f'2-50 N*m/deg' if 2 <= value * np.pi / 180 <= 50 else
                 f'{value * np.pi / 180:.1f} N*m/deg, outside the production range '
                 f'2-50 N*m/deg')
    else:
        frac = (np.log(value / lower) / np.log(upper / lower)
                if value > 0 and lower > 0 and upper > lower else float('nan'))
        part = ('at the low end of' if frac < 0.2 else 'at the high end of' if frac > 0.8
                else 'inside')
        where = f'{part} the plausible range ({source})' if source else f'{part} its bounds'
    if not np.isfinite(std):
        det = 'no uncertainty'
    elif std > abs(value):
        det = 'poorly identified (std > value)'
    else:
        det = f'identified to +-{100 * std / abs(value):.0f} %'
    return f'{where}; {det}'


def _paper(row):
    """The paper's number of a fit_points.csv / ablation.csv row, from the constants (the
    CSVs keep five digits: 0.11165 of 115 / 1030 would read 0.1116 at four)."""
    return cal.paper_value((row['point'], int(row['rpm']), row['damper']))


def goal_error(row):
    """The goals' measure of a row (Table 4 in % of the paper's value, the tests in
    %-points), from its model value: both tables of the report round this one number once
    (ablation.csv's own two-decimal error, rounded again, could read -3.5 beside -3.4)."""
    paper, model = _paper(row), float(row['model'])
    return 100.0 * (model / paper - 1.0) if row['point'].startswith('t4') else model - paper


def identification_markdown(ident):
    L = ['## Identification (`dmf-cpva calibrate`, docs/model.md section 9)\n']
    if not ident or not ident.get('params'):
        L.append('No `config/calibrated/calibration.csv`: the default chains were used.\n')
        return L
    L.append('Bounded least squares on the fit subset only (Table 4 at 800 / 1000 / 2000 / 3000 '
             'rpm, vehicle tests at idle and 1000 / 2000 / 3000 rpm); std: 1-sigma from the '
             'Gauss-Newton covariance of the final Jacobian.\n')
    L.append('Default: the value in the documented default chains (docs/model.md; the cold '
             'start of the fit).  Plausibility: where the value sits in its bounds, whose '
             'source is given; "poorly identified" where the std exceeds the value (the '
             'published numbers do not determine it; the DMF parameters trade off along a '
             'valley).\n')
    defaults = ident.get('defaults') or {}
    L.append('| parameter | default | identified | x default | bounds | std | unit | '
             'plausibility |')
    L.append('|---|---|---|---|---|---|---|---|')
    for name, p in ident['params'].items():
        d = defaults.get(name)
        dtext = f'{d:.4g}' if d is not None else 'n/a'
        ratio = f'{p["value"] / d:.2g}' if d else 'n/a'
        L.append(f'| {name} | {dtext} | {p["value"]:.4g} | {ratio} | {p["lower"]:g} - '
                 f'{p["upper"]:g} | {p["std"]:.3g} | {p["unit"]} | '
                 f'{plausibility(name, p["value"], p["std"], p["lower"], p["upper"])} |')
    if ident.get('points'):
        L.append('\n### Fit and held-out points (steady simulations)\n')
        L.append("error: the goals' measure, the Table 4 points in % of the paper's value "
                 "(goal within 25 %), the tests' attenuation in %-points (goal within 5).  "
                 "error / tolerance: the fit's residual, for Table 4 log(model / paper) / "
                 'log(1.25) (1.0 at +25 % and at -20 %, a ratio scale: so -24 % is 1.23), '
                 'for the tests the difference / 5 points.\n')
        L.append('| point | rpm | damper | role | paper | model | error | error / tolerance |')
        L.append('|---|---|---|---|---|---|---|---|')
        for r in sorted(ident['points'], key=lambda r: (r['role'], r['point'], int(r['rpm']),
                                                       r['damper'])):
            paper, model = _paper(r), float(r['model'])
            err = f'{goal_error(r):+.1f} ' + ('%' if r['point'].startswith('t4') else 'pts')
            L.append(f'| {r["point"]} | {r["rpm"]} | {r["damper"]} | {r["role"]} | '
                     f'{paper:.4g} | {model:.4g} | {err} | {r["error_tolerances"]} |')
    if ident.get('ablation'):
        L.append('\n### Ablation: held-out errors with one piece of the physics removed\n')
        L.append('Steady simulations at the held-out points; test attenuation error in %-points, '
                 'Table 4 ratio error in %.\n')
        labels = list(dict.fromkeys(r['ablation'] for r in ident['ablation']))
        keys = list(dict.fromkeys((r['point'], r['rpm'], r['damper'])
                                  for r in ident['ablation']))
        val = {(r['ablation'], r['point'], r['rpm'], r['damper']): goal_error(r)
               for r in ident['ablation']}
        L.append('| point | ' + ' | '.join(labels) + ' |')
        L.append('|---' * (len(labels) + 1) + '|')
        for k in keys:
            L.append(f'| {k[0]} {k[1]} {k[2]} | ' +
                     ' | '.join(f'{val[(lab,) + k]:+.1f}' for lab in labels) + ' |')
        L.append('| **RMS, test points** | ' + ' | '.join(
            f'{cal.rms([val[(lab,) + k] for k in keys if k[0].startswith("runup")]):.1f}'
            for lab in labels) + ' |')
        L.append('| **RMS, Table 4 points** | ' + ' | '.join(
            f'{cal.rms([val[(lab,) + k] for k in keys if k[0].startswith("t4")]):.1f}'
            for lab in labels) + ' |')
    L.append('')
    return L

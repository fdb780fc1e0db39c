"""``dmf-cpva report``: the paper end to end in one command.

1. the simulation study (Tables 4, 5, the R + l study, Figs. 6-17 and 19) with the documented
   default chains;
2. the four vehicle tests (idle ~750 rpm for 20 s, run-up 1000 -> 3500 rpm in 17 s, DMF and
   DMF + bifilar) through the pickups, the tacho and the streaming tracker - the same code the
   nodes run - with the calibrated chains if ``config/calibrated/`` exists (else the defaults);
3. the calibration judged on held-out speeds and the sensitivity of every attenuation to every
   fitted parameter;
written to ``DIR/report.md`` with its figures and ``DIR/attenuation.csv``.
"""
import csv
import datetime
import os
import sys
import time

import numpy as np

from . import calibration as cal
from .config import load_config
from .live import LiveSimulator
from .report import (
    PAPER_IDLE,
    PAPER_RUNUP,
    RUNUP_RPM,
    estimates_from_rows,
    idle_table,
    runup_table,
)
from .study import DAMPERS, PAPER_TABLE4, SPEEDS, default_config_dir, run_study
from .tracking import DualTracker, differentiate, track
from .units import RAD_S_TO_RPM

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


def run_figures(out, runs):
    plt = _plt()
    files = {}
    for (profile, damper, fig_no), data in runs.items():
        t, w = data['t'], data['omega']
        est = data['est']
        label = f'{profile} {damper.upper() if damper == "dmf" else "DMF + bifilar"}'
        fig, axes = plt.subplots(3, 1, figsize=(9, 8.5))
        axes[0].plot(t, w[0] * RAD_S_TO_RPM, color='tab:red', lw=0.7, label='engine (J8)')
        axes[0].plot(t, w[1] * RAD_S_TO_RPM, color='tab:green', lw=0.7,
                     label='gearbox input (J10)')
        axes[0].set_ylabel('speed [rpm]')
        axes[0].set_title(f'Fig. {fig_no} analog: speeds, {label}')
        acc8, acc10 = differentiate(w[0], 2000.0), differentiate(w[1], 2000.0)
        axes[1].plot(t, acc8, color='tab:red', lw=0.4, label='J8')
        axes[1].plot(t, acc10, color='tab:green', lw=0.4, label='J10')
        axes[1].set_ylabel('overall accel. [rad/s$^2$]')
        axes[1].set_title(f'Fig. {fig_no + 1} analog: overall angular acceleration')
        ok = est['flags'] == 0
        x = est['t'] if profile == 'idle' else est['rpm']
        axes[2].plot(x[ok], est['o2_J8'][ok], color='tab:red', lw=0.8, label='J8 2nd order')
        axes[2].plot(x[ok], est['o2_J10'][ok], color='tab:green', lw=0.8, label='J10 2nd order')
        axes[2].set_yscale('log')
        axes[2].set_xlabel('time [s]' if profile == 'idle' else 'engine speed [rpm]')
        axes[2].set_ylabel('2nd order [rad/s$^2$]')
        axes[2].set_title(f'Fig. {fig_no + 2} analog: 2nd-order angular acceleration')
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc='upper right')
        axes[0].set_xlabel('time [s]')
        axes[1].set_xlabel('time [s]')
        fig.tight_layout()
        name = f'fig{fig_no}_{profile}_{damper}.png'
        fig.savefig(os.path.join(out, name), dpi=80)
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
    for ax, ch, name in ((axes[0], 0, 'J8'), (axes[1], 1, 'J10')):
        res = track(t, w[ch], orders=orders, omega_ref=w[0], revs=2.0, hop_revs=2.0)
        amp = np.maximum(res.amplitude.T, 1e-2)
        rpm = np.maximum.accumulate(res.rpm)          # the run-up's speed axis, monotonic
        mesh = ax.pcolormesh(rpm, orders, np.log10(amp), shading='nearest', cmap='viridis')
        ax.set_xlabel('engine speed [rpm]')
        ax.set_title(f'{name} order map, run-up {damper}')
        fig.colorbar(mesh, ax=ax, label='log10 amplitude [rad/s$^2$]')
    axes[0].set_ylabel('order')
    fig.tight_layout()
    name = f'waterfall_runup_{damper}.png'
    fig.savefig(os.path.join(out, name), dpi=80)
    plt.close(fig)
    return name


def fig40_41(out, runs, second, attn):
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for damper, colour in (('dmf', 'tab:green'), ('bifilar', 'black')):
        est = runs['runup', damper, 36 if damper == 'dmf' else 32]['est']
        ok = est['flags'] == 0
        axes[0].semilogy(est['rpm'][ok], est['o2_J10'][ok], color=colour, lw=0.8,
                         label=f'J10 {damper}')
        axes[2].plot(est['rpm'][ok], 100 * (1 - est['o2_J10'][ok] / est['o2_J8'][ok]),
                     color=colour, lw=0.6, label=f'model {damper}')
        fit = [r for r in RUNUP_RPM if r in cal.FIT_RPM]
        held = [r for r in RUNUP_RPM if r not in cal.FIT_RPM]
        axes[2].plot(fit, [PAPER_RUNUP[damper][r] for r in fit], 'o', color=colour,
                     label=f'paper {damper} (fit points)')
        axes[2].plot(held, [PAPER_RUNUP[damper][r] for r in held], 'o', mfc='none',
                     color=colour, label=f'paper {damper} (held out)')
        axes[1].semilogy(SPEEDS, [second[r, damper][1] for r in SPEEDS], 'o-', color=colour,
                         label=f'J10 {damper}')
    axes[0].set_title('Fig. 40 analog: test J10 2nd order (model, measured chain)')
    axes[1].set_title('Fig. 41 analog: simulation J10 2nd order (Table 5)')
    axes[2].set_title('run-up attenuation J8 -> J10, 2nd order')
    axes[2].set_ylabel('attenuation [%]')
    for ax in axes:
        ax.set_xlabel('engine speed [rpm]')
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=7)
    axes[0].set_ylabel('amplitude [rad/s$^2$]')
    fig.tight_layout()
    fig.savefig(os.path.join(out, 'fig40_41.png'), dpi=80)
    plt.close(fig)
    return 'fig40_41.png'


def run_report(out, config_dir=None, calibrated_dir=None, use_default=False, progress=None):
    progress = progress or (lambda m: print(m, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    config_dir = config_dir or default_config_dir()
    calibrated_dir = calibrated_dir or os.path.join(config_dir, 'calibrated')
    use_cal = (not use_default) and os.path.isfile(os.path.join(calibrated_dir,
                                                                'driving_bifilar.yaml'))
    test_dir = calibrated_dir if use_cal else config_dir
    os.makedirs(out, exist_ok=True)
    progress('1/3 simulation study (default chains) ...')
    overall, second, rl_rows = run_study(out, config_dir=config_dir, progress=progress)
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
    progress('3/3 calibration check and sensitivities ...')
    raws = cal.load_raws(config_dir)
    values = cal.read_values(os.path.join(calibrated_dir, 'driving_bifilar.yaml')) if use_cal \
        else cal.defaults(raws)
    base, sens = cal.sensitivity(raws, values)
    write_attenuation_csv(os.path.join(out, 'attenuation.csv'), attn)
    text = markdown(overall, second, rl_rows, attn, files, f4041, values, cal.defaults(raws),
                    base, sens, use_cal, test_dir, time.perf_counter() - t0)
    with open(os.path.join(out, 'report.md'), 'w', encoding='utf-8') as fh:
        fh.write(text)
    progress(f'wrote {out}/report.md ({time.perf_counter() - t0:.0f} s)')
    return text, attn


def paper_pct(condition, rpm, damper):
    if condition == 'idle_overall':
        return PAPER_IDLE[damper]['overall']
    if condition == 'idle_order2':
        return PAPER_IDLE[damper]['order2']
    return PAPER_RUNUP[damper][rpm]


def write_attenuation_csv(path, attn):
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['condition', 'rpm', 'damper', 'paper_pct', 'model_pct'])
        for (cond, rpm, damper), pct in sorted(attn.items()):
            w.writerow([cond, rpm, damper, f'{paper_pct(cond, rpm, damper):.1f}', f'{pct:.2f}'])


def markdown(overall, second, rl_rows, attn, files, f4041, values, defaults, base, sens,
             use_cal, test_dir, wall):
    L = []
    L.append('# dmf_cpva_ros: the paper reproduced end to end\n')
    L.append(f'Generated {datetime.datetime.now():%Y-%m-%d %H:%M} in {wall:.0f} s by '
             f'`dmf-cpva report`.  Simulation tables: the documented default chains '
             f'(`config/`).  Vehicle tests: the **{"calibrated" if use_cal else "default"}** '
             f'chains (`{os.path.relpath(test_dir)}`), through pickups (133 / 60 teeth, 20 MHz '
             f'counter), the 2 kHz / 800 Hz tacho and the streaming 2-revolution tracker.\n')
    L.append('## Table 4: overall amplitude, simulation (rad/s^2)\n')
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
    L.append("\n## Table 5: 2nd-order amplitude, simulation (rad/s^2; the paper's values "
             'did not survive)\n')
    L.append('| rpm | J8 | J10 DMF | J10 simple | J10 bifilar | attenuation bifilar % |')
    L.append('|---|---|---|---|---|---|')
    for rpm in SPEEDS:
        j8 = second[rpm, 'dmf'][0]
        L.append(f'| {rpm} | {j8:.0f} | ' + ' | '.join(f'{second[rpm, d][1]:.2f}'
                                                     for d in DAMPERS) +
                 f' | {100 * (1 - second[rpm, "bifilar"][1] / second[rpm, "bifilar"][0]):.1f} |')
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
        L.append(f'![{key}]({name})')
    L.append(f'\n![Figs. 40, 41]({f4041})\n')
    L.append('## Calibration\n')
    L.append('Fitted by `dmf-cpva calibrate` to the fit points only (idle overall and 2nd '
             'order, run-up 1000 / 2000 / 3000 rpm, DMF and bifilar), bounded least squares on '
             'steady simulations; the held-out speeds were never seen.  Values '
             + ('(used):\n' if use_cal else
                '(not used: no config/calibrated/ found, defaults shown):\n'))
    L.append('| parameter | default | calibrated |')
    L.append('|---|---|---|')
    units = {p[0]: p[1] for p in cal.PARAMS}
    for k in cal.NAMES:
        L.append(f'| {k} [{units[k]}] | {defaults.get(k, float("nan")):.4g} | '
                 f'{values.get(k, float("nan")):.4g} |')
    L.append('\n### Sensitivity: change of each attenuation [%-points] for +10 % of a '
             'parameter (steady simulations)\n')
    keys = sorted(base)
    L.append('| parameter | ' + ' | '.join(f'{c} {d}' for c, d in keys) + ' |')
    L.append('|---' * (len(keys) + 1) + '|')
    L.append('| (value) | ' + ' | '.join(f'{base[k]:.1f}' for k in keys) + ' |')
    for name, row in sens.items():
        L.append(f'| {name} | ' + ' | '.join(f'{row[k]:+.2f}' for k in keys) + ' |')
    L.append('\n## Limits\n')
    L.append('- The paper lost its Tables 1-3; chain data and excitation are the documented '
             'assumptions of MODEL.md (default) or fitted (calibrated).  Absolute amplitudes '
             "are not comparable with the paper's (its excitation was itself an estimate); "
             'attenuations and trends are.\n- The calibration is a least-squares fit of 7 '
             'parameters to 10 numbers; the held-out error, not the fit error, says how far to '
             'trust it.\n')
    return '\n'.join(L) + '\n'

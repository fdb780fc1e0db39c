"""The paper's simulation study (sections 4-5): Tables 4 and 5, the R + l study, figures.

Idle: the 10-DOF chains at 800 rpm; driving: the 11-DOF chains at 1000-3000 rpm; each steady
run is judged after its settling time over whole engine cycles of the primary flywheel.
"""
import csv
import os

import numpy as np

from ..config import build_config, read_raw
from ..figures import COLOURS
from ..model.analysis import amplitude_spectrum, steady_amplitudes, whole_revolutions
from ..model.chain import simulate
from ..outputs import atomic_open, savefig, say

DAMPERS = ('dmf', 'simple', 'bifilar')
SPEEDS = (800, 1000, 1500, 2000, 2500, 3000)
RL_RANGE = (0.132, 0.154)

# docs/model.md section 8 (the paper's Table 4, overall; Table 5 is not in the surviving text)
PAPER_TABLE4 = {
    800: (210, 90, 53, 30), 1000: (1350, 800, 495, 152), 1500: (1065, 250, 165, 80),
    2000: (1030, 115, 92, 31), 2500: (1030, 95, 85, 23), 3000: (1030, 96, 85, 21),
}


def default_config_dir():
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # the package
    for cand in (os.path.join(here, '..', 'config'),
                 os.path.join(here, '..', '..', '..', '..', 'share', 'dmf_cpva_ros', 'config')):
        if os.path.isfile(os.path.join(cand, 'idle_dmf.yaml')):
            return os.path.abspath(cand)
    return os.path.abspath(os.path.join(here, '..', 'config'))


def default_study_dir():
    """The identified study chains (config/calibrated/study, dmf-cpva calibrate) when
    present, else the documented default chains (config/)."""
    base = default_config_dir()
    cal = os.path.join(base, 'calibrated', 'study')
    return cal if os.path.isfile(os.path.join(cal, 'driving_bifilar.yaml')) else base


def chain_path(config_dir, rpm, damper):
    cond = 'idle' if rpm < 900 else 'driving'
    return os.path.join(config_dir, f'{cond}_{damper}.yaml')


def load_chain(path, absorber_override=None):
    raw = read_raw(path)
    if absorber_override:
        raw['absorbers'] = [dict(raw['absorbers'][0], **absorber_override)]
    return build_config(raw, path)


def steady_point(config, rpm, duration=None, settle=None, keep=False, max_steps=None):
    """Simulate a steady speed; return (J8 overall, J8 2nd, J10 overall, J10 2nd[, result]);
    ``max_steps``: refuse a run of more steps (chain.MAX_STEPS by default)."""
    prof = config.profiles['steady']
    duration = duration or prof['duration']
    settle = prof['settle'] if settle is None else settle
    res = simulate(config, 'steady', rpm=rpm, duration=duration, max_steps=max_steps)
    eng, gbx = config.role('engine'), config.role('gearbox')
    order = config.engine.main_order if config.engine else 2.0
    j8 = steady_amplitudes(res, eng, order, settle, ref=eng)
    j10 = steady_amplitudes(res, gbx, order, settle, ref=eng)
    out = (j8[0], j8[1], j10[0], j10[1])
    return out + (res,) if keep else out


def study_case(case):
    """One case of the study (a pure function of ``case``, run in any worker process):
    ('table', config_path, rpm, keep) -> (j8o, j8s, j10o, j10s[, result]);
    ('rl', config_path, rpm, r_sum) -> J10 2nd-order amplitude with R = 4 l, R + l = r_sum."""
    if case[0] == 'table':
        _, path, rpm, keep = case
        return steady_point(load_chain(path), rpm, keep=keep)
    _, path, rpm, r_sum = case
    l = r_sum / 5.0
    return steady_point(load_chain(path, {'R': 4.0 * l, 'l': l}), rpm)[3]


def _describe(case, res):
    if case[0] == 'table':
        rpm, damper = case[2], os.path.basename(case[1]).split('_', 1)[1][:-5]
        j8o, _, j10o, j10s = res[:4]
        return (f'{rpm:5d} rpm {damper:8s} J8 {j8o:8.1f}  J10 {j10o:7.1f} rad/s^2 overall, '
                f'J10 2nd {j10s:7.1f}')
    return (f'R + l = {case[3] * 1000:.1f} mm at {case[2]:.0f} rpm: J10 2nd order '
            f'{res:.2f} rad/s^2')


def run_study(out_dir, config_dir=None, progress=None, plots=True, rl_rpm=1500.0, rl_points=12,
              workers=None):
    """Run the whole study, its cases in parallel on ``workers`` processes (default: every
    core; :func:`dmf_cpva_ros.sweep.run_cases`); write the CSVs and figures into ``out_dir``;
    return the tables.  The numbers do not depend on ``workers``."""
    from ..sweep import compile_notice, run_cases, warm_kernel
    config_dir = config_dir or default_study_dir()
    progress = progress or say
    os.makedirs(out_dir, exist_ok=True)
    keys = [(rpm, damper) for rpm in SPEEDS for damper in DAMPERS]
    cases = [('table', chain_path(config_dir, rpm, damper), rpm, plots) for rpm, damper in keys]
    r_sums = [float(x) for x in np.linspace(RL_RANGE[0], RL_RANGE[1], rl_points)]
    base = chain_path(config_dir, rl_rpm, 'bifilar')
    cases += [('rl', base, rl_rpm, r_sum) for r_sum in r_sums]
    compile_notice(load_chain(base), progress)
    results = run_cases(study_case, cases, workers=workers, progress=progress,
                        describe=_describe, warm=lambda: warm_kernel(load_chain(base)))
    overall, second, runs = {}, {}, {}
    for (rpm, damper), case, res in zip(keys, cases, results):
        j8o, j8s, j10o, j10s = res[:4]
        overall[rpm, damper] = (j8o, j10o)
        second[rpm, damper] = (j8s, j10s)
        if plots:
            runs[rpm, damper] = (load_chain(case[1]), res[4])
    rl_rows = list(zip(r_sums, results[len(keys):]))
    write_table(os.path.join(out_dir, 'table4.csv'), overall)
    write_table(os.path.join(out_dir, 'table5.csv'), second)
    with atomic_open(os.path.join(out_dir, 'rl_study.csv'), 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(['r_plus_l_m', 'j10_order2_rad_s2'])
        for r_sum, amp in rl_rows:
            w.writerow([f'{r_sum:.5f}', f'{amp:.4f}'])
    if plots:
        progress('writing figures ...')
        write_figures(out_dir, runs, overall, second, rl_rows, rl_rpm)
    return overall, second, rl_rows


def write_table(path, table):
    """The paper's layout (one J8 column, the DMF run's: J8 hardly depends on the damper),
    then each absorber run's own J8, so that every chain's J10 / J8 can be formed from its
    own run (as the report's ratio table does): J8_simple, J8_bifilar."""
    with atomic_open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(['rpm', 'J8', 'J10_dmf', 'J10_simple', 'J10_bifilar', 'J8_simple',
                    'J8_bifilar'])
        for rpm in SPEEDS:
            w.writerow([rpm, f'{table[rpm, "dmf"][0]:.3f}'] +
                       [f'{table[rpm, d][1]:.3f}' for d in DAMPERS] +
                       [f'{table[rpm, d][0]:.3f}' for d in DAMPERS[1:]])


def format_table(title, table, paper=None):
    lines = [title, f'{"rpm":>5}  {"J8":>15}  {"J10 DMF":>15}  {"J10 simple":>15}  '
             f'{"J10 bifilar":>15}']
    for rpm in SPEEDS:
        vals = [table[rpm, 'dmf'][0]] + [table[rpm, d][1] for d in DAMPERS]
        cells = []
        for k, v in enumerate(vals):
            ref = f' ({paper[rpm][k]:g})' if paper else ''
            cells.append(f'{v:8.1f}{ref:>7}')
        lines.append(f'{rpm:5d}  ' + '  '.join(c.rjust(15) for c in cells))
    if paper:
        lines.append('       model (paper), rad/s^2, half peak-to-peak')
    return '\n'.join(lines)


def write_figures(out_dir, runs, overall, second, rl_rows, rl_rpm):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    colours = COLOURS
    def per_damper(rpm, path, xlabel, ylabel, title, curve, xlim=None, log=False):
        """J8 of the DMF run and J10 of every damper, one figure; ``log``: a log amplitude
        axis down to 1e-3 of the largest peak (a spectrum: on a linear one the bifilar's
        J10 and every order above the 4th lay on zero under J8's 2nd)."""
        fig, ax = plt.subplots(figsize=(9.2, 4))
        cfg, res = runs[rpm, 'dmf']
        ax.plot(*curve(cfg, res, cfg.role('engine')), color=colours['J8'], lw=0.8,
                label='J8 primary')
        for damper in DAMPERS:
            c2, r2 = runs[rpm, damper]
            ax.plot(*curve(c2, r2, c2.role('gearbox')), color=colours[damper], lw=0.9,
                    label=f'J10 {damper}')
        if xlim:
            ax.set_xlim(*xlim)
        if log:
            top = max(np.nanmax(ln.get_ydata()) for ln in ax.get_lines())
            ax.set_yscale('log')
            ax.set_ylim(1e-3 * top, 2.0 * top)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8)   # off the data
        ax.grid(alpha=0.3)
        fig.tight_layout()
        savefig(fig, os.path.join(out_dir, path), dpi=90)
        plt.close(fig)

    def last_quarter_second(cfg, res, ch):
        sel = res.t > res.t[-1] - 0.25
        return res.t[sel], res.a[sel, ch]

    def spectrum(cfg, res, ch):
        # whole engine cycles of the primary: the orders fall on bins, no leakage
        sel = res.t >= cfg.profiles['steady']['settle']
        i0, i1 = whole_revolutions(res.q[sel, cfg.role('engine')])
        return amplitude_spectrum(res.t[sel][i0:i1], res.a[sel, ch][i0:i1])

    for rpm in SPEEDS:
        per_damper(rpm, f'time_{rpm}rpm.png', 'time [s]', 'angular acceleration [rad/s$^2$]',
                   f'{rpm} rpm: J8 and J10 angular acceleration (paper Figs. 6, 8-12)',
                   last_quarter_second)
        per_damper(rpm, f'fft_{rpm}rpm.png', 'frequency [Hz]', 'amplitude [rad/s$^2$]',
                   f'{rpm} rpm: FFT of angular acceleration (order 2 at {2 * rpm / 60:.1f} Hz)',
                   spectrum, xlim=(0, min(800, 12 * rpm / 60)), log=True)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    names = {'dmf': 'DMF', 'simple': 'DMF + simple', 'bifilar': 'DMF + bifilar'}
    for ax, table, label in ((axes[0], overall, 'overall'), (axes[1], second, '2nd order')):
        ax.semilogy(SPEEDS, [table[r, 'dmf'][0] for r in SPEEDS], 'o-', color=colours['J8'],
                    label='J8 primary, model (DMF)')
        for damper in DAMPERS:
            ax.semilogy(SPEEDS, [table[r, damper][1] for r in SPEEDS], 'o-',
                        color=colours[damper], label=f'J10 gearbox, model, {names[damper]}')
        if label == 'overall':              # the paper's Table 4: J8 and the three J10 columns
            ax.semilogy(SPEEDS, [PAPER_TABLE4[r][0] for r in SPEEDS], 's--',
                        color=colours['J8'], mfc='none', label='J8 primary, paper')
            for k, damper in enumerate(DAMPERS):
                ax.semilogy(SPEEDS, [PAPER_TABLE4[r][k + 1] for r in SPEEDS], 's--',
                            color=colours[damper], mfc='none',
                            label=f'J10 gearbox, paper, {names[damper]}')
        ax.set_xlabel('engine speed [rpm]')
        ax.set_ylabel(f'{label} amplitude, half peak-to-peak [rad/s$^2$]')
        ax.set_title(f'{"Table 4" if label == "overall" else "Table 5"} analog: {label}')
        ax.grid(alpha=0.3, which='both')
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc='lower center', ncol=4, fontsize=8, frameon=False)
    fig.suptitle('J8 and J10 against engine speed (800 rpm: idle chain; filled: model, '
                 "open: the paper's Table 4)")
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    savefig(fig, os.path.join(out_dir, 'tables_4_5.png'), dpi=90)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([r * 1000 for r, _ in rl_rows], [a for _, a in rl_rows], 'o-k')
    ax.set_xlabel('R + l [mm] (R = 4 l)')
    ax.set_ylabel('J10 2nd-order amplitude [rad/s$^2$]')
    ax.set_title(f'Fig. 19 analog: pendulum geometry at {rl_rpm:.0f} rpm')
    ax.grid(alpha=0.3)
    fig.tight_layout()
    savefig(fig, os.path.join(out_dir, 'fig19_rl_study.png'), dpi=90)
    plt.close(fig)

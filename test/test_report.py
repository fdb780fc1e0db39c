"""The end-to-end report and the calibration machinery (issue 5)."""
import csv
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from dmf_cpva_ros.config import load_config
from dmf_cpva_ros.paper import calibration as cal

from conftest import CONFIG


def test_fit_targets_exclude_the_held_out_points():
    keys = cal.paper_targets()
    assert {(k[0], k[1]) for k in keys if k[0].startswith('t4')} == {
        (kind, rpm) for kind in ('t4_ratio', 't4_j8', 't4_simple_dmf')
        for rpm in (800, 1000, 2000, 3000)}
    # the simple absorber enters by its ratio to the DMF chain, not by its own J10 / J8
    assert {k[2] for k in keys if k[0] == 't4_ratio'} == {'dmf', 'bifilar'}
    assert keys['t4_simple_dmf', 1000, 'simple'] == pytest.approx(495 / 800)
    assert {(k[0], k[1]) for k in keys if not k[0].startswith('t4')} == {
        ('idle_overall', 750), ('idle_order2', 750), ('runup_order2', 1000),
        ('runup_order2', 2000), ('runup_order2', 3000)}
    assert not any(cal.is_held_out(k) for k in keys)
    assert not set(cal.FIT_RPM) & set(cal.HELD_OUT_RPM)
    assert not set(cal.T4_FIT_RPM) & set(cal.T4_HELD_OUT_RPM)
    # the paper's numbers behind the targets (docs/model.md section 8)
    assert keys['t4_ratio', 2000, 'bifilar'] == pytest.approx(31 / 1030)
    assert keys['runup_order2', 3000, 'dmf'] == 68.0


def test_apply_sets_every_parameter_where_the_chain_has_it():
    raws = cal.load_raws(CONFIG)
    vals = {name: (lo * hi) ** 0.5 for name, (lo, hi) in cal.BOUNDS.items()}
    changed = cal.apply(raws, vals)
    got = cal.defaults(changed)
    for name in cal.NAMES:
        assert got[name] == pytest.approx(vals[name])
    # study-only parameters stay off the vehicle-test chains
    assert changed['driving_dmf']['engine'].get('excitation_gain', 1.0) == 1.0
    assert changed['study/driving_dmf']['engine']['excitation_gain'] == pytest.approx(
        vals['sim_gain'])
    assert cal.defaults(raws) != got                       # the originals are untouched


def test_shipped_calibration_loads_and_records_its_values():
    cdir = os.path.join(CONFIG, 'calibrated')
    params = cal.read_calibration_csv(os.path.join(cdir, 'calibration.csv'))
    assert set(params) == set(cal.NAMES)
    for name, p in params.items():
        assert p['lower'] < p['value'] < p['upper'], name
        # no identified value sits on (within 1 % of) a bound
        assert p['value'] > 1.01 * p['lower'] and p['value'] < 0.99 * p['upper'], name
        assert p['std'] >= 0 and math.isfinite(p['std']), name
    cfg = load_config(os.path.join(cdir, 'driving_bifilar.yaml'))
    dmf = next(c for c in cfg.couplings if c.kind == 'dmf')
    assert dmf.params['K1'] == pytest.approx(params['dmf_K1']['value'], rel=1e-4)
    assert dmf.params['mu_arc'] == pytest.approx(params['car_mu_arc']['value'], rel=1e-4)
    assert cfg.absorbers[0].Ca == pytest.approx(params['bifilar_Ca']['value'], rel=1e-4)
    assert cfg.engine.excitation_gain == 1.0
    study = load_config(os.path.join(cdir, 'study', 'driving_simple.yaml'))
    assert study.engine.excitation_gain == pytest.approx(params['sim_gain']['value'], rel=1e-4)
    assert study.absorbers[0].Ca == pytest.approx(params['simple_Ca']['value'], rel=1e-4)


def test_uncertainty_is_the_gauss_newton_covariance():
    """For a linear model r = J x - d the std is sqrt(diag(s^2 (J^T J)^-1)), checked against
    numpy's least-squares solution of the same problem."""
    rng = np.random.default_rng(3)
    jac = rng.normal(size=(20, 3))
    d = jac @ np.array([0.1, -0.2, 0.3]) + 0.05 * rng.normal(size=20)
    x, res_ss, _, _ = np.linalg.lstsq(jac, d, rcond=None)
    r = jac @ x - d
    vals = {'a': 2.0, 'b': 3.0, 'c': 4.0}
    std = cal.uncertainty(jac, r, vals, ('a', 'b', 'c'))
    s2 = res_ss[0] / (20 - 3)
    ref = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac)) * s2)
    for k, n in enumerate('abc'):
        assert std[n] == pytest.approx(vals[n] * ref[k], rel=1e-9)


def test_a_short_fit_lowers_the_misfit_and_writes_the_csv(tmp_path):
    """Two parameters started from the documented defaults: the returned point is better
    than the start by a clear margin, and calibration.csv has the agreed header."""
    res = cal.fit(CONFIG, max_evals=9, progress=lambda m: None,
                  names=('bifilar_Ca', 'input_K'))
    start = res['history'][0][1]
    assert res['rms'] < 0.95 * start, (res['rms'], start)
    # the reported residuals are those of the returned values, not of another trial
    assert res['rms'] == pytest.approx(min(h[1] for h in res['history'][:9]), rel=1e-9)
    cal.write_calibration_csv(str(tmp_path / 'calibration.csv'), res['values'], res['std'],
                              res['names'])
    with open(tmp_path / 'calibration.csv') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['parameter', 'value', 'lower', 'upper', 'unit', 'std']
    assert [r[0] for r in rows[1:]] == ['bifilar_Ca', 'input_K']
    paths = cal.write_calibrated(res['raws'], res['values'], str(tmp_path), note='test')
    assert len(paths) == 10 and all(os.path.isfile(p) for p in paths)
    load_config(paths[0])


def test_the_stages_free_every_parameter_once_the_tuning_after_the_chain():
    freed = [n for _, stage, _ in cal.STAGES for n in stage]
    assert sorted(freed) == sorted(cal.NAMES)
    # stage 1 holds the tested bifilar at the source chains' (design) tuning, stage 2 frees it
    assert cal.STAGES[0][2] == ('car_bifilar_l',) == cal.STAGES[1][1]
    # the study chain's own clutch and swing damping come last, on their own
    assert sorted(cal.STAGES[-1][1]) == sorted(cal.TIES)


def test_tied_study_parameters_follow_their_shared_ones_and_part_when_freed():
    """While tied, a study-only parameter takes its shared parameter's value in every trial
    (so the study chains see the shared clutch); freed, it moves on its own and only the
    study chains carry it."""
    res = cal.fit(CONFIG, max_evals=2, progress=lambda m: None, names=('input_K',),
                  jac_names=(), ties=tuple(cal.TIES))
    for vals, _ in res['history']:
        for name, shared in cal.TIES.items():
            assert vals[name] == vals[shared], name
    assert res['values']['study_input_K'] == res['values']['input_K']
    vals = dict(res['values'], study_input_K=2.0 * res['values']['input_K'])
    chains = cal.apply(res['raws'], vals)
    path = cal.PARAMS[cal.NAMES.index('input_K')][2]
    assert cal._get(chains['driving_dmf'], path(chains['driving_dmf'])) == vals['input_K']
    study = chains['study/driving_dmf']
    assert cal._get(study, path(study)) == vals['study_input_K']


def test_a_fit_of_one_parameter_holds_the_others_and_gives_every_std():
    start = cal.defaults(cal.load_raws(CONFIG))
    res = cal.fit(CONFIG, max_evals=2, progress=lambda m: None, names=('car_bifilar_l',),
                  jac_names=('car_bifilar_l', 'bifilar_Ca'))
    for name in cal.NAMES:
        if name != 'car_bifilar_l':
            assert res['values'][name] == start[name], name
    assert set(res['std']) == {'car_bifilar_l', 'bifilar_Ca'}
    assert all(v > 0 and math.isfinite(v) for v in res['std'].values())
    lo, hi = cal.BOUNDS['car_bifilar_l']
    assert lo < res['values']['car_bifilar_l'] < hi
    assert len(res['history']) == 2 + 2                  # the budget, then the Jacobian


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp('report')
    proc = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'report', '--out',
                           str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def test_report_writes_markdown_figures_and_attenuation_csv(report):
    out, proc = report
    text = (out / 'report.md').read_text()
    assert 'Vehicle tests: the **calibrated** chains' in text
    assert 'held out' in text and 'RMS error at the fit points' in text
    assert '### Ablation' in text and 'hysteresis removed' in text
    assert '| parameter | default | identified | x default | bounds | std |' in text
    assert 'docs/model.md' in text and 'MODEL.md' not in text.replace('docs/model.md', '')
    for name in ('tables_4_5.png', 'fig19_rl_study.png', 'fig40_41.png', 'fig26_idle_dmf.png',
                 'fig36_runup_dmf.png', 'waterfall_runup_bifilar.png', 'time_2000rpm.png',
                 'fft_800rpm.png'):
        assert (out / name).stat().st_size > 5000, name
        assert name in text or name.startswith(('time_', 'fft_'))
    with open(out / 'attenuation.csv') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['condition', 'rpm', 'damper', 'paper_pct', 'model_pct']
    keys = {(r[0], int(r[1]), r[2]) for r in rows[1:]}
    for damper in ('dmf', 'bifilar'):
        assert ('idle_overall', 750, damper) in keys and ('idle_order2', 750, damper) in keys
        for rpm in (1000, 1500, 2000, 2500, 3000, 3400):
            assert ('runup_order2', rpm, damper) in keys


def test_the_ratio_table_does_not_call_the_simples_own_ratio_fitted(report):
    """The fit table of the same report.md lists the simple's J10 / J8 at 800 / 1000 /
    2000 / 3000 rpm as "not fitted" (it enters by its J10 over the DMF chain's); the Table 4
    ratio table's heading said every ratio of those rows was what the fit fits."""
    text = (report[0] / 'report.md').read_text()
    heading = next(ln for ln in text.splitlines() if ln.startswith('### Table 4 as ratios'))
    assert "the simple's own ratio not fitted" in heading, heading
    assert '| t4_ratio | 2000 | simple | not fitted |' in text


def test_report_bifilar_beats_dmf_at_every_test_point(report):
    out, _ = report
    with open(out / 'attenuation.csv') as fh:
        rows = list(csv.DictReader(fh))
    model = {(r['condition'], r['rpm'], r['damper']): float(r['model_pct']) for r in rows}
    for (cond, rpm, damper), pct in model.items():
        if damper == 'bifilar':
            assert pct > model[cond, rpm, 'dmf'], (cond, rpm)


def test_summary_tables_10_and_11_put_the_dampers_side_by_side():
    from dmf_cpva_ros.paper.attenuation import format_summary, runup_table
    from dmf_cpva_ros.paper.report import vehicle_test
    runs = {('idle', d): vehicle_test(os.path.join(CONFIG, f'idle_{d}.yaml'), 'idle')['est']
            for d in ('dmf', 'bifilar')}
    runs['runup', 'bifilar'] = vehicle_test(os.path.join(CONFIG, 'driving_bifilar.yaml'),
                                            'runup')['est']
    text = format_summary(runs)
    assert 'Table 10 analog' in text and 'Table 11 analog' in text
    a8, a10 = runup_table(runs['runup', 'bifilar'])[2000]
    line = [ln for ln in text.splitlines() if ln.strip().startswith('2000')][0]
    assert f'{100 * (1 - a10 / a8):.1f} ( 85.6)' in line
    assert line.split()[1] == '-'                       # no DMF run-up given


def test_a_run_up_stopped_early_is_reported_as_a_run_up_not_a_steady_speed():
    """An order_tracker ended at ~1700 rpm of a run-up (its estimates span 700 rpm) prints
    the run-up table with the speeds not reached marked, not a 'steady speed' mean."""
    from dmf_cpva_ros.paper.attenuation import detect_condition, format_report
    from dmf_cpva_ros.paper.report import vehicle_test
    est = vehicle_test(os.path.join(CONFIG, 'driving_bifilar.yaml'), 'runup')['est']
    early = {k: v[est['rpm'] <= 1700.0] for k, v in est.items()}
    assert 600 < np.ptp(early['rpm'][early['flags'] == 0]) < 800
    assert detect_condition(early) == 'runup'
    text = format_report(early, 'bifilar')
    assert 'Table 8 analog' in text and 'run-up' in text and 'steady' not in text
    assert [ln for ln in text.splitlines() if ln.strip().startswith('1500')][0].split()[1] != '-'
    assert '(not reached)' in [ln for ln in text.splitlines() if ln.strip().startswith('2000')][0]
    steady = {k: v[np.abs(est['rpm'] - 2000.0) <= 60.0] for k, v in est.items()}
    assert detect_condition(steady) == 'steady'
    assert 'steady speed' in format_report(steady, 'bifilar')


def test_a_value_at_a_bound_is_named():
    lo, hi = cal.BOUNDS['input_c']
    lines = cal.near_bounds({'input_c': 0.998 * hi, 'dmf_K1': 1.5 * cal.BOUNDS['dmf_K1'][0],
                             'car_k_h': 1.005 * cal.BOUNDS['car_k_h'][0]})
    assert len(lines) == 2
    assert lines[0].startswith('input_c = ') and 'upper bound 20' in lines[0]
    assert lines[1].startswith('car_k_h = ') and 'lower bound 1' in lines[1]


def test_a_run_with_every_estimate_flagged_is_judged_by_its_speeds():
    """A one-shaft recording at 1500 rpm (J10 flagged 'no signal' everywhere) is a steady
    run, not idle; nothing but NaN speeds says nothing, so not idle either."""
    from dmf_cpva_ros.paper.attenuation import detect_condition
    n = 50
    est = {'t': np.arange(n) * 0.02, 'rpm': np.full(n, 1500.0), 'flags': np.full(n, 8)}
    assert detect_condition(est) == 'steady'
    est['rpm'] = np.full(n, 750.0)
    assert detect_condition(est) == 'idle'
    est['rpm'] = np.full(n, np.nan)
    assert detect_condition(est) == 'steady'


@pytest.mark.parametrize('bag', ['runup_dmf', 'idle_dmf'])
def test_a_one_shaft_recording_gives_its_j8_column(bag):
    """A recording of the primary shaft alone (``import`` without --gearbox: J10 NaN and
    flagged 'no signal'): every estimate is flagged, and ``replay`` printed a table of dashes
    with every speed '(not reached)' although the run covered them and J8 was tracked.  Now
    the J8 column is there, J10 and the attenuation '-', and the run line says why."""
    from dmf_cpva_ros import topics as tp
    from dmf_cpva_ros.bag.reader import read_rows
    from dmf_cpva_ros.paper.attenuation import estimates_from_rows, format_report
    from dmf_cpva_ros.tracking import DualTracker
    _, batches, _ = read_rows(os.path.join(os.path.dirname(CONFIG), 'bags', bag), tp.SPEEDS)
    t, omega, flags = tp.unpack_speeds(np.concatenate(batches, axis=1), tp.SPEEDS)
    both = estimates_from_rows(DualTracker().push_array(t, omega, flags))
    alone = estimates_from_rows(DualTracker().push_array(
        t, (omega[0], np.full_like(omega[0], np.nan)), (flags[0], np.full_like(flags[0], 2))))
    assert np.all(alone['flags'] == 2) and np.isnan(alone['o2_J10']).all()
    full, text = format_report(both, 'dmf'), format_report(alone, 'dmf')
    assert 'not reached' not in text and 'no gearbox (J10) signal: J8 only' in text
    rows = [ln.split() for ln in text.splitlines()[2:] if ln.strip()]
    ref = [ln.split() for ln in full.splitlines()[2:] if ln.strip()]
    assert len(rows) == len(ref) and len(rows) >= 3
    for got, exp in zip(rows, ref):
        if got[0] in ('rpm', 'mean', 'J8'):
            continue
        k = 2 if got[0] == '2nd' else 1           # '2nd order' is two words
        assert got[:k + 1] == exp[:k + 1] and got[k + 1:k + 3] == ['-', '-'], (got, exp)

"""The end-to-end report and the calibration machinery (issue 5)."""
import csv
import os
import subprocess
import sys

import pytest

from dmf_cpva_ros import calibration as cal
from dmf_cpva_ros.config import load_config

from conftest import CONFIG


def test_fit_targets_exclude_the_held_out_speeds():
    keys = cal.paper_targets()
    assert {k[0] for k in keys} == {'idle_overall', 'idle_order2', 'runup_1000', 'runup_2000',
                                    'runup_3000'}
    assert not set(cal.FIT_RPM) & set(cal.HELD_OUT_RPM)


def test_apply_sets_every_parameter_where_the_chain_has_it():
    raws = cal.load_raws(CONFIG)
    vals = {name: (lo * hi) ** 0.5 for name, _, _, lo, hi in cal.PARAMS}
    changed = cal.apply(raws, vals)
    got = cal.defaults(changed)
    for name in cal.NAMES:
        assert got[name] == pytest.approx(vals[name])
    assert 'absorbers' not in changed['idle_dmf'] or not changed['idle_dmf']['absorbers']
    assert cal.defaults(raws) != got                       # the originals are untouched


def test_shipped_calibration_loads_and_records_its_values():
    path = os.path.join(CONFIG, 'calibrated', 'driving_bifilar.yaml')
    cfg = load_config(path)
    vals = cal.read_values(path)
    assert set(vals) == set(cal.NAMES)
    dmf = next(c for c in cfg.couplings if c.kind == 'dmf')
    assert dmf.params['K1'] == pytest.approx(vals['dmf_K1'], rel=1e-4)
    assert cfg.absorbers[0].Ca == pytest.approx(vals['cpva_Ca'], rel=1e-4)


def test_a_short_fit_runs_and_lowers_the_misfit(tmp_path):
    values, history, targets, raws = cal.fit(CONFIG, max_evals=12, progress=lambda m: None)
    assert len(history) >= 8
    assert min(h[1] for h in history) <= history[0][1]
    paths = cal.write_calibrated(raws, values, str(tmp_path), note='test')
    assert len(paths) == 4 and all(os.path.isfile(p) for p in paths)
    load_config(paths[0])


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


def test_report_bifilar_beats_dmf_at_every_test_point(report):
    out, _ = report
    with open(out / 'attenuation.csv') as fh:
        rows = list(csv.DictReader(fh))
    model = {(r['condition'], r['rpm'], r['damper']): float(r['model_pct']) for r in rows}
    for (cond, rpm, damper), pct in model.items():
        if damper == 'bifilar':
            assert pct > model[cond, rpm, 'dmf'], (cond, rpm)


def test_summary_tables_10_and_11_put_the_dampers_side_by_side():
    from dmf_cpva_ros.paper_report import vehicle_test
    from dmf_cpva_ros.report import format_summary, runup_table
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

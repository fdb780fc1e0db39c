"""report.md's identification table: every calibrated parameter with its default, identified
value, bounds, std and a word on plausibility, read from calibration.csv (never hard-coded)."""
import os

from dmf_cpva_ros.paper import calibration as cal
from dmf_cpva_ros.paper import report as pr

from conftest import CONFIG


def test_each_parameter_has_default_bounds_std_and_plausibility():
    cdir = os.path.join(CONFIG, 'calibrated')
    params = cal.read_calibration_csv(os.path.join(cdir, 'calibration.csv'))
    ident = pr.read_identification(cdir)
    ident['defaults'] = defaults = pr.documented_defaults(CONFIG)
    rows = {ln.split('|')[1].strip(): [c.strip() for c in ln.split('|')[1:-1]]
            for ln in pr.identification_markdown(ident) if ln.startswith('| ')}
    for name, p in params.items():
        row = rows[name]
        assert float(row[1]) == float(f'{defaults[name]:.4g}')
        assert float(row[2]) == float(f'{p["value"]:.4g}')
        assert row[4] == f'{p["lower"]:g} - {p["upper"]:g}'
        assert float(row[5]) == float(f'{p["std"]:.3g}')
        assert ('poorly identified' in row[7]) == (p['std'] > abs(p['value'])), row
        assert 'range' in row[7] or 'bounds' in row[7]


def test_plausibility_names_the_production_range_of_the_arc_spring_rate():
    # 573 N*m/rad = 10 N*m/deg: inside 2-50 N*m/deg; 6000 N*m/rad = 105 N*m/deg: outside
    assert 'inside the production range' in pr.plausibility('dmf_K1', 573.0, 10.0, 100, 3000)
    assert 'outside' in pr.plausibility('dmf_K1', 6000.0, 10.0, 100, 10000)
    assert 'poorly identified' in pr.plausibility('dmf_c', 1.0, 2.0, 0.02, 20)
    assert 'identified to +-50 %' in pr.plausibility('dmf_c', 1.0, 0.5, 0.02, 20)


def _tables(ident):
    """report.md's fit-point and ablation tables as {(point, rpm, damper): cell}."""
    fit, abl, where = {}, {}, None
    for ln in pr.identification_markdown(ident):
        if ln.lstrip().startswith('### '):
            where = 'fit' if 'Fit and held-out' in ln else 'ablation'
        elif ln.startswith('| ') and not ln.startswith('| point') and '**' not in ln:
            c = [x.strip() for x in ln.split('|')[1:-1]]
            if where == 'fit':
                fit[c[0], c[1], c[2]] = c
            elif where == 'ablation':
                abl[tuple(c[0].split(' '))] = c
    return fit, abl


def test_the_ablations_full_model_column_says_what_the_fit_table_says():
    """One held-out point, one steady run: the ablation's "full model" and the fit table
    give the same error.  ablation.csv's error has two decimals (-3.45 of -3.446 points,
    -21.15 of -21.154 %); rounded once more it read -3.5 and -21.1 beside the fit table's
    -3.4 and -21.2 of the same report."""
    ident = pr.read_identification(os.path.join(CONFIG, 'calibrated'))
    fit, abl = _tables(ident)
    assert abl
    for key, cells in abl.items():
        assert fit[key][6].split()[0] == cells[1], (key, fit[key], cells)
    # the two cases that disagreed, written as calibrate writes them
    points = [{'point': 'runup_order2', 'rpm': '2500', 'damper': 'dmf', 'role': 'held out',
               'paper': '71', 'model': '67.554', 'error_tolerances': '-0.689'},
              {'point': 't4_ratio', 'rpm': '1500', 'damper': 'bifilar', 'role': 'held out',
               'paper': '0.075117', 'model': '0.059227', 'error_tolerances': '-1.065'}]
    ablation = [{'ablation': 'full model', 'point': p['point'], 'rpm': p['rpm'],
                 'damper': p['damper'], 'paper': p['paper'], 'model': p['model'],
                 'error': e} for p, e in zip(points, ('-3.45', '-21.15'))]
    fit, abl = _tables({'params': ident['params'], 'points': points, 'ablation': ablation})
    assert fit['runup_order2', '2500', 'dmf'][6] == '-3.4 pts'
    assert abl['runup_order2', '2500', 'dmf'][1] == '-3.4'
    assert fit['t4_ratio', '1500', 'bifilar'][6] == '-21.2 %'
    assert abl['t4_ratio', '1500', 'bifilar'][1] == '-21.2'


def test_the_fit_tables_paper_column_is_the_papers_number():
    """Table 4 at 2000 rpm, DMF: 115 / 1030 = 0.11165; fit_points.csv keeps five digits
    (0.11165), which rounded again read 0.1116 where calibrate's own table says 0.1117."""
    ident = pr.read_identification(os.path.join(CONFIG, 'calibrated'))
    fit, _ = _tables(ident)
    assert fit['t4_ratio', '2000', 'dmf'][4] == f'{115 / 1030:.4g}' == '0.1117'
    for (point, rpm, damper), cells in fit.items():
        assert cells[4] == f'{cal.paper_value((point, int(rpm), damper)):.4g}', cells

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

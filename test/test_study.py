"""The paper's simulation trends (docs/model.md section 8) with the identified study chains
(config/calibrated/study; the defaults where there is none)."""
import csv
import math

import numpy as np
import pytest

from dmf_cpva_ros.paper.study import DAMPERS, PAPER_TABLE4, SPEEDS, run_study

DRIVING = [r for r in SPEEDS if r >= 1000]


@pytest.fixture(scope='module')
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp('study')
    overall, second, rl = run_study(str(out), progress=lambda m: None, plots=False)
    return out, overall, second, rl


def test_csv_files(study):
    out, overall, _, rl = study
    with open(out / 'table4.csv') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['rpm', 'J8', 'J10_dmf', 'J10_simple', 'J10_bifilar', 'J8_simple',
                       'J8_bifilar']
    assert [int(r[0]) for r in rows[1:]] == [800, 1000, 1500, 2000, 2500, 3000]
    assert float(rows[1][4]) == pytest.approx(overall[800, 'bifilar'][1], rel=1e-3)
    assert float(rows[1][1]) == pytest.approx(overall[800, 'dmf'][0], rel=1e-3)
    assert float(rows[1][6]) == pytest.approx(overall[800, 'bifilar'][0], rel=1e-3)
    with open(out / 'rl_study.csv') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['r_plus_l_m', 'j10_order2_rad_s2']
    assert float(rows[1][0]) == pytest.approx(0.132) and float(rows[-1][0]) == pytest.approx(0.154)


@pytest.mark.parametrize('table', ['overall', 'second'])
def test_bifilar_below_simple_below_dmf(study, table):
    tab = study[1] if table == 'overall' else study[2]
    for rpm in DRIVING:
        j10 = [tab[rpm, d][1] for d in DAMPERS]
        assert j10[2] < j10[1] < j10[0], f'{rpm} rpm: {j10}'


def test_simple_better_than_the_dmf_below_1500_rpm_and_about_the_same_above(study):
    """The paper (section 5, Table 4): DMF + simple CPVA is better than the DMF below
    1500 rpm (J10 simple / DMF 0.62 at 1000, 0.66 at 1500 rpm) and basically the same above
    (0.89 at 2500 and 3000 rpm): the single-pin pendulum is held by its pin friction at high
    speed (docs/model.md sections 2 and 9)."""
    tab = study[1]
    rel = {rpm: tab[rpm, 'simple'][1] / tab[rpm, 'dmf'][1] for rpm in DRIVING}
    assert rel[1000] < 0.75 and rel[1500] < 0.75, rel
    assert rel[2500] > 0.8 and rel[3000] > 0.8, rel
    assert rel[2500] > rel[1500] + 0.1, rel


def test_j8_hardly_affected_by_the_damper(study):
    for rpm in SPEEDS:
        j8 = np.array([study[1][rpm, d][0] for d in DAMPERS])
        assert np.ptp(j8) < 0.10 * j8.mean(), f'{rpm} rpm: {j8}'


def test_j8_stays_level_at_high_speed(study):
    """Table 4: J8 is 1030 rad/s^2 at 2000, 2500 and 3000 rpm; the excitation keeps the
    primary's overall level within 20 % over that range."""
    j8 = np.array([study[1][rpm, 'dmf'][0] for rpm in (2000, 2500, 3000)])
    assert np.ptp(j8) < 0.20 * j8.mean(), j8


def _flattening(j1000, j2000, j3000):
    """The fall of J10 with speed per unit of log-speed below and above 2000 rpm (slopes of
    log J10 over log rpm, 1000 -> 2000 and 2000 -> 3000), so that the two spans (x 2 and
    x 1.5) compare."""
    return (math.log(j1000 / j2000) / math.log(2.0), math.log(j2000 / j3000) / math.log(1.5))


def test_the_flattening_measure_holds_for_the_papers_table_4():
    """The measure below says "flat" of the paper's own DMF (Table 4, overall J10 800 / 115 /
    96 rad/s^2: slopes 2.8 below and 0.45 above 2000 rpm)."""
    below, above = _flattening(*(PAPER_TABLE4[r][1] for r in (1000, 2000, 3000)))
    assert above < 0.5 * below


@pytest.mark.xfail(strict=True, reason='identified study chain: the DMF J10 2nd order keeps '
                   'falling, slope 0.95 below 2000 rpm and 1.79 above (docs/model.md '
                   'section 9)')
def test_dmf_alone_flattens_above_2000_rpm(study):
    """The paper (sections 4.3, 6.3, and its conclusion 3): with the DMF alone, J10's 2nd
    order falls fast up to 2000 rpm and is "basically stable" above.  Flat: a fall per unit
    of log-speed above 2000 rpm under half the one below.  (This test once compared the
    fall over 1000 -> 2000 rpm, a doubling, with the one over 2000 -> 3000, x 1.5, and
    passed a DMF whose fall grew steeper with speed.)"""
    second = study[2]
    below, above = _flattening(*(second[r, 'dmf'][1] for r in (1000, 2000, 3000)))
    assert above < 0.5 * below, (below, above)


@pytest.mark.parametrize('rpm', [1000, 1500, 2000, 2500, 3000])
def test_bifilar_attenuates_the_second_order_by_more_than_90_percent(study, rpm):
    j8, j10 = study[2][rpm, 'bifilar']
    assert 1 - j10 / j8 > 0.90


def test_j10_falls_monotonically_with_r_plus_l(study):
    amps = [a for _, a in study[3]]
    assert all(b < a for a, b in zip(amps, amps[1:]))


# -- the two kinds of chain: the paper's simulated chain (study) and the test car (tests) -------
def test_the_tested_dmf_stays_off_the_study_chains():
    """The tested DMF's friction (car_k_h, car_mu_arc; docs/model.md section 9) reaches every
    vehicle-test chain and no study chain, whose DMF keeps the paper's ref. [24] form (its own
    k_h, no speed-dependent friction); only the driving test chains carry the car's
    driveline.  So Table 4 cannot be fitted through the car's values, nor the tests through
    the study's."""
    from dmf_cpva_ros.paper import calibration as cal

    from conftest import CONFIG
    raws = cal.load_raws(CONFIG)
    vals = dict(cal.defaults(raws), dmf_k_h=40.0, car_k_h=900.0, car_mu_arc=0.3)
    chains = cal.apply(raws, vals)

    def dmf(raw):
        return next(c for c in raw['couplings'] if c.get('type') == 'dmf')
    assert set(chains) == set(cal.TEST_CHAINS) | {f'study/{n}' for n in cal.STUDY_CHAINS}
    for name, raw in chains.items():
        study = name.startswith('study/')
        assert dmf(raw)['k_h'] == (40.0 if study else 900.0), name
        assert dmf(raw)['mu_arc'] == (0.0 if study else 0.3), name
        names = [i['name'] for i in raw['inertias']]
        assert ('gearbox' in names) == name.startswith('driving_'), name
    # the originals are untouched
    assert dmf(raws['driving_dmf'])['k_h'] != 900.0


def test_shipped_chains_keep_the_paper_structure_for_the_study_and_the_car_for_the_tests():
    import os

    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.paper import calibration as cal

    from conftest import CONFIG
    cdir = os.path.join(CONFIG, 'calibrated')
    params = cal.read_calibration_csv(os.path.join(cdir, 'calibration.csv'))
    for d in ('dmf', 'bifilar'):
        study = load_config(os.path.join(cdir, 'study', f'driving_{d}.yaml'))
        car = load_config(os.path.join(cdir, f'driving_{d}.yaml'))
        assert [i.name for i in study.inertias][-2:] == ['input_shaft', 'vehicle']
        assert [i.name for i in car.inertias][-4:] == ['input_shaft', 'gearbox', 'wheels',
                                                       'vehicle']
        sdmf, cdmf = (next(c.params for c in cfg.couplings if c.kind == 'dmf')
                      for cfg in (study, car))
        assert sdmf['k_h'] == pytest.approx(params['dmf_k_h']['value'], rel=1e-4)
        assert sdmf['mu_arc'] == 0.0
        assert cdmf['k_h'] == pytest.approx(params['car_k_h']['value'], rel=1e-4)
        assert cdmf['mu_arc'] == pytest.approx(params['car_mu_arc']['value'], rel=1e-4)
        for key in ('K1', 'K_centrifugal', 'c'):                     # the shared springs
            assert sdmf[key] == pytest.approx(cdmf[key], rel=1e-9), key
        assert study.engine.excitation_gain == pytest.approx(params['sim_gain']['value'],
                                                             rel=1e-4)
        assert car.engine.excitation_gain == 1.0

"""Engine excitation against exact properties."""
import math

import numpy as np
import pytest

from dmf_cpva_ros.config import load_config
from dmf_cpva_ros.model.engine import Excitation

from conftest import config_path


def engine_torque_orders(cfg, imep, omega, n=4096):
    ex = Excitation(cfg.engine)
    cycle = cfg.engine.cycle_angle
    theta = np.arange(n) * cycle / n
    one = ex.torque(theta, imep, omega)
    total = sum(ex.torque(theta - ph, imep, omega) for ph in cfg.engine.firing_phases())
    to_order = cycle / (2 * math.pi)       # FFT bin k over one cycle = order k / to_order
    return (np.fft.rfft(one) / n, np.fft.rfft(total) / n, to_order, ex)


def assert_only_multiples_survive(one, total, to_order, main, n_cyl):
    """Orders that are multiples of ``main`` are n_cyl times one cylinder's; all others
    cancel (to 1e-9 of the largest)."""
    scale = np.abs(total[1:]).max()
    for k in range(1, int(12 * to_order) + 1):
        order = k / to_order
        if abs(order / main - round(order / main)) < 1e-9:
            assert abs(total[k]) == pytest.approx(n_cyl * abs(one[k]), rel=1e-6)
        else:
            assert abs(total[k]) < 1e-9 * scale, f'order {order} survives'


@pytest.mark.parametrize('imep,rpm', [(2e5, 800), (8e5, 2500)])
def test_four_cylinder_keeps_only_orders_2_4_6_8(imep, rpm):
    """I4, firing 1-3-4-2 at 180 deg: only orders 2, 4, 6, 8 ... survive, each four times
    one cylinder's harmonic of that order."""
    cfg = load_config(config_path('driving_dmf.yaml'))
    one, total, to_order, _ = engine_torque_orders(cfg, imep, rpm * math.pi / 30)
    assert_only_multiples_survive(one, total, to_order, 2.0, 4)


def test_three_cylinder_main_order_is_one_and_a_half():
    cfg = load_config(config_path('driving_dmf.yaml'), {
        'engine': {'cylinders': ['cyl1', 'cyl2', 'cyl3'], 'firing_order': [1, 3, 2]}})
    assert cfg.engine.main_order == pytest.approx(1.5)
    one, total, to_order, _ = engine_torque_orders(cfg, 6e5, 200.0)
    assert_only_multiples_survive(one, total, to_order, 1.5, 3)


@pytest.mark.parametrize('imep', [1e5, 5e5, 1.2e6])
def test_mean_torque_is_imep_times_displacement_over_4pi(imep):
    """Four-stroke: mean indicated torque = IMEP Vd / (4 pi), Vd the total displacement;
    the inertia torque has no mean."""
    cfg = load_config(config_path('driving_dmf.yaml'))
    one, total, _, ex = engine_torque_orders(cfg, imep, 300.0)
    vd = cfg.engine.displacement
    assert vd == pytest.approx(4 * math.pi / 4 * 0.075 ** 2 * 0.0848)
    assert total[0].real == pytest.approx(imep * vd / (4 * math.pi), rel=1e-3)


def test_inertia_torque_series_matches_model_md():
    """-m s' s'' w^2 ~ m r^2 w^2 [(lam/4) sin t - 1/2 sin 2t - (3 lam/4) sin 3t] to O(lam^2)."""
    cfg = load_config(config_path('driving_dmf.yaml'), {'engine': {'conrod': 4.0}})
    ex = Excitation(cfg.engine)
    theta = np.linspace(0, 2 * math.pi, 721)
    r, lam = ex.r, ex.lam
    _, ds, dds = ex.kinematics(theta)
    approx = r ** 2 * (lam / 4 * np.sin(theta) - 0.5 * np.sin(2 * theta)
                       - 3 * lam / 4 * np.sin(3 * theta))
    np.testing.assert_allclose(-ds * dds, approx, atol=2 * lam ** 2 * r ** 2)


def test_table_cycle_reproduces_parametric_cycle(tmp_path):
    """A pressure table sampled from the parametric cycle gives the same torque."""
    cfg = load_config(config_path('driving_dmf.yaml'))
    ex = Excitation(cfg.engine)
    deg = np.linspace(0, 720, 2881)[:-1]
    th = np.radians(deg)
    th = np.where(th >= 2 * math.pi, th - 4 * math.pi, th)
    p_grid = np.interp(th, np.sort(ex.theta), (ex.p_mot + 9e5 * ex.dp_unit)[np.argsort(ex.theta)])
    path = tmp_path / 'p.csv'
    np.savetxt(path, np.column_stack([deg, p_grid]), delimiter=',', header='crank_deg,p_Pa',
               comments='')
    cfg_t = load_config(config_path('driving_dmf.yaml'),
                        {'engine': {'cycle': {'model': 'table', 'table': str(path)}}})
    ex_t = Excitation(cfg_t.engine)
    t_par = ex.torque(th, 9e5, 0.0)
    t_tab = ex_t.torque(th, 9e5, 0.0)
    assert np.max(np.abs(t_tab - t_par)) < 0.02 * np.max(np.abs(t_par))


@pytest.mark.parametrize('gain', [0.5, 2.0])
def test_excitation_gain_scales_the_oscillating_torque_and_keeps_the_mean(gain):
    """engine.excitation_gain G (docs/model.md section 5): the cylinder torque the integrator
    applies is T_mean + G (T - T_mean), gas and inertia alike; evaluated from the kernel's
    interpolation tables at a crank angle grid against the numpy reference torque."""
    from dmf_cpva_ros.model.chain import Model
    base = load_config(config_path('driving_dmf.yaml'))
    scaled = load_config(config_path('driving_dmf.yaml'), {'engine': {'excitation_gain': gain}})
    assert scaled.engine.excitation_gain == gain
    ex = Excitation(base.engine)
    imep, omega = 6.0e5, 250.0
    theta = np.linspace(0.0, base.engine.cycle_angle, 1024, endpoint=False)
    reference = ex.torque(theta, imep, omega)
    mean = imep * ex.torque_per_imep / base.engine.n_cyl
    assert np.mean(reference) == pytest.approx(mean, rel=1e-6)
    m = Model(scaled)
    tab, e_par = m._arrays[13].T, m._arrays[14]       # the kernel's table is point-major
    grid = np.arange(tab.shape[1]) * base.engine.cycle_angle / (tab.shape[1] - 1)
    applied = (np.interp(theta, grid, tab[0]) + imep * np.interp(theta, grid, tab[1])
               - e_par[1] * omega ** 2 * np.interp(theta, grid, tab[2]))
    np.testing.assert_allclose(applied, mean + gain * (reference - mean),
                               atol=2e-4 * np.ptp(reference))


@pytest.mark.parametrize('name', ['driving_dmf.yaml', 'idle_bifilar.yaml'])
def test_tables_are_the_series_at_the_grid_points(name):
    """Excitation.tables (an inverse real DFT of the coefficients) against the cosine and
    sine sums of the series at every grid point, the last column repeating the first."""
    ex = Excitation(load_config(config_path(name)).engine)
    tab = ex.tables()
    n = tab.shape[1] - 1
    theta = np.arange(n + 1) * ex.cycle_angle / n
    arg = np.multiply.outer(theta, np.arange(ex.n_harm + 1) * ex.base)
    for j in range(3):
        direct = np.cos(arg) @ ex.coef[j, :, 0] + np.sin(arg) @ ex.coef[j, :, 1]
        assert np.max(np.abs(tab[j] - direct)) < 1e-12 * np.abs(direct).max()
    assert np.array_equal(tab[:, 0], tab[:, -1])
    with pytest.raises(ValueError, match='harmonics'):
        ex.tables(2 * ex.n_harm)

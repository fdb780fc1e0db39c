"""The improved Bouc-Wen law of the DMF against its exact limits and an independent scipy
integration (docs/model.md section 3)."""
import math

import numpy as np
import pytest

from dmf_cpva_ros.config import load_config
from dmf_cpva_ros.model.chain import Model, profile_table
from dmf_cpva_ros.model.kernel import bouc_wen_rate

from conftest import config_path


def integrate_path(x, rate, A, b, g, n, z0=0.0, substeps=20):
    """z along a prescribed path x(t) sampled at rate [1/s] (RK4 on the kernel's law)."""
    z = np.empty_like(x)
    z[0] = z0
    dt = 1.0 / rate / substeps
    for k in range(len(x) - 1):
        xd = (x[k + 1] - x[k]) * rate
        zz = z[k]
        for _ in range(substeps):
            k1 = bouc_wen_rate(xd, zz, A, b, g, n)
            k2 = bouc_wen_rate(xd, zz + 0.5 * dt * k1, A, b, g, n)
            k3 = bouc_wen_rate(xd, zz + 0.5 * dt * k2, A, b, g, n)
            k4 = bouc_wen_rate(xd, zz + dt * k3, A, b, g, n)
            zz += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        z[k + 1] = zz
    return z


@pytest.mark.parametrize('b,g', [(25.0, 25.0), (40.0, 10.0)])
def test_virgin_loading_closed_form(b, g):
    """n = 1, monotonic loading from z = 0: z = z_u (1 - exp(-(b + g) x)), z_u = A / (b + g)."""
    A = 1.0
    x = np.linspace(0.0, 0.2, 401)
    z = integrate_path(x, 100.0, A, b, g, 1.0)
    zu = A / (b + g)
    np.testing.assert_allclose(z, zu * (1 - np.exp(-(b + g) * x)), atol=1e-8)


@pytest.mark.parametrize('n', [1.0, 2.0, 3.0])
def test_saturation_bound(n):
    """|z| never exceeds (A / (b + g))^(1/n) under any cycling."""
    A, b, g = 1.0, 25.0, 25.0
    t = np.linspace(0, 4, 4001)
    x = 0.3 * np.sin(2 * math.pi * t) + 0.1 * np.sin(7 * math.pi * t)
    z = integrate_path(x, 1000.0, A, b, g, n)
    bound = (A / (b + g)) ** (1.0 / n)
    assert np.max(np.abs(z)) <= bound * (1 + 1e-9)
    assert np.max(np.abs(z)) > 0.95 * bound


def test_reversal_slope():
    """Unloading from saturation (n = 1): dz/dx = A + (b - g) z_u = 2 b A / (b + g)."""
    A, b, g = 1.0, 30.0, 10.0
    zu = A / (b + g)
    slope = bouc_wen_rate(-1.0, zu, A, b, g, 1.0) / -1.0
    assert slope == pytest.approx(2 * b * A / (b + g))
    x = np.linspace(0.0, -1e-4, 11)
    z = integrate_path(x, 1000.0, A, b, g, 1.0, z0=zu)
    assert (z[-1] - zu) / x[-1] == pytest.approx(2 * b * A / (b + g), rel=1e-3)


def bouc_wen_scipy(x_of_t, xd_of_t, t_end, t_eval, A, b, g, n):
    """z(t) of the Bouc-Wen ODE, written out here (not the kernel's function) and integrated
    by scipy's adaptive DOP853 along an analytic path x(t)."""
    from scipy.integrate import solve_ivp

    def f(t, z):
        xd = xd_of_t(t)
        az = abs(z[0])
        return [A * xd - b * abs(xd) * az ** (n - 1) * z[0] - g * xd * az ** n]

    sol = solve_ivp(f, (0.0, t_end), [0.0], method='DOP853', t_eval=t_eval, rtol=1e-9,
                    atol=1e-12, max_step=t_end / 1000)
    assert sol.success
    return sol.y[0]


@pytest.mark.parametrize('n', [1.0, 2.0])
def test_kernel_law_matches_an_independent_scipy_integration_at_any_rate(n):
    """The hysteresis depends on the path of x, not on its speed: the same path run 1000 times
    faster gives the same z(x), and both agree with the kernel's law integrated on the path."""
    A, b, g = 1.0, 30.0, 10.0
    s = np.linspace(0, 1, 1001)

    def path(u):
        return 0.1 * np.sin(2 * math.pi * u) * (1 + u)

    def dpath(u):
        return 0.1 * (2 * math.pi * np.cos(2 * math.pi * u) * (1 + u) + np.sin(2 * math.pi * u))

    runs = []
    for rate in (1.0, 1000.0):                  # path parameter u = rate * t
        runs.append(bouc_wen_scipy(lambda t, r=rate: path(r * t),
                                   lambda t, r=rate: r * dpath(r * t),
                                   1.0 / rate, s / rate, A, b, g, n))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-8)
    z_kernel = integrate_path(path(s), 1000.0, A, b, g, n, substeps=10)
    np.testing.assert_allclose(z_kernel, runs[0], atol=1e-3 * (A / (b + g)) ** (1 / n))
    # the loop is real: z reverses with x and fills most of its saturation band
    assert np.ptp(runs[0]) > 1.5 * (A / (b + g)) ** (1 / n)


def test_friction_torque_grows_with_the_square_of_the_speed():
    """T_f(Omega) = k_h z_u + mu_arc m_arc r_arc^2 Omega^2 (docs/model.md section 3)."""
    from dmf_cpva_ros.model.chain import friction_torque, hysteresis_speed_coefficient
    p = dict(A=1.0, b=25.0, g=25.0, n=1.0, k_h=100.0, mu_arc=0.12, m_arc=0.6, r_arc=0.1)
    zu = 1.0 / 50.0
    assert hysteresis_speed_coefficient(p) == pytest.approx(0.12 * 0.6 * 0.01 / zu)
    for w in (0.0, 100.0, 300.0):
        assert friction_torque(p, w) == pytest.approx(100.0 * zu + 0.12 * 0.6 * 0.01 * w ** 2)


@pytest.mark.parametrize('method,rtol', [('rk4', 1e-9), ('verlet', 2e-3)])
def test_dmf_hysteresis_in_the_chain_stays_bounded(method, rtol):
    """Bounded z in the idle chain, and the recorded DMF torque equals spring + hysteresis +
    viscous of the recorded state (exactly for RK4; Verlet records the torque it applied at its
    predicted velocity, O(dt^2) away)."""
    cfg = load_config(config_path('idle_dmf.yaml'))
    from dmf_cpva_ros.model.chain import hysteresis_speed_coefficient
    assert cfg.couplings[7].params['mu_arc'] > 0          # the speed-dependent part is active
    model = Model(cfg)
    times, speeds, amp, hz, _ = profile_table(cfg, 'steady', 800.0)
    model.set_profile(times, speeds, amp, hz)
    model.reset(speeds[0])
    res = model.run(2.0, method=method)
    p = cfg.couplings[7].params
    assert cfg.couplings[7].kind == 'dmf'
    assert np.max(np.abs(res.z)) <= (p['A'] / (p['b'] + p['g'])) ** (1 / p['n']) * (1 + 1e-6)
    # the transmitted torque is spring + hysteresis + viscous, reconstructed independently
    i, j = cfg.couplings[7].i, cfg.couplings[7].j
    x = res.q[:, i] - res.q[:, j]
    xd = res.w[:, i] - res.w[:, j]
    kh = p['k_h'] + hysteresis_speed_coefficient(p) * res.w[:, i] ** 2
    spring = (p['K1'] + p['K_centrifugal'] * res.w[:, i] ** 2) * x
    assert p['K2'] == 0.0 and p['K_stop'] == 0.0                # single stage, no stops
    recon = spring + kh * res.z[:, 0] + p['c'] * xd
    scale = np.max(np.abs(recon))
    assert np.max(np.abs(res.t_dmf[:, 0] - recon)) <= rtol * scale

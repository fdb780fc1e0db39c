"""The improved Bouc-Wen law of the DMF against its exact limits (MODEL.md section 3)."""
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


def test_rate_independence():
    """The hysteresis depends on the path of x, not on its speed."""
    A, b, g = 1.0, 25.0, 25.0
    s = np.linspace(0, 1, 2001)
    x = 0.1 * np.sin(2 * math.pi * s) * (1 + s)
    z_slow = integrate_path(x, 100.0, A, b, g, 1.0)
    z_fast = integrate_path(x, 100000.0, A, b, g, 1.0)
    np.testing.assert_allclose(z_slow, z_fast, atol=1e-12)


@pytest.mark.parametrize('method,rtol', [('rk4', 1e-9), ('verlet', 2e-3)])
def test_dmf_hysteresis_in_the_chain_stays_bounded(method, rtol):
    """Bounded z in the idle chain, and the recorded DMF torque equals spring + hysteresis +
    viscous of the recorded state (exactly for RK4; Verlet records the torque it applied at its
    predicted velocity, O(dt^2) away)."""
    cfg = load_config(config_path('idle_dmf.yaml'))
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
    recon = p['K1'] * x + p['k_h'] * res.z[:, 0] + p['c'] * xd
    scale = np.max(np.abs(recon))
    assert np.max(np.abs(res.t_dmf[:, 0] - recon)) <= rtol * scale

"""The optional terms of the tested parts (docs/model.md sections 2-3): the arc springs'
friction that grows with the spring torque (capstan), and the bifilar's swing damping that
grows with the speed.  Each checked against its closed form at a known state of the compiled
right-hand side, and off (the documented chains) when its key is absent or 0."""
import copy
import math

import numpy as np
import pytest

from dmf_cpva_ros.config import build_config, read_raw
from dmf_cpva_ros.model import kernel
from dmf_cpva_ros.model.chain import (
    Model,
    friction_torque,
    hysteresis_torque_coefficient,
    torque_friction_ratio,
)

from conftest import config_path


def chain(name, dmf=None, absorber=None):
    raw = copy.deepcopy(read_raw(config_path(name)))
    k = next(i for i, c in enumerate(raw['couplings']) if c.get('type') == 'dmf')
    raw['couplings'][k].update(dmf or {})
    for a in raw.get('absorbers') or []:
        a.update(absorber or {})
    return Model(build_config(raw, name))


def state(model, x, xd, z, omega):
    """A state: every inertia at ``omega``, the DMF twisted by x at rate xd, hysteresis z."""
    y = np.zeros(model.n_state)
    n = model.n
    c = model.dmfs[0]
    y[n:2 * n] = omega
    y[c.i] = x
    y[n + c.i] = omega + xd
    y[2 * n + 2 * model.na] = z
    return y


def dmf_torque(model, y):
    """The DMF torque the kernel applies at state y (its aux output)."""
    dy = np.empty(model.n_state)
    aux = np.empty(model.n_aux)
    wk = np.empty(2 * model.n + 3 * model.na + 1)
    kernel.rhs(0.0, y, dy, aux, wk, model.params())
    return aux[kernel.N_AUX_FIXED], dy


@pytest.mark.parametrize('x', [0.3, -0.2])
def test_spring_force_friction_has_the_capstan_closed_form(x):
    """At z = +-z_u the hysteresis torque is the whole friction torque: k_h z_u +
    mu m_arc r_arc^2 Omega^2 + (1 - exp(-mu theta)) |K(Omega) x| (docs/model.md section 3)."""
    mu, theta, omega = 0.2, 2.5, 200.0
    model = chain('idle_dmf.yaml', dmf={'wrap_angle': theta, 'mu_arc': mu})
    p = model.dmfs[0].params
    assert p['K2'] == 0.0 and p['K_stop'] == 0.0
    zu = p['A'] / (p['b'] + p['g'])
    spring = (p['K1'] + p['K_centrifugal'] * omega ** 2) * x
    for z in (zu, -zu, 0.3 * zu):
        tq, _ = dmf_torque(model, state(model, x, 0.0, z, omega))
        t_f = (p['k_h'] * zu + mu * p['m_arc'] * p['r_arc'] ** 2 * omega ** 2
               + (1.0 - math.exp(-mu * theta)) * abs(spring))
        assert tq == pytest.approx(spring + t_f * z / zu, rel=1e-12)
        assert friction_torque(p, omega, spring) == pytest.approx(t_f, rel=1e-12)
    # the torque part alone, by the capstan equation F_out = F_in exp(-mu theta)
    assert torque_friction_ratio(p) * 100.0 == pytest.approx(100.0 - 100.0 * math.exp(-0.5))
    assert hysteresis_torque_coefficient(p) == pytest.approx(torque_friction_ratio(p) / zu)


def test_spring_force_friction_is_off_without_the_key():
    """No wrap_angle (or 0): the kernel column is 0 and the torque is the previous law."""
    plain = chain('idle_dmf.yaml')
    zero = chain('idle_dmf.yaml', dmf={'wrap_angle': 0.0})
    on = chain('idle_dmf.yaml', dmf={'wrap_angle': 1.0})
    assert plain.params()[8][0, 13] == 0.0 and zero.params()[8][0, 13] == 0.0
    assert on.params()[8][0, 13] > 0.0
    y = state(plain, 0.25, 3.0, 0.01, 150.0)
    assert dmf_torque(plain, y)[0] == dmf_torque(zero, y)[0]
    assert dmf_torque(on, y)[0] > dmf_torque(plain, y)[0]       # z > 0: more friction
    # a mean speed without a twist: no spring torque, no extra friction
    y0 = state(plain, 0.0, 3.0, 0.01, 150.0)
    assert dmf_torque(on, y0)[0] == pytest.approx(dmf_torque(plain, y0)[0], rel=1e-14)


def test_bifilar_speed_damping_equals_a_viscous_damping_at_that_speed():
    """Ca + Ca_speed |Omega| at the carrier's speed Omega: the swing's acceleration is that of
    a plain viscous Ca' = Ca + Ca_speed |Omega|, and differs from Ca alone."""
    omega, ca, cs = -180.0, 0.01, 4.0e-4
    speed = chain('idle_bifilar.yaml', absorber={'Ca': ca, 'Ca_speed': cs})
    plain = chain('idle_bifilar.yaml', absorber={'Ca': ca + cs * abs(omega)})
    base = chain('idle_bifilar.yaml', absorber={'Ca': ca})
    n, na = speed.n, speed.na
    y = state(speed, 0.1, 1.0, 0.005, omega)
    y[2 * n] = 0.2                      # swing phi
    y[2 * n + na] = 15.0                # swing rate phi'
    _, d_speed = dmf_torque(speed, y)
    _, d_plain = dmf_torque(plain, y)
    _, d_base = dmf_torque(base, y)
    np.testing.assert_allclose(d_speed, d_plain, rtol=1e-12, atol=1e-9)
    assert abs(d_speed[2 * n + na] - d_base[2 * n + na]) > 1.0
    # closed form of the damping's share of phi'': -Ca_speed |Omega| phi' / M22_eff
    a = speed.config.absorbers[0]
    c = a.carrier
    dphi = d_speed[2 * n + na] - d_base[2 * n + na]
    dacc = d_speed[n + c] - d_base[n + c]
    M12 = a.m * (a.l ** 2 + a.R * a.l * math.cos(0.2))
    M22 = a.m * a.l ** 2
    assert M22 * dphi + M12 * dacc == pytest.approx(-cs * abs(omega) * 15.0, rel=1e-9)


def test_runup_torque_is_the_drive_torque_of_a_real_runup():
    """calibration.as_runup: a steady run with the run-up's acceleration torque added to the
    road load transmits through the DMF the mean torque of the simulated run-up at that
    speed (the inertias behind the DMF accelerated at the ramp rate)."""
    from dmf_cpva_ros.model.chain import simulate
    from dmf_cpva_ros.paper import calibration as cal
    raw = read_raw(config_path('calibrated/driving_dmf.yaml'))
    cfg = build_config(raw, 'driving_dmf')
    assert cal.runup_torque(cfg) > 10.0                 # the car's inertia dominates
    run = simulate(cfg, 'runup')
    rpm_run = run.w[:, cfg.inertias.index(next(x for x in cfg.inertias
                                                   if x.name == 'primary'))] * 30 / math.pi
    steady_cfg = build_config(cal.as_runup(raw, cfg), 'driving_dmf')
    plain = build_config(raw, 'driving_dmf')
    for rpm in (1500.0, 2500.0):
        k = int(np.argmin(np.abs(rpm_run - rpm)))
        ramp = run.t_dmf[k - 400:k + 400, 0].mean()        # +-0.1 s around that speed
        out = {}
        for label, c in (('runup', steady_cfg), ('plain', plain)):
            r = simulate(c, 'steady', rpm=rpm, duration=2.0)
            out[label] = r.t_dmf[len(r.t) // 2:, 0].mean()
        assert out['runup'] == pytest.approx(ramp, rel=0.06)
        assert abs(out['plain'] - ramp) > 0.2 * ramp       # road load alone is far off

"""Rotor + centrifugal pendulum against analytical results."""
import math

import numpy as np
import pytest
from scipy.special import ellipk

from dmf_cpva_ros.model.analysis import order_amplitude
from dmf_cpva_ros.model.chain import Model

from chains import rotor_with_pendulum

OMEGA = 150.0       # mean rotor speed [rad/s]
T0 = 2.0            # order-n torque amplitude [N m]


def linear_response(cfg, order, omega=OMEGA, torque=T0):
    """Linear steady state of rotor + pendulum under T0 sin(order alpha), alpha ~ omega t:
    [-w^2 M + i w C + K] X = [T0, 0], with M = [[J + I + m (R+l)^2, m l (R+l) + s I],
    [m l (R+l) + s I, m l^2 + s I]], K = diag(0, m R l omega^2), C = diag(0, Ca)."""
    a = cfg.absorbers[0]
    s = 1.0 if a.body_turns else 0.0
    J = cfg.inertias[0].J
    M = np.array([[J + a.I + a.m * (a.R + a.l) ** 2, a.m * a.l * (a.R + a.l) + s * a.I],
                  [a.m * a.l * (a.R + a.l) + s * a.I, a.m * a.l ** 2 + s * a.I]])
    K = np.diag([0.0, a.m * a.R * a.l * omega ** 2])
    C = np.diag([0.0, a.Ca])
    w = order * omega
    H = -w ** 2 * M + 1j * w * C + K
    # forcing T0 sin(w t) = Im(T0 e^{iwt})
    return np.linalg.solve(H, np.array([torque, 0.0], dtype=complex)), w


def simulate_steady(cfg, order, cycles=40):
    """Start on the linear steady state (no transient) and return the rotor acceleration
    amplitude at ``order`` from the simulation."""
    X, w = linear_response(cfg, order)
    model = Model(cfg)
    model.reset(OMEGA)
    y = model.state
    y[0] = X[0].imag
    y[1] = OMEGA + w * X[0].real
    y[2] = X[1].imag
    y[3] = w * X[1].real
    res = model.run(cycles * 2 * math.pi / w)
    theta = res.q[:, 0]
    return order_amplitude(theta, res.a[:, 0], order), abs(w ** 2 * X[0]), res


def test_tuned_undamped_absorber_cancels_the_rotor_response():
    """Linear theory: at perfect tuning (order = sqrt(R/l)) and Ca = 0 the rotor does not
    respond at that order; without the pendulum it would respond with T0 / J_total."""
    cfg = rotor_with_pendulum(Ca=0.0, torques=[{'at': 'rotor', 'amplitude': T0, 'order': 2.0}])
    amp, exact, _ = simulate_steady(cfg, 2.0)
    a = cfg.absorbers[0]
    bare = T0 / (cfg.inertias[0].J + a.I + a.m * (a.R + a.l) ** 2)
    assert exact < 1e-12
    assert amp < 2e-3 * bare


@pytest.mark.parametrize('Ca', [0.002, 0.01])
def test_damped_absorber_leaves_the_linear_residual(Ca):
    cfg = rotor_with_pendulum(Ca=Ca, torques=[{'at': 'rotor', 'amplitude': T0, 'order': 2.0}])
    amp, exact, _ = simulate_steady(cfg, 2.0)
    assert amp == pytest.approx(exact, rel=0.02)


@pytest.mark.parametrize('omega', [100.0, 300.0])
def test_pin_friction_takes_the_coulomb_decrement_off_each_swing(omega):
    """Sliding friction at the pin (docs/model.md section 2): a torque T = mu_p m (R + l)
    Omega^2 against the swing.  A Coulomb-damped oscillator of stiffness k loses 4 T / k of
    its amplitude per period, here k = m R l Omega^2, so 4 mu_p (R + l) / (R l) whatever the
    speed (a free swing from 0.1 rad on a rotor too heavy to be moved by it)."""
    pin = 1.0e-4
    cfg = rotor_with_pendulum(J=1.0e4, kind='simple', body=False, Ca=0.0,
                              pin_friction=pin, pin_slip_speed=0.01)
    a = cfg.absorbers[0]
    model = Model(cfg)
    model.reset(omega)
    y = model.state
    y[2] = 0.1                                    # the swing angle
    period = 2 * math.pi / (omega * math.sqrt(a.R / a.l))
    res = model.run(3.5 * period)
    phi = res.phi[:, 0]
    peaks = [phi[k] for k in range(1, len(phi) - 1) if phi[k - 1] < phi[k] >= phi[k + 1]]
    decrement = 4 * pin * (a.R + a.l) / (a.R * a.l)
    assert len(peaks) >= 3
    for p0, p1 in zip([0.1] + peaks, peaks):
        assert p0 - p1 == pytest.approx(decrement, rel=0.03)
    # without the friction the swing keeps its amplitude
    free = Model(rotor_with_pendulum(J=1.0e4, kind='simple', body=False, Ca=0.0))
    free.reset(omega)
    free.state[2] = 0.1
    last = free.run(3.5 * period)
    tail = last.phi[last.t >= last.t[-1] - 1.2 * period, 0]      # the last swing
    assert np.max(tail) == pytest.approx(0.1, rel=1e-3)


@pytest.mark.parametrize('l', [0.024, 0.033])
def test_detuned_absorber_matches_linear_theory_and_equivalent_inertia(l):
    """Detuned undamped pendulum: the rotor sees J + I + Je with
    Je = m (R + l)^2 R / (R - eps^2 l)  (docs/model.md section 2)."""
    cfg = rotor_with_pendulum(l=l, Ca=0.0,
                              torques=[{'at': 'rotor', 'amplitude': T0, 'order': 2.0}])
    amp, exact, _ = simulate_steady(cfg, 2.0)
    a = cfg.absorbers[0]
    je = a.m * (a.R + a.l) ** 2 * a.R / (a.R - 4.0 * a.l)
    assert exact == pytest.approx(T0 / abs(cfg.inertias[0].J + a.I + je), rel=1e-9)
    assert amp == pytest.approx(exact, rel=0.02)


def swing_order(cfg, phi0, seconds=2.0):
    """Free swing of the pendulum on a rotor held at OMEGA (huge J): measured frequency of
    phi / OMEGA from its upward zero crossings."""
    model = Model(cfg)
    model.reset(OMEGA)
    model.state[2] = phi0
    res = model.run(seconds)
    phi = res.phi[:, 0]
    up = np.nonzero((phi[:-1] < 0) & (phi[1:] >= 0))[0]
    frac = -phi[up] / (phi[up + 1] - phi[up])
    t_up = res.t[up] + frac * (res.t[1] - res.t[0])
    assert len(t_up) > 20
    return 2 * math.pi / np.mean(np.diff(t_up)) / OMEGA


@pytest.mark.parametrize('kind,body,m,I,expected', [
    ('bifilar', True, 1.2, 4.5e-4, 2.0),                        # I translates: sqrt(R / l)
    ('simple', False, 0.4, 1.5e-4, 2.0),                        # point mass (refs [12, 18])
    ('simple', True, 0.4, 1.5e-4,                               # body turns: detuned
     math.sqrt(0.4 * 0.112 * 0.028 / (0.4 * 0.028 ** 2 + 1.5e-4))),
])
def test_small_swing_frequency_is_the_tuning_order(kind, body, m, I, expected):
    """The simulated small-amplitude swing frequency (independent of the config's formula)
    equals the closed form n = sqrt(m R l / (m l^2 + s I)): sqrt(R / l) = 2 for the bifilar
    whatever its inertia, 1.64 for a simple pendulum whose body inertia is kept."""
    cfg = rotor_with_pendulum(J=1.0e6, kind=kind, m=m, I=I, Ca=0.0, body=body)
    n_sim = swing_order(cfg, 0.01)
    assert n_sim == pytest.approx(expected, rel=2e-4)
    assert cfg.absorbers[0].tuning_order == pytest.approx(n_sim, rel=2e-4)
    if kind == 'simple' and body:
        assert n_sim < 1.7                                       # the detuning is real


@pytest.mark.parametrize('phi0', [0.3, 1.0, 1.6])
def test_large_swing_effective_order(phi0):
    """On a rotor turning at constant speed the circular path softens:
    n_eff = n pi / (2 K(sin(phi0 / 2)))."""
    cfg = rotor_with_pendulum(J=1.0e6, Ca=0.0)
    n_exact = 2.0 * math.pi / (2.0 * ellipk(math.sin(phi0 / 2) ** 2))
    assert swing_order(cfg, phi0) == pytest.approx(n_exact, rel=2e-4)


@pytest.mark.parametrize('kind', ['bifilar', 'simple'])
def test_free_rotor_conserves_energy_and_angular_momentum(kind):
    """Undamped, unforced rotor + pendulum: L = M11 a' + M12 phi' and
    E = (M11 a'^2 + 2 M12 a' phi' + M22 phi'^2) / 2 are constants of the motion."""
    cfg = rotor_with_pendulum(J=0.02, kind=kind, m=0.8, I=3e-4, Ca=0.0)
    a = cfg.absorbers[0]
    s = 1.0 if a.body_turns else 0.0
    model = Model(cfg)
    model.reset(100.0)
    model.state[2] = 0.8
    res = model.run(1.0)
    w, phi, phid = res.w[:, 0], res.phi[:, 0], res.phid[:, 0]
    m11 = cfg.inertias[0].J + a.I + a.m * (a.R ** 2 + a.l ** 2 + 2 * a.R * a.l * np.cos(phi))
    m12 = a.m * (a.l ** 2 + a.R * a.l * np.cos(phi)) + s * a.I
    m22 = a.m * a.l ** 2 + s * a.I
    L = m11 * w + m12 * phid
    E = 0.5 * (m11 * w ** 2 + 2 * m12 * w * phid + m22 * phid ** 2)
    assert np.ptp(w) > 1.0          # the exchange is real
    assert np.ptp(L) / abs(L.mean()) < 1e-9
    assert np.ptp(E) / E.mean() < 1e-9

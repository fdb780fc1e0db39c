"""Modal analysis against closed forms."""
import math

import numpy as np
import pytest

from dmf_cpva_ros.model.analysis import natural_frequencies, resonance_speeds
from dmf_cpva_ros.model.chain import Model

from chains import two_inertia_dmf, uniform_chain


@pytest.mark.parametrize('n', [2, 5, 9])
def test_uniform_free_free_chain(n):
    """Free-free chain of n equal inertias J and shafts K:
    omega_k = 2 sqrt(K / J) sin(k pi / (2 n)), k = 1 .. n-1."""
    J, K = 0.01, 2.0e4
    freqs, shapes = natural_frequencies(Model(uniform_chain(n, J, K)))
    k = np.arange(1, n)
    exact = 2.0 * np.sqrt(K / J) * np.sin(k * math.pi / (2 * n)) / (2 * math.pi)
    np.testing.assert_allclose(np.sort(freqs), exact, rtol=1e-9)
    assert shapes.shape == (n, n - 1)


def test_two_inertia_dmf_mode():
    """DMF pair: omega^2 = K (J1 + J2) / (J1 J2); with stuck friction K -> K1 + k_h A."""
    J1, J2, K, kh = 0.14, 0.08, 600.0, 200.0
    model = Model(two_inertia_dmf(J1, J2, K, k_h=kh))
    f_slip, _ = natural_frequencies(model)
    f_stick, _ = natural_frequencies(model, stick=True)
    assert f_slip[0] == pytest.approx(math.sqrt(K * (J1 + J2) / (J1 * J2)) / (2 * math.pi))
    assert f_stick[0] == pytest.approx(
        math.sqrt((K + kh) * (J1 + J2) / (J1 * J2)) / (2 * math.pi))


def test_default_dmf_mode_below_idle_order():
    """docs/model.md section 4: the default idle chain's DMF mode lies below the idle 2nd order."""
    from dmf_cpva_ros.config import load_config

    from conftest import config_path
    f, _ = natural_frequencies(Model(load_config(config_path('idle_dmf.yaml'))))
    assert 15.0 < f[0] < 25.0 < f[1]


def test_resonance_speed_of_two_inertia_mode():
    """Order-2 resonance of a fixed 20 Hz mode at 60 * 20 / 2 = 600 rpm."""
    J = 0.1
    K = (2 * math.pi * 20.0) ** 2 * J / 2.0
    hits = resonance_speeds(Model(uniform_chain(2, J, K)), order=2.0, rpm_range=(300, 2000))
    assert len(hits) == 1
    assert hits[0][1] == pytest.approx(600.0, rel=1e-3)


def test_slow_mode_beside_a_stiff_one_is_kept():
    """A driveline-shuffle-like mode of a few Hz beside a kHz one (the car chain's ~3 Hz
    against its ~4.4 kHz crank modes): free-free three-inertia chain, closed form
    omega^4 - omega^2 (k1 (1/J1 + 1/J2) + k2 (1/J2 + 1/J3)) + k1 k2 (J1+J2+J3)/(J1 J2 J3) = 0.
    Only the rigid-body mode is dropped (a relative cut of 1e-6 on omega^2 lost the slow one)."""
    from chains import build_config
    J1, J2, J3, k1, k2 = 0.1, 0.1, 50.0, 4.0e7, 60.0
    cfg = build_config({
        'name': 'shuffle',
        'inertias': [{'name': 'a', 'J': J1}, {'name': 'b', 'J': J2}, {'name': 'car', 'J': J3}],
        'couplings': [{'type': 'shaft', 'between': ['a', 'b'], 'K': k1, 'c': 0.0},
                      {'type': 'shaft', 'between': ['b', 'car'], 'K': k2, 'c': 0.0}],
    })
    p = k1 * (1 / J1 + 1 / J2) + k2 * (1 / J2 + 1 / J3)
    q = k1 * k2 * (J1 + J2 + J3) / (J1 * J2 * J3)
    w2 = np.array([p - math.sqrt(p * p - 4 * q), p + math.sqrt(p * p - 4 * q)]) / 2.0
    exact = np.sqrt(w2) / (2 * math.pi)
    assert exact[0] < 3.0 and exact[1] > 4000.0          # the case it is about
    freqs, shapes = natural_frequencies(Model(cfg))
    np.testing.assert_allclose(np.sort(freqs), exact, rtol=1e-7)
    assert shapes.shape == (3, 2)


def test_modal_command_writes_frequencies_and_resonances_on_stdout():
    """`dmf-cpva modal --resonances > file`: the frequencies and the resonances (comment
    lines, which numpy.loadtxt skips) both in the file, nothing on stderr."""
    import io
    import subprocess
    import sys

    from conftest import config_path
    proc = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'modal',
                           config_path('idle_bifilar.yaml'), '--rpm', '800', '--resonances'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    assert '# mode ' in proc.stdout
    freqs = np.loadtxt(io.StringIO(proc.stdout), ndmin=1)
    from dmf_cpva_ros.config import load_config
    f, _ = natural_frequencies(Model(load_config(config_path('idle_bifilar.yaml'))),
                               800 * math.pi / 30)
    np.testing.assert_allclose(freqs, f, rtol=1e-4)

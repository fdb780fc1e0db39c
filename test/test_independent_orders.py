"""Order amplitudes against an independent reference written here from numpy / scipy only
(it never imports ``dmf_cpva_ros.tracking``), and against analytical truth.

The reference is computed order tracking as the textbook does it, by other means than the
package's: a cubic spline through the speed samples (scipy), its antiderivative as the shaft
angle (the package integrates by the trapezoid) and its derivative as the acceleration (the
package: a 7-point difference, its gain divided out, a polyphase 4x interpolation); the
signal is evaluated on a uniform angle grid (times from the angle by Newton steps) and each
window of N revolutions is Fourier-transformed at the order, rectangular or Hann, amplitude
2 |sum w a e^(-i k theta)| / sum w: the half peak-to-peak, the sinusoid's amplitude.

The comparisons are made window for window: the reference is evaluated on the very windows
the package reports (the window of N revolutions whose time centre is the estimate's
``t_s``), so that no interpolation between estimates and no difference of window enters.
What is left is then the two implementations' own error, which bounds the tolerances:

* the reference's derivative of the cubic spline, 4th-order accurate: (omega h)^4 / 180 of
  the order's amplitude, 1e-4 at 113 Hz (2nd order, 3400 rpm) and 4e-4 at 227 Hz (4th
  order) on the 2 kHz line (measured: 0.03 % and 0.04 %);
* the grid of 128 points a revolution (a Riemann sum, exact for orders below 64);
* the CSV's 9 significant digits (1e-9).

Against analytical truth the motion is defined by its angle,
theta = theta_m + sum_k c_k sin(k theta_m + phi_k), c_k = A_k / (k^2 Omega^2), with the exact
speed and acceleration; the truth is the reference evaluated on the exact angle and the
exact acceleration (not on samples).  Its k-th order differs from A_k by the phase
modulation of the shaft's own angle (index beta = A_k / (k Omega^2): beta^2 / 4, 0.05 % for
A_2 = 600 rad/s^2 at 800 rpm) and the sweep's quadrature terms (4 alpha / (k Omega^2),
in quadrature: 0.02 % at 650 rpm/s); neighbouring orders of different strength mix their
sidebands (the 1.5th order takes in the 2nd order's modulation by the 0.5th), which is why
the several-order case is compared with the exact-angle truth, not with the A_k.
"""
import csv
import math
import os
import subprocess

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from dmf_cpva_ros import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BAGS = os.path.join(ROOT, 'bags')
FS = 2000.0
SPR = 128


# -- the independent reference ----------------------------------------------------------------

class Spline:
    """angle, speed and acceleration of uniformly sampled speed, by one cubic spline."""

    def __init__(self, t, omega, omega_ref=None):
        s = CubicSpline(t, omega)
        r = s if omega_ref is None else CubicSpline(t, omega_ref)
        self._th, self._w, self._a = r.antiderivative(), r, s.derivative()
        self.t = np.asarray(t, dtype=float)

    def __call__(self, x):
        return self._th(x), self._w(x), self._a(x)


def on_angle(angle, accel):
    """A motion of the angle and speed of ``angle`` (a :class:`Spline`) and the
    acceleration ``accel(x)`` of another source (the model's true one)."""
    return lambda x: angle(x)[:2] + (accel(x),)


def reference(motion, t, orders, tc, revs, window='rect', times=False):
    """(mean rpm, amplitudes (n, len(orders)) [rad/s^2]) over the windows of ``revs``
    revolutions whose time centre is ``tc``; ``motion(x)`` -> (angle, speed of the angle's
    shaft, acceleration) at the times x, ``t`` its time span (to start the angle inversion).
    ``times``: also the times of the windows' angle grid and their weights (n, N)."""
    tc = np.asarray(tc, dtype=float)
    th_t = motion(t)[0]
    big = 2.0 * math.pi * revs

    def t_of(th):                                   # the time at which the angle is th
        x = np.interp(th, th_t, t)
        for _ in range(3):
            a, w, _ = motion(x)
            x = x - (a - th) / w
        return x

    th0 = motion(tc)[0] - big / 2.0
    for _ in range(6):                              # 0.5 (t(th0) + t(th0 + L)) = tc
        a, b = t_of(th0), t_of(th0 + big)
        th0 = th0 - (0.5 * (a + b) - tc) / (0.5 * (1.0 / motion(a)[1] + 1.0 / motion(b)[1]))
    n = int(round(SPR * revs))
    j = np.arange(n)
    grid = th0[:, None] + j[None, :] * (big / n)
    tg = t_of(grid.ravel()).reshape(grid.shape)
    acc = motion(tg.ravel())[2].reshape(grid.shape)
    w = 0.5 * (1.0 - np.cos(2.0 * math.pi * j / n)) if window == 'hann' else np.ones(n)
    amp = np.stack([2.0 * np.abs((acc * w * np.exp(-1j * k * grid)).sum(axis=1)) / w.sum()
                    for k in orders], axis=1)
    rpm = big / (t_of(th0 + big) - t_of(th0)) * 30.0 / math.pi
    return (rpm, amp, tg, w) if times else (rpm, amp)


class Motion:
    """The exact motion: Omega = Omega_0 + alpha t, theta as in the module docstring, the
    order amplitudes A_k (Omega / Omega_0)^p."""

    def __init__(self, rpm0, rpm1, duration, comps, p=0.0):
        self.w0 = rpm0 * math.pi / 30.0
        self.alpha = (rpm1 - rpm0) * math.pi / 30.0 / duration
        self.comps, self.p, self.duration = comps, p, duration

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        w0, al, p = self.w0, self.alpha, self.p
        big_w = w0 + al * t
        thm = w0 * t + 0.5 * al * t * t
        th, om, acc = thm.copy(), big_w.copy(), np.full_like(t, al)
        for k, amp, ph in self.comps:
            c0, q = amp / (k * k * w0 ** p), p - 2.0          # c = c0 Omega^q
            c = c0 * big_w ** q
            c1 = c0 * q * big_w ** (q - 1.0) * al
            c2 = c0 * q * (q - 1.0) * big_w ** (q - 2.0) * al * al
            s, co = np.sin(k * thm + ph), np.cos(k * thm + ph)
            th += c * s
            om += c1 * s + c * k * big_w * co
            acc += (c2 * s + 2.0 * c1 * k * big_w * co + c * k * al * co
                    - c * k * k * big_w * big_w * s)
        return th, om, acc

    def nominal(self, k, rpm):
        amp = next(a for kk, a, _ in self.comps if kk == k)
        return amp * (np.asarray(rpm) * math.pi / 30.0 / self.w0) ** self.p

    def rpm(self, t):
        return (self.w0 + self.alpha * np.asarray(t)) * 30.0 / math.pi


# -- helpers ---------------------------------------------------------------------------------

def read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return {name: np.array([float(r[j]) for r in rows[1:]]) for j, name in enumerate(rows[0])}


def track_cli(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    return out.out + out.err


def speed_record(motion, noise=0.0, seed=0):
    t = np.arange(int(round(motion.duration * FS)) + 1) / FS
    w = motion(t)[1]
    if noise:
        w = w + np.random.default_rng(seed).normal(0.0, noise, len(t))
    return t, w


def inside(d, t, margin=0.1):
    """The clean estimates whose window lies inside the record by ``margin`` [s]."""
    return (d['flags'] == 0) & (d['t_s'] > t[0] + margin) & (d['t_s'] < t[-1] - margin)


# -- 1. synthetic speed records, known orders ------------------------------------------------

A2 = 600.0
CASES = {
    # name: (motion, orders, noise [rad/s])
    'steady_1500': (Motion(1500, 1500, 3.0, [(2.0, A2, 0.3)]), (2.0,), 0.0),
    'runup_18s': (Motion(800, 3400, 18.0, [(2.0, A2, 0.3)]), (2.0,), 0.0),
    'runup_4s': (Motion(800, 3400, 4.0, [(2.0, A2, 0.3)]), (2.0,), 0.0),
    'runup_4s_rising': (Motion(800, 3400, 4.0, [(2.0, 300.0, 0.3)], p=2.0), (2.0,), 0.0),
    'runup_4s_orders': (Motion(800, 3400, 4.0, [(1.0, 150.0, 1.0), (2.0, A2, 0.3),
                                                 (4.0, 400.0, 2.0), (0.5, 60.0, 0.1),
                                                 (1.5, 80.0, 0.7)], p=1.0),
                        (0.5, 1.0, 1.5, 2.0, 4.0), 0.0),
    'runup_18s_noise': (Motion(800, 3400, 18.0, [(2.0, A2, 0.3), (4.0, 300.0, 1.0)]),
                        (2.0, 4.0), 0.02),
}


def noise_sigma(noise, rpm, k, revs):
    """Standard deviation [rad/s^2] of one quadrature of an order-k estimate over ``revs``
    revolutions at ``rpm`` from white speed noise of rms ``noise`` at FS: the acceleration's
    one-sided density at f = k rpm / 60 is (2 pi f)^2 2 noise^2 / FS, and a window of T
    seconds passes S / T of it."""
    f = k * np.asarray(rpm) / 60.0
    window_s = revs * 60.0 / np.asarray(rpm)
    return np.sqrt((2.0 * math.pi * f) ** 2 * 2.0 * noise ** 2 / FS / window_s)


@pytest.mark.parametrize('method', ['angle', 'streaming'])
@pytest.mark.parametrize('name', list(CASES))
def test_track_against_an_independent_reference_and_the_truth(name, method, tmp_path, capsys):
    """``dmf-cpva track`` of a speed CSV (rectangular, 2 revolutions; the angle method and
    the live node's streaming one) against the reference
    on the same samples, window for window, and against the exact motion's truth; its rpm
    axis against the reference's and the motion's speed at the window's centre (a linear
    sweep: the window's mean speed is the speed at its time centre, but for the ripple of
    the orders themselves)."""
    motion, orders, noise = CASES[name]
    t, w = speed_record(motion, noise)
    src, out = tmp_path / 's.csv', tmp_path / 'o.csv'
    np.savetxt(src, np.c_[t, w], header='t_s,omega_rad_s', comments='', delimiter=',',
               fmt='%.12g')
    text = track_cli(['track', str(src), '--order', ','.join(f'{k:g}' for k in orders),
                      '--method', method, '-o', str(out)], capsys)
    assert 'note' not in text
    d = read_csv(out)
    ok = inside(d, t)
    assert ok.sum() > 0.9 * len(ok)
    cols = ['amplitude_rad_s2'] if len(orders) == 1 else [f'o{k:g}_rad_s2' for k in orders]
    got = np.stack([d[c][ok] for c in cols], axis=1)
    rpm_ref, ref = reference(Spline(t, w), t, orders, d['t_s'][ok], 2.0)
    rpm_true, truth = reference(motion, t, orders, d['t_s'][ok], 2.0)
    # the order axis: the same mean speed as the reference's windows, and the motion's
    # (to the CSV's 9 digits); white speed noise moves the window's angle
    # by a random walk, 5 sigma: 5 noise sqrt(N) / FS of the 2 x 2 pi over N samples (the
    # reference's spline integrates each sample's noise differently from the trapezoid, by
    # as much)
    n_win = 2.0 * 60.0 / d['rpm'][ok] * FS
    rpm_tol = 2e-5 + 5.0 * noise * np.sqrt(n_win) / FS / (4.0 * math.pi)
    assert np.all(np.abs(d['rpm'][ok] / rpm_ref - 1.0) < rpm_tol)
    assert np.all(np.abs(d['rpm'][ok] / rpm_true - 1.0) < rpm_tol)
    # against the motion's speed at the window's centre: the orders' own angle ripple
    # c_k sin(...) at the window's ends moves its mean speed by at most 2 sum c_k / L
    big_w = motion.rpm(d['t_s'][ok]) * math.pi / 30.0
    ripple = sum(2.0 * motion.nominal(k, motion.rpm(d['t_s'][ok])) / (k * big_w) ** 2
                 for k, _, _ in motion.comps) / (4.0 * math.pi)
    assert np.all(np.abs(d['rpm'][ok] / motion.rpm(d['t_s'][ok]) - 1.0) < 2e-5 + ripple
                  + rpm_tol)
    scale = truth[:, list(orders).index(2.0)][:, None]     # the 2nd order's strength
    for j, k in enumerate(orders):
        # the same samples: the two implementations' own error (module docstring), the
        # 4th order's spline derivative the largest: 0.1 % of the order, 0.05 % of the 2nd
        # order for the weak ones beside it (the half orders: 60 and 80 rad/s^2)
        tol = 1e-3 * got[:, j] + 5e-4 * scale[:, 0]
        sigma = noise_sigma(noise, d['rpm'][ok], k, 2.0)
        # white noise: the same samples carry the same noise at the order's frequency; the
        # two derivatives pass the noise near fs / 2 differently (the spline's gain there
        # against D7's, divided by its own), which reaches the estimate through the
        # window's sidelobes: a fraction of sigma (0.2 sigma rms here), 2 sigma allowed
        err = np.abs(got[:, j] - ref[:, j])
        assert np.all(err < tol + 2.0 * sigma), (k, err.max())
        # against the noise-free truth: 5 sigma (the estimates of a run-up are some 300
        # independent windows, whose largest is 3.4 sigma; the sidelobes add 10 % to sigma)
        err = np.abs(got[:, j] - truth[:, j])
        tol = tol + 5.0 * sigma
        assert np.all(err < tol), (k, err.max(), d['rpm'][ok][np.argmax(err / tol)])
    if len(motion.comps) == 1:
        # several components mix their sidebands in the shaft's angle (the 4th order's
        # modulation by the 2nd order's angle ripple 4 c_2 lands on the 2nd: 2 % at 800 rpm
        # beside A_4 = 300): only a single order is compared with A_k itself, averaged over
        # the window's angle as a DFT averages it (rising with speed: the speed rises by up
        # to 12 % over 2 revolutions of the 4 s run-up).  The Hann truth over 4 revolutions
        # is A_k but for the phase modulation, beta^2 / 4 <= 0.05 %, and the sweep's
        # quadrature terms (<= 0.02 %).  The rectangular window's estimate moreover takes in
        # the leakage of the order's own image at -k (2 k N bins away) once its amplitude
        # ramps over the window: delta / (2 pi 2 k N) of it for a relative rise delta
        # (0.5 % at 800 rpm in the 4 s run-up with A ~ Omega^2)
        tc = d['t_s'][ok]
        for revs, window, leak in ((4.0, 'hann', 0.0), (2.0, 'rect', 1.0)):
            _, est, tg, weight = reference(motion, t, orders, tc, revs, window, times=True)
            if window == 'rect':
                est = got                          # the package's estimates themselves
            for j, k in enumerate(orders):
                amp = motion.nominal(k, motion.rpm(tg))      # on the window's angle grid
                nominal = (amp * weight).sum(axis=1) / weight.sum()
                delta = np.abs(amp[:, -1] - amp[:, 0]) / nominal
                tol = 1e-3 + leak * delta / (2.0 * math.pi * 2.0 * k * revs)
                if noise:
                    tol = tol + 5.0 * noise_sigma(noise, motion.rpm(tc), k, revs) / nominal
                err = np.abs(est[:, j] / nominal - 1.0)
                assert np.all(err < tol), (k, revs, err.max())


def test_the_libraries_hann_window_against_the_reference():
    """``track(window='hann', revs=4)`` (the live node's ``window`` option) against the
    reference's unit-mean Hann over the same 4 revolutions: the half orders beside the
    strong 2nd in a 4 s run-up, where the rectangular window's leakage of the sweeping
    neighbours (a ramp of relative height delta over the window leaks delta / (2 pi m) of
    the neighbour m bins away) is large, are exact here to the implementations' error."""
    from dmf_cpva_ros.tracking import track
    motion, orders, _ = CASES['runup_4s_orders']
    t, w = speed_record(motion)
    res = track(t, w, orders, window='hann', revs=4.0)
    ok = (res.flags == 0) & (res.t > 0.2) & (res.t < t[-1] - 0.2)
    rpm_true, truth = reference(motion, t, orders, res.t[ok], 4.0, 'hann')
    assert np.abs(res.rpm[ok] / rpm_true - 1.0).max() < 1e-5
    for j, k in enumerate(orders):
        err = np.abs(res.amplitude[ok, j] - truth[:, j])
        assert np.all(err < 1e-3 * truth[:, j] + 2e-4 * truth[:, 3]), (k, err.max())


@pytest.mark.parametrize('method', ['angle', 'streaming'])
def test_track_window_hann_keeps_the_half_orders_of_a_fast_runup(method, tmp_path, capsys):
    """The weak half orders beside a strong 2nd in the 4 s run-up: the rectangular window
    (track's only one before ``--window``) reads the 0.5th order 9 % and the 1.5th 8.5 % off
    the truth at 950 - 1000 rpm (the sweeping neighbours leak delta / (2 pi m) into it, a
    property of that window, reproduced by the reference's rectangular window to 0.1 %);
    ``--window hann --revs 4`` (the node's ``window``; 4 revolutions put the half orders two
    bins apart, on the Hann window's zeros) reads them to the implementations' error."""
    motion, orders, _ = CASES['runup_4s_orders']
    t, w = speed_record(motion)
    src, out = tmp_path / 's.csv', tmp_path / 'o.csv'
    np.savetxt(src, np.c_[t, w], header='t_s,omega_rad_s', comments='', delimiter=',',
               fmt='%.12g')
    track_cli(['track', str(src), '--order', '0.5,1,1.5,2,4', '--method', method, '--window',
               'hann', '--revs', '4', '-o', str(out)], capsys)
    d = read_csv(out)
    ok = inside(d, t, 0.2)
    assert ok.sum() > 0.9 * len(ok)
    rpm_true, truth = reference(motion, t, orders, d['t_s'][ok], 4.0, 'hann')
    assert np.abs(d['rpm'][ok] / rpm_true - 1.0).max() < 2e-5
    for j, k in enumerate(orders):
        got = d[f'o{k:g}_rad_s2'][ok]
        err = np.abs(got - truth[:, j])
        assert np.all(err < 1e-3 * truth[:, j] + 5e-4 * truth[:, 3]), (k, err.max())


def test_track_window_applies_to_bags_and_is_refused_where_it_does_not_apply(tmp_path,
                                                                             capsys):
    """A bag tracked on both shafts takes ``--window`` as a speed CSV does (the library's
    Hann estimates, J8 and J10); ``--method vold_kalman`` has no window: refused in one
    line, nothing written."""
    from dmf_cpva_ros.tracking import track
    out = tmp_path / 'o.csv'
    bag = os.path.join(BAGS, 'idle_dmf')
    track_cli(['track', bag, '--window', 'hann', '--revs', '4', '-o', str(out)], capsys)
    d = read_csv(out)
    sp, _ = bag_streams(bag)
    for ch, name in ((1, 'J8'), (2, 'J10')):
        lib = track(sp[0], sp[ch], (2.0,), window='hann', revs=4.0, omega_ref=sp[1],
                    min_speed=100.0 * math.pi / 30.0)
        assert np.allclose(d[f'o2_{name}_rad_s2'], lib.amplitude[:, 0], rtol=1e-8)
    out2 = tmp_path / 'vk.csv'
    code = cli.main(['track', bag, '--method', 'vold_kalman', '--window', 'hann', '-o',
                     str(out2)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and '--window hann' in err[0], err
    assert 'Traceback' not in err[0] and not out2.exists()


def test_track_streaming_with_the_nodes_hop_gives_the_nodes_estimates(tmp_path, capsys):
    """``track --method streaming --hop 0.02 --min-rpm 300`` of a bag is the library's
    streaming track with the node's hop and min_rpm, which the live node reproduces (the
    test below): the command at its default hop (0.01 s) put 115 of the node's 894
    run-up estimates one sample off, and had no way to take the node's.  ``--hop`` with
    another method is refused in one line, nothing written."""
    from dmf_cpva_ros.tracking import track
    out = tmp_path / 's.csv'
    bag = os.path.join(BAGS, 'idle_dmf')
    track_cli(['track', bag, '--method', 'streaming', '--hop', '0.02', '--min-rpm', '300',
               '--order', '2,4', '-o', str(out)], capsys)
    d = read_csv(out)
    sp, _ = bag_streams(bag)
    for ch, name in ((1, 'J8'), (2, 'J10')):
        lib = track(sp[0], sp[ch], (2.0, 4.0), method='streaming', hop=0.02, omega_ref=sp[1],
                    min_speed=300.0 * math.pi / 30.0)
        assert len(d['t_s']) == len(lib.t) and np.abs(d['t_s'] - lib.t).max() < 1e-9
        for j, k in enumerate((2.0, 4.0)):
            assert np.allclose(d[f'o{k:g}_{name}_rad_s2'], lib.amplitude[:, j], rtol=1e-8)
    out2 = tmp_path / 'a.csv'
    code = cli.main(['track', bag, '--hop', '0.02', '-o', str(out2)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and '--hop 0.02' in err[0], err
    assert 'Traceback' not in err[0] and not out2.exists()


def test_the_units_at_the_edges(tmp_path, capsys):
    """The same run-up as rad/s (``t_s,omega_rad_s``) and as another tool's table in rpm
    (``Time [s];EngSpd [rpm]``): the same amplitudes [rad/s^2] and the same rpm axis; a
    speed taken in the wrong unit would scale the amplitudes by 30 / pi (their square for
    the order's part of the angle) and the rpm axis by 30 / pi."""
    motion = CASES['runup_4s'][0]
    t, w = speed_record(motion)
    a, b = tmp_path / 'rad.csv', tmp_path / 'rpm.csv'
    np.savetxt(a, np.c_[t, w], header='t_s,omega_rad_s', comments='', delimiter=',',
               fmt='%.12g')
    np.savetxt(b, np.c_[t, w * 30.0 / math.pi], header='Time [s];EngSpd [rpm]', comments='',
               delimiter=';', fmt='%.12g')
    track_cli(['track', str(a), '-o', str(tmp_path / 'a.csv')], capsys)
    track_cli(['track', str(b), '--primary', 'EngSpd', '-o', str(tmp_path / 'b.csv')], capsys)
    da, db = read_csv(tmp_path / 'a.csv'), read_csv(tmp_path / 'b.csv')
    amp_b = db.get('amplitude_rad_s2', db.get('o2_J8_rad_s2'))
    assert len(da['t_s']) == len(db['t_s'])
    # (both results to 9 significant digits: a speed CSV's was written to 0.01 rpm and 6
    # digits, a table's to 9; the one conversion of rpm to rad/s differs by rounding)
    assert np.allclose(da['rpm'], db['rpm'], rtol=1e-8, atol=0.0)
    assert np.allclose(da['amplitude_rad_s2'], amp_b, rtol=1e-7, atol=0.0)
    ok = inside(da, t)
    assert np.abs(da['amplitude_rad_s2'][ok] / A2 - 1.0).max() < 1e-3


# -- 2. the measurement chain: shipped bags and a fresh simulation ---------------------------

def bag_streams(path):
    from dmf_cpva_ros.bag.cdr import decode_rows
    from dmf_cpva_ros.bag.reader import BagReader
    sp, ac = [], []
    with BagReader(path) as r:
        for topic, _, raw, _, _ in r.messages(['/dmf/speeds', '/dmf/true_accel']):
            (sp if topic == '/dmf/speeds' else ac).append(decode_rows(raw)[0])
    sp, ac = np.concatenate(sp, axis=1), np.concatenate(ac, axis=1)
    assert np.abs(sp[0] - ac[0]).max() < 1e-9
    return sp, ac


def wheel_gain(k, z):
    """The tacho chain's gain for order k on z teeth: the tooth interval's mean over one
    pitch, sinc(k / z), times the Catmull-Rom resampling kernel's response (written out
    here, not the package's order_gain): 0.99963 for the 2nd order on 133, 0.9982 on 60."""
    x = np.linspace(0.0, 2.0, 8001)
    kern = np.where(x < 1.0, 1.5 * x ** 3 - 2.5 * x ** 2 + 1.0,
                    -0.5 * x ** 3 + 2.5 * x ** 2 - 4.0 * x + 2.0)
    nu = k / z
    return float(np.sinc(nu) * 2.0 * np.trapezoid(kern * np.cos(2 * math.pi * nu * x), x))


@pytest.mark.parametrize('bag', ['runup_dmf', 'idle_bifilar'])
def test_shipped_bags_against_the_true_accelerations(bag, tmp_path, capsys):
    """``dmf-cpva track`` of a shipped bag's measured speeds (133- and 60-tooth pickups,
    20 MHz counter, 800 Hz / 2 kHz tacho) against the reference on the same speeds (the
    implementations' error) and on the bag's own /dmf/true_accel (the chain's cost).  The
    chain's deterministic cost is the wheels' gain (not divided out of speeds of unknown
    origin, as documented for tooth edges only): the median ratio is it to 2e-4.  The
    rest is the counter's quantisation, absolute (about 1.5 rad/s^2 at most on a 2-rev
    window at 3400 rpm): under 0.5 % (p95) of J8's 2nd order; on J10 under 1 % (p95) of
    its own."""
    sp, ac = bag_streams(os.path.join(BAGS, bag))
    out = tmp_path / 'o.csv'
    track_cli(['track', os.path.join(BAGS, bag), '-o', str(out)], capsys)
    d = read_csv(out)
    t = sp[0]
    ok = inside(d, t, 0.3)
    assert ok.sum() > 0.9 * len(ok)
    tc = d['t_s'][ok]
    for ch, col, z in ((1, 'o2_J8_rad_s2', 133), (2, 'o2_J10_rad_s2', 60)):
        got = d[col][ok]
        rpm_ref, ref = reference(Spline(t, sp[ch], sp[1]), t, (2.0,), tc, 2.0)
        assert np.abs(d['rpm'][ok] / rpm_ref - 1.0).max() < 1e-5
        # the implementations' error as in the synthetic records: 0.1 % of the order and
        # 0.05 % of the engine's 2nd order (the counter's quantisation noise, rising as f^4
        # in the acceleration up to the 800 Hz band, passes the spline's derivative and D7
        # differently near fs / 2 and reaches the estimate through the sidelobes)
        err = np.abs(got - ref[:, 0])
        assert np.all(err < 1e-3 * got + 5e-4 * d['o2_J8_rad_s2'][ok]), (col, err.max())
        motion = on_angle(Spline(t, sp[1]), CubicSpline(t, ac[ch]))
        _, truth = reference(motion, t, (2.0,), tc, 2.0)
        ratio = got / truth[:, 0]
        assert abs(np.median(ratio) / wheel_gain(2.0, z) - 1.0) < 2e-4, (col, np.median(ratio))
        assert np.percentile(np.abs(ratio - 1.0), 95) < (5e-3 if ch == 1 else 1e-2), col
    att = d['o2_attenuation_pct'][ok]
    assert np.allclose(att, 100.0 * (1.0 - d['o2_J10_rad_s2'][ok] / d['o2_J8_rad_s2'][ok]),
                       atol=1e-5)


def test_a_fresh_simulation_through_the_pickups_against_its_own_accelerations(tmp_path,
                                                                              capsys):
    """``dmf-cpva simulate`` of the DMF run-up (920 -> 3530 rpm in 18 s), its J8 / J10
    angles through the 133- / 60-tooth pickups and the tacho chain, tracked by the library
    call ``track`` uses (the gearbox on the engine's angle), against the reference on the
    simulation's own angle and acceleration arrays.  Without the counter's quantisation the
    chain costs exactly the wheels' gain (sinc and Catmull-Rom, wheel_gain: 0.04 % / 0.18 %)
    to the implementations' error (0.1 %); with the 20 MHz counter of the simulator node
    its absolute noise adds up to about 0.4 % / 0.7 % here, under 1 % as the chain should.
    The tracker on the simulation's exact 4 kHz speed is the truth to 0.1 %."""
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.measure.pickup import WheelSpec, edge_times
    from dmf_cpva_ros.measure.tacho import reconstruct_speed
    from dmf_cpva_ros.tracking import track
    cfg_path = os.path.join(ROOT, 'config', 'driving_dmf.yaml')
    npz = tmp_path / 'run.npz'
    track_cli(['simulate', cfg_path, '--profile', 'runup', '-o', str(npz)], capsys)
    cfg = load_config(cfg_path)
    eng, gbx = cfg.role('engine'), cfg.role('gearbox')
    sim = np.load(npz)
    t = sim['t']
    q, w, a = (CubicSpline(t, sim[k][:, eng]) for k in 'qwa')
    a10 = CubicSpline(t, sim['a'][:, gbx])
    true = {eng: lambda x: (q(x), w(x), a(x)), gbx: lambda x: (q(x), w(x), a10(x))}

    # the tracker on the exact speed (4 kHz): the truth at its windows
    for idx in (eng, gbx):
        res = track(t, sim['w'][:, idx], (2.0,), omega_ref=sim['w'][:, eng])
        ok = (res.flags == 0) & (res.t > 0.3) & (res.t < t[-1] - 0.3)
        rpm, truth = reference(true[idx], t, (2.0,), res.t[ok], 2.0)
        assert np.abs(res.rpm[ok] / rpm - 1.0).max() < 1e-5
        assert np.abs(res.amplitude[ok, 0] / truth[:, 0] - 1.0).max() < 1e-3, idx

    for clock_hz, p95, worst in ((0.0, 1e-3, 1e-3), (20e6, 1e-2, 1.5e-2)):
        speeds = []
        for idx, z, seed in ((eng, 133, 1), (gbx, 60, 2)):
            wheel = WheelSpec(teeth=z, clock_hz=clock_hz, seed=seed)
            edges, _ = edge_times(t, sim['q'][:, idx], sim['w'][:, idx], wheel, armed=True)
            speeds.append(reconstruct_speed(edges, z))
        tm = speeds[0][0][(speeds[0][0] >= speeds[1][0][0]) & (speeds[0][0] <= speeds[1][0][-1])]
        w8 = np.interp(tm, speeds[0][0], speeds[0][1])
        w10 = np.interp(tm, speeds[1][0], speeds[1][1])         # the same 2 kHz grid
        assert np.abs(np.interp(tm, speeds[1][0], speeds[1][0]) - tm).max() < 1e-9
        for idx, wm, z in ((eng, w8, 133), (gbx, w10, 60)):
            res = track(tm, wm, (2.0,), omega_ref=w8)
            ok = (res.flags == 0) & (res.t > tm[0] + 0.3) & (res.t < tm[-1] - 0.3)
            assert ok.sum() > 2000
            _, truth = reference(true[idx], t, (2.0,), res.t[ok], 2.0)
            err = np.abs(res.amplitude[ok, 0] / (truth[:, 0] * wheel_gain(2.0, z)) - 1.0)
            assert np.percentile(err, 95) < p95 and err.max() < worst, (clock_hz, z, err.max())


# -- 3. the live node against track of the same data ------------------------------------------

@pytest.fixture
def domain_env(tmp_path):
    """A ROS environment of a domain of its own (from ROS_DOMAIN_ID on when it is set)."""
    from dmf_cpva_ros import domains
    start = os.environ.get('ROS_DOMAIN_ID')
    held = domains.lease(int(start) if start and start.isdigit() else None)
    env = dict(os.environ, ROS_DOMAIN_ID=str(held.domain), ROS_LOG_DIR=str(tmp_path / 'log'),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    yield env
    held.release()


def test_the_live_order_tracker_gives_the_estimates_of_the_library(domain_env, tmp_path):
    """``order_tracker`` as a process fed by ``bag_player`` (the shipped DMF run-up, as fast
    as possible): its report_csv against ``track(method='streaming')`` with the node's hop
    and min_rpm on the bag's speeds (the same estimates, to rounding: the same code fed in
    100-sample batches), and against the reference at the node's windows (its window is 2
    revolutions of the trapezoidal angle, centred in time as track's)."""
    from dmf_cpva_ros.tracking import track

    from procs import Node
    report = tmp_path / 'live.csv'
    trk = Node('order_tracker', ['--ros-args', '-p', 'exit_at_end:=true', '-p',
                                 f'report_csv:={report}', '-p', 'orders:=[2.0, 4.0]'],
               domain_env)
    bag = os.path.join(BAGS, 'runup_dmf')
    ply = Node('bag_player', ['--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=0.0', '-p',
                              'topics:=[/dmf/speeds]', '-p', 'wait_for:=1'], domain_env)
    for node in (ply, trk):
        try:
            code = node.popen.wait(120)
        except subprocess.TimeoutExpired:
            pytest.fail(f'{node.name} did not end: {node.text[-2000:]}')
        assert code == 0, node.text[-2000:]
    live = read_csv(report)
    assert len(live['t_s']) > 850 and not live['flags'].any()
    sp, accel = bag_streams(bag)
    t = sp[0]
    tc = live['t_s']
    for ch, name in ((1, 'J8'), (2, 'J10')):
        lib = track(t, sp[ch], (2.0, 4.0), method='streaming', hop=0.02, omega_ref=sp[1],
                    min_speed=300.0 * math.pi / 30.0)
        assert np.array_equal(lib.t, tc) or np.abs(lib.t - tc).max() < 1e-12
        assert np.allclose(lib.rpm, live['rpm'], rtol=1e-12)
        for j, k in enumerate((2.0, 4.0)):
            assert np.allclose(lib.amplitude[:, j], live[f'o{k:g}_{name}_rad_s2'], rtol=1e-12)
        # the streaming algorithm itself is checked against the reference on exact records
        # (test_track_against_an_independent_reference_and_the_truth); on measured speeds
        # it integrates the raw 2 kHz samples, without the angle method's band-limited
        # interpolation, so the counter's noise near fs / 2 reaches it otherwise: against
        # the bag's true accelerations it keeps the chain's cost as track does (the wheels'
        # gain in the median, under 1 % p95 at order 2)
        ok = (tc > t[0] + 0.3) & (tc < t[-1] - 0.3)
        rpm_ref, _ = reference(Spline(t, sp[ch], sp[1]), t, (2.0,), tc[ok], 2.0)
        assert np.abs(live['rpm'][ok] / rpm_ref - 1.0).max() < 1e-5
        motion = on_angle(Spline(t, sp[1]), CubicSpline(t, accel[ch]))
        _, truth = reference(motion, t, (2.0,), tc[ok], 2.0)
        ratio = live[f'o2_{name}_rad_s2'][ok] / truth[:, 0]
        z = 133 if ch == 1 else 60
        assert abs(np.median(ratio) / wheel_gain(2.0, z) - 1.0) < 3e-4, (name, np.median(ratio))
        assert np.percentile(np.abs(ratio - 1.0), 95) < 1e-2, name

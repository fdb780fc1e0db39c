"""Post-processing of time histories: overall amplitude, spectra, order amplitudes, modes.

Amplitudes follow the paper: half peak-to-peak of angular acceleration [rad/s^2]; for a single
harmonic that equals its peak amplitude.
"""
import math

import numpy as np

from ..errors import SignalError


def half_peak_to_peak(x):
    """(max - min) / 2 of a signal."""
    x = np.asarray(x, dtype=float)
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise SignalError('half_peak_to_peak: empty or non-finite signal')
    return 0.5 * (x.max() - x.min())


def whole_revolutions(theta, n_rev_unit=2.0):
    """Index range [i0, i1) of the longest tail of ``theta`` [rad] spanning a whole multiple of
    ``n_rev_unit`` revolutions (2 for a four-stroke cycle)."""
    span = theta[-1] - theta[0]
    unit = 2.0 * math.pi * n_rev_unit
    n_units = math.floor(span / unit)
    if n_units < 1:
        raise SignalError(f'record covers {span / (2 * math.pi):.2f} revolutions; '
                          f'need at least {n_rev_unit:g}')
    start = theta[-1] - n_units * unit
    i0 = int(np.searchsorted(theta, start))
    return i0, len(theta)


def order_amplitude(theta, x, order):
    """Amplitude of order ``order`` in ``x`` over the reference angle ``theta`` [rad]:
    (2 / Theta) |integral x exp(-i order theta) dtheta|, exact for a signal periodic in angle
    when Theta covers whole periods (choose it with :func:`whole_revolutions`)."""
    theta = np.asarray(theta, dtype=float)
    x = np.asarray(x, dtype=float)
    if theta.shape != x.shape or theta.size < 4:
        raise SignalError('order_amplitude: theta and x must be equal-length arrays')
    d = np.diff(theta)
    if np.any(d <= 0):
        raise SignalError('order_amplitude: the reference angle must increase')
    g = x * np.exp(-1j * order * theta)
    integral = np.sum(0.5 * (g[1:] + g[:-1]) * d)
    return 2.0 * abs(integral) / (theta[-1] - theta[0])


def order_track(theta, x, order, revs=2.0, step_revs=0.5):
    """Order amplitude in sliding windows of ``revs`` revolutions of ``theta``, stepped by
    ``step_revs``: (centre angle index, amplitude).  For run-ups of simulated (exact) angles."""
    theta = np.asarray(theta, dtype=float)
    win = 2.0 * math.pi * revs
    starts = np.arange(theta[0], theta[-1] - win, 2.0 * math.pi * step_revs)
    centres, amps = [], []
    for a in starts:
        i0 = int(np.searchsorted(theta, a))
        i1 = int(np.searchsorted(theta, a + win))
        if i1 - i0 < 8:
            continue
        amps.append(order_amplitude(theta[i0:i1], x[i0:i1], order))
        centres.append((i0 + i1) // 2)
    return np.array(centres, dtype=int), np.array(amps)


def amplitude_spectrum(t, x):
    """Single-sided amplitude spectrum (peak units) of uniformly sampled x: (freq [Hz], amp).
    Rectangular window: exact for whole periods."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    dt = t[1] - t[0]
    spec = np.fft.rfft(x - x.mean()) / n
    amp = 2.0 * np.abs(spec)
    return np.fft.rfftfreq(n, dt), amp


def steady_amplitudes(result, channel, order=2.0, settle=0.0, cycle_revs=2.0, ref=None):
    """Overall half peak-to-peak and order amplitude of the acceleration of ``channel``
    after ``settle`` seconds, over whole engine cycles of the reference inertia ``ref``."""
    ref = channel if ref is None else ref
    sel = result.t >= settle
    theta = result.q[sel, ref]
    i0, i1 = whole_revolutions(theta, cycle_revs)
    acc = result.a[sel, channel][i0:i1]
    return half_peak_to_peak(acc), order_amplitude(theta[i0:i1], acc, order)


def natural_frequencies(model, omega=0.0, stick=False):
    """Undamped natural frequencies [Hz] (rigid-body modes dropped) and mass-normalised mode
    shapes (columns) of the chain linearised at mean speed ``omega`` [rad/s].

    A rigid-body mode (the free chain's rotation; a pendulum's swing at rest, which has no
    centrifugal stiffness) is an eigenvalue zero to rounding: about 1e-17 of the largest
    here (omega^2 of the ~4.4 kHz crank modes).  The cut is 1e-10 of it, 1e-5 of the highest
    frequency (0.04 Hz here), so that the slow modes stay: the car chain's driveline
    shuffle near 3 Hz is 5e-7 of it, and a cut of 1e-6 once dropped it."""
    from scipy.linalg import LinAlgError, eigh
    M, K, _ = model.linear_matrices(omega=omega, stick=stick)
    try:
        vals, vecs = eigh(K, M)
    except LinAlgError as err:       # finite but far out of scale (K of 1e300)
        from ..errors import ConfigError
        raise ConfigError(model.overflow_line(f'no eigenvalues: {err}')) from None
    keep = vals > 1e-10 * vals.max()
    return np.sqrt(vals[keep]) / (2.0 * math.pi), vecs[:, keep]


def resonance_speeds(model, order=2.0, rpm_range=(300.0, 7000.0), stick=False, n=600):
    """Speeds [rpm] where a natural frequency equals ``order`` times the rotation frequency."""
    rpms = np.linspace(rpm_range[0], rpm_range[1], n)
    rows = []
    for rpm in rpms:
        f, _ = natural_frequencies(model, rpm * math.pi / 30.0, stick)
        rows.append(f)
    n_modes = min(len(r) for r in rows)
    freqs = np.array([r[:n_modes] for r in rows])
    excite = order * rpms / 60.0
    out = []
    for k in range(n_modes):
        d = freqs[:, k] - excite
        for j in np.nonzero(np.sign(d[:-1]) != np.sign(d[1:]))[0]:
            frac = d[j] / (d[j] - d[j + 1])
            out.append((k + 1, rpms[j] + frac * (rpms[j + 1] - rpms[j]),
                        freqs[j, k] + frac * (freqs[j + 1, k] - freqs[j, k])))
    return out

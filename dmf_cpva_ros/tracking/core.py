"""The tracking result, the speed signal's checks and clean-up, the 7-point derivative and
the attenuation J8 -> J10, shared by the offline and the streaming trackers; no rclpy."""
from dataclasses import dataclass
import math

import numpy as np

from ..errors import SignalError
from ..measure.tacho import FLAG_BAD_INPUT

# 6th-order central difference: f'(0) ~ sum c_j f(j h) / h, j = -3..3
D7 = np.array([-1.0, 9.0, -45.0, 0.0, 45.0, -9.0, 1.0]) / 60.0

# An order is tracked up to this fraction of the speed signal's sample rate: 600 Hz on the
# tacho chain's 2 kHz line, where its 800 Hz anti-alias FIR is still flat (0.07 % at 600 Hz,
# 1.7 % at 650 Hz, 8.8 % at 700 Hz, -6 dB at 800 Hz) and the 7-point derivative's gain (0.84
# there, corrected by derivative_gain) is far from its zero at fs / 2.  Above it an estimate
# of that order has no value (NaN): the 8th order at 6000 rpm (800 Hz) came out 80 % low,
# the 10th (1000 Hz) 99.95 % low, unflagged.
BAND_FRACTION = 0.3


@dataclass
class TrackResult:
    """Order amplitudes over time.  amplitude: (n, n_orders) [rad/s^2]."""

    t: np.ndarray
    rpm: np.ndarray
    amplitude: np.ndarray
    flags: np.ndarray
    orders: tuple
    overall: np.ndarray = None     # half peak-to-peak of the acceleration in the window

    def order(self, k):
        return self.amplitude[:, self.orders.index(k)]

    @classmethod
    def empty(cls, orders):
        return cls(np.zeros(0), np.zeros(0), np.zeros((0, len(orders))),
                   np.zeros(0, dtype=np.int64), tuple(orders), np.zeros(0))

    @classmethod
    def concat(cls, parts, orders):
        parts = [p for p in parts if len(p.t)]
        if not parts:
            return cls.empty(orders)
        overall = [p.overall if p.overall is not None else np.full(len(p.t), np.nan)
                   for p in parts]
        return cls(np.concatenate([p.t for p in parts]), np.concatenate([p.rpm for p in parts]),
                   np.concatenate([p.amplitude for p in parts]),
                   np.concatenate([p.flags for p in parts]), tuple(orders),
                   np.concatenate(overall))


def check_speed_signal(t, omega):
    t = np.asarray(t, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if t.ndim != 1 or t.shape != omega.shape:
        raise SignalError('speed signal: t and omega must be 1-D arrays of equal length')
    if t.size == 0:
        raise SignalError('speed signal: empty')
    if t.size == 1:     # no interval: sample_rate() divided by zero (track --lenient of a
        # CSV whose time stamps all repeat keeps one sample), a traceback
        raise SignalError(f'speed signal: one sample (t = {t[0]:.6f} s); a sampled signal '
                          f'needs at least 8')
    if not np.all(np.isfinite(t)):
        k = int(np.argmin(np.isfinite(t)))
        raise SignalError(f'speed signal: non-finite time at sample {k}')
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.nonzero(d <= 0)[0][0])
        kind = 'duplicate' if d[k] == 0 else 'non-monotonic'
        raise SignalError(f'speed signal: {kind} time stamp at sample {k + 1} '
                          f'(t = {t[k + 1]:.6f} s after {t[k]:.6f} s)')
    if not np.all(np.isfinite(omega)):
        k = int(np.nonzero(~np.isfinite(omega))[0][0])
        raise SignalError(f'speed signal: non-finite speed at sample {k} (t = {t[k]:.6f} s)')
    return t, omega


def sanitize(t, omega, ref, flags, last_t=-math.inf, last_w=np.nan):
    """Make a speed stream usable instead of refusing it: drop samples whose time stamp does
    not increase (duplicates, time reversal) and flag the next kept one; replace a non-finite
    speed by the previous good one and flag it.  Returns (t, omega, ref, flags)."""
    t = np.asarray(t, dtype=float)
    omega = np.asarray(omega, dtype=float)
    ref = np.asarray(ref, dtype=float)
    flags = np.asarray(flags, dtype=np.int64).copy()
    tt = np.where(np.isfinite(t), t, -math.inf)
    before = np.maximum.accumulate(np.concatenate([[last_t], tt]))[:-1]
    keep = tt > before
    if not keep.all():
        # the kept sample after a dropped one carries the flag
        idx = np.nonzero(keep)[0]
        after = np.searchsorted(idx, np.nonzero(~keep)[0])
        after = after[after < len(idx)]
        flags[idx[after]] |= FLAG_BAD_INPUT
    t, omega, ref, flags = t[keep], omega[keep], ref[keep], flags[keep]
    bad = ~(np.isfinite(omega) & np.isfinite(ref))
    if bad.any():
        flags |= np.where(bad, FLAG_BAD_INPUT, 0)
        good = np.where(bad, np.nan, omega)
        # forward fill from the previous good value (flagged anyway)
        idx = np.where(~bad, np.arange(len(good)), -1)
        np.maximum.accumulate(idx, out=idx)
        fill = np.where(idx >= 0, good[np.maximum(idx, 0)], last_w)
        omega = np.where(bad, fill, omega)
        omega = np.where(np.isfinite(omega), omega, 0.0)
        ref = np.where(bad, omega, ref)
    return t, omega, ref, flags


def differentiate(omega, fs):
    """Central 7-point derivative; the first and last 3 samples are NaN."""
    a = np.full(len(omega), np.nan)
    if len(omega) >= 7:
        a[3:-3] = np.convolve(omega, D7[::-1], mode='valid') * fs
    return a


def derivative_gain(f, fs):
    """Gain of the 7-point derivative :data:`D7` relative to the exact derivative at the
    frequency ``f`` [Hz] of a signal sampled at ``fs`` [Hz]:
    (45 sin x - 9 sin 2x + sin 3x) / (30 x), x = 2 pi f / fs (1 at f = 0, 0.979 at 0.2 fs:
    -2.1 % for the 4th order at 6000 rpm on the 2 kHz line, 0.84 at 0.3 fs)."""
    x = 2.0 * math.pi * np.asarray(f, dtype=float) / fs
    with np.errstate(divide='ignore', invalid='ignore'):
        g = (45.0 * np.sin(x) - 9.0 * np.sin(2.0 * x) + np.sin(3.0 * x)) / (30.0 * x)
    return np.where(np.abs(x) < 1e-8, 1.0, g)


def band_limited(amplitude, rpm, orders, fs, max_hz=None):
    """Order amplitudes (n, n_orders) of estimates at the speeds ``rpm`` corrected for the
    derivative's gain at each order's frequency k rpm / 60 (:func:`derivative_gain`), NaN
    where that frequency exceeds ``max_hz`` (default :data:`BAND_FRACTION` * fs) or the speed
    is not known."""
    if max_hz is None:
        max_hz = BAND_FRACTION * fs
    amplitude = np.asarray(amplitude, dtype=float)
    if not amplitude.size:
        return amplitude
    f = np.abs(np.asarray(rpm, dtype=float))[:, None] / 60.0 * np.asarray(orders)[None, :]
    # 0.1 % margin: the 6th order of a steady 6000 rpm is inside 600 Hz, measured a hair above
    inside = np.isfinite(f) & (f <= max_hz * 1.001)
    gain = derivative_gain(np.where(inside, f, 0.0), fs)
    return np.where(inside, amplitude / gain, np.nan)


def angle_of(t, omega):
    """Angle [rad] by trapezoidal integration of the speed, 0 at the first sample."""
    th = np.zeros(len(t))
    th[1:] = np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))
    return th


def attenuation(j8, j10):
    """Attenuation J8 -> J10 in percent: 100 (1 - A10 / A8)."""
    return 100.0 * (1.0 - np.asarray(j10) / np.asarray(j8))


MAX_REVS = 64.0


def sample_rate(t):
    """The sample rate [Hz] of time stamps ``t`` [s]: the record's span over its samples when
    that agrees with the median step within 0.1 % (time stamps of the epoch, ~1.7e9 s, are
    rounded to 2.4e-7 s, so a 0.5 ms step reads 2000.14 Hz from the median), else the
    median step's (a record with holes)."""
    t = np.asarray(t, dtype=float)
    med = 1.0 / float(np.median(np.diff(t)))
    span = (len(t) - 1) / float(t[-1] - t[0])
    return span if abs(span / med - 1.0) < 1e-3 else med


def check_window(orders, revs, what='--revs', window='rect'):
    """A SignalError unless every order makes a whole number of cycles in the ``revs``-
    revolution window: the window's DFT reads an order between its bins with the leakage of
    its neighbours (order 1.5 in a 1-revolution window read 615 rad/s^2 of a true 50 beside
    a 2nd order of 1000), for the rectangular and the Hann window alike.  The Hann window's
    main lobe is two bins either side: an order under 2 cycles in it, or two orders asked
    for less than 2 cycles apart, take each other in (or the mean acceleration of a run-up:
    order 0.5 over the default 2 revolutions read 16 rad/s^2 where the rectangle and Hann
    over 4 read 0.5).  The line names the smallest window from ``revs`` on that fits every
    order."""
    def whole(cycles):
        return abs(cycles - round(cycles)) <= 1e-6 * max(1.0, cycles)

    def lobe(r):            # (order, what it runs into) within the Hann main lobe, or None
        if window != 'hann':
            return None
        ks = sorted(orders)
        if ks[0] * r < 2.0 - 1e-6:
            return ks[0], 'the mean acceleration'
        near = [(a, b) for a, b in zip(ks, ks[1:]) if (b - a) * r < 2.0 - 1e-6]
        return (near[0][0], f'order {near[0][1]:g}') if near else None

    bad = [k for k in orders if not whole(k * revs)]
    if not bad and lobe(revs) is None:
        return
    fit = next((r / 2.0 for r in range(max(1, math.ceil(2.0 * revs)), int(2 * MAX_REVS) + 1)
                if all(whole(k * r / 2.0) for k in orders) and lobe(r / 2.0) is None), None)
    hint = (f'{what} {fit:g} fits every order asked for' if fit else
            f'no window up to {MAX_REVS:g} revolutions fits orders '
            f'{", ".join(f"{o:g}" for o in orders)}')
    if bad:
        k = bad[0]
        raise SignalError(
            f'order {k:g} makes {k * revs:g} cycles in the {revs:g}-revolution window: read '
            f"between the DFT bins, it would take in its neighbours' leakage; " + hint)
    k, other = lobe(revs)
    raise SignalError(
        f'order {k:g} in the {revs:g}-revolution Hann window: {other} lies within its main '
        f'lobe (less than 2 cycles of the window away) and leaks into it by up to half; '
        + hint)


def band_error(t, omega, orders, max_hz=None, source='the speed signal'):
    """Why no estimate of ``orders`` could have a value (:func:`band_limited`) anywhere in a
    speed record ``omega`` [rad/s] sampled at ``t`` [s], as one line; None when some can.  So a
    record whose time stamps are in ms under an 's' label (a 2 Hz "speed" of an engine
    running at 3000 rpm) is refused before any work (its resampling onto the 2 kHz grid of a
    1000 times longer record took gigabytes).  Standstill does not count (the lowest speed is
    the 5th percentile of the speeds above 1 rad/s)."""
    t = np.asarray(t, dtype=float)
    w = np.abs(np.asarray(omega, dtype=float))
    if len(t) < 3:
        return None
    dt = np.diff(t)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    w = w[np.isfinite(w) & (w > 1.0)]
    if not len(dt) or not len(w):
        return None
    fs = 1.0 / float(np.median(dt))
    if max_hz is None:
        max_hz = BAND_FRACTION * fs
    low = min(float(k) for k in orders)
    rpm_lo = float(np.percentile(w, 5)) * 30.0 / math.pi
    f_lo = low * rpm_lo / 60.0
    if f_lo <= max_hz * 1.001:
        return None
    hint = ''
    if fs <= 20.0 and f_lo <= 1000.0 * max_hz:       # a DAQ's kHz read as Hz
        hint = ('; are its time stamps in ms (or another unit) rather than s? (its step is '
                f'{1.0 / fs:.4g} s, {len(t)} samples over {t[-1] - t[0]:.6g} s)')
    return (f'{source} is sampled at {fs:.6g} Hz: it carries orders up to {max_hz:.4g} Hz, '
            f'but order {low:g} is at {f_lo:.4g} Hz already at its lowest speed '
            f'({rpm_lo:.0f} rpm): no estimate of it is possible{hint}')


def band_notes(rpm, orders, fs, max_hz=None, why=None):
    """The user's notes on orders that lost estimates to :func:`band_limited`: one line per
    order above the band at some of the estimates' known speeds ``rpm``, naming the limit
    (``why``: what sets it, when not the 0.3 fs of the signal) and the speed from which on
    it is above it."""
    if max_hz is None:
        max_hz = BAND_FRACTION * fs
    if why is None:
        why = (f"the {fs:.6g} Hz speed signal carries ({max_hz / fs:.2g} fs; the tacho line's "
               f'800 Hz FIR rolls off above 0.3 fs)')
    rpm = np.asarray(rpm, dtype=float)
    notes = []
    for k in orders:
        over = np.isfinite(rpm) & (k * rpm / 60.0 > max_hz * 1.001)
        if over.any():
            notes.append(f'note: order {k:g} is above the {max_hz:.4g} Hz {why} from '
                         f'{max_hz * 60.0 / k:.0f} rpm on: {int(over.sum())} of {len(rpm)} '
                         f'estimates have no value for it (nan)')
    return notes

"""The offline trackers behind :func:`track`: ``angle`` (order sections of the acceleration
resampled onto the reference angle) and ``vold_kalman`` (synchronous demodulation and the
Vold-Kalman smoothing), and ``streaming`` through :class:`.streaming.StreamingTracker`; see the
package docstring."""
import math

import numpy as np

from ..errors import SignalError
from ..measure.tacho import FLAG_BELOW_MIN, FLAG_NO_SIGNAL, check_grid, lowpass_taps
from ..units import RAD_S_TO_RPM
from .core import (
    TrackResult,
    angle_of,
    band_limited,
    check_speed_signal,
    check_window,
    differentiate,
    sample_rate,
    sanitize,
)
from .streaming import StreamingTracker


def track(t, omega, orders=(2.0,), method='angle', revs=2.0, hop_revs=0.25, flags=None,
          omega_ref=None, fs=None, min_speed=0.0, vk_bandwidth=2.0, hop=0.01, window='rect',
          strict=True, max_hz=None):
    """Order amplitudes of d(omega)/dt; see module docstring.  ``omega_ref``: the speed whose
    angle defines the orders (default: ``omega`` itself); ``flags``: per-sample flags from the
    tacho; ``min_speed`` [rad/s]: samples below are flagged.  ``strict`` (default) refuses a
    bad signal with a :class:`SignalError` naming the problem; ``strict=False`` keeps going:
    bad samples are dropped or held and flagged (:func:`sanitize`), as the streaming tracker
    always does.  The amplitudes are corrected for the derivative's gain at each order's
    frequency; an order above ``max_hz`` (default 0.3 fs, :func:`.core.band_limited`) has no
    value (NaN) in that estimate."""
    if method in ('angle', 'streaming'):
        check_window(orders, revs, window=window)
    if not strict:
        # keep going on bad samples: sanitise, flag, and mark gaps in the time stamps
        t = np.asarray(t, dtype=float)
        omega = np.asarray(omega, dtype=float)
        ref0 = omega if omega_ref is None else np.asarray(omega_ref, dtype=float)
        fl0 = np.zeros(len(t), dtype=np.int64) if flags is None else np.asarray(flags)
        n = len(t)
        t, omega, omega_ref, flags = sanitize(t, omega, ref0, fl0)
        if len(t) < 8 <= n:
            raise SignalError(f'speed signal: only {len(t)} of its {n} time stamps increase '
                              f'(the others repeat or go back, dropped); a sampled signal '
                              f'needs at least 8')
    t, omega = check_speed_signal(t, omega)
    orders = tuple(float(k) for k in orders)
    if not orders or any(k <= 0 for k in orders):
        raise SignalError(f'orders {orders}: expected positive orders')
    ref = omega if omega_ref is None else check_speed_signal(t, omega_ref)[1]
    fs = fs or sample_rate(t)
    # a hole of 1e6 s (--lenient, one time stamp off the others): the angle grid asked for
    # 477 GiB ('out of memory (a shorter --duration ...)'), the streaming tracker made one
    # estimate per hop through it, without end to see
    check_grid(t, (t[-1] - t[0]) * fs, 'speed signal')
    flags = np.zeros(len(t), dtype=np.int64) if flags is None else np.asarray(flags).astype(
        np.int64)
    flags = flags | np.where(ref < min_speed, FLAG_BELOW_MIN, 0)
    # missing samples (a hole in the time stamps) are flagged, never bridged silently
    if len(t) > 2:
        step = np.median(np.diff(t))
        flags[1:] |= np.where(np.diff(t) > 1.5 * step, FLAG_NO_SIGNAL, 0)
    theta = angle_of(t, ref)
    if theta[-1] < theta[0]:            # turning backwards: a channel of the other sign
        k = int(np.flatnonzero(ref < 0)[0])
        raise SignalError(f'negative speed from sample {k} on (t = {t[k]:.6g} s: '
                          f'{ref[k]:.6g} rad/s), the shaft turning backwards over the record; '
                          f'expected speeds >= 0 (a channel recorded with the other sign?)')
    if theta[-1] - theta[0] < 2.0 * math.pi * revs:
        raise SignalError(f'speed signal covers {(theta[-1] - theta[0]) / (2 * math.pi):.2f} '
                          f'revolutions, fewer than the {revs:g}-revolution window')
    if window not in ('rect', 'hann'):
        raise SignalError(f'window {window!r}: expected rect or hann')
    if method == 'streaming':
        tracker = StreamingTracker(orders, revs=revs, hop=hop, fs=fs, window=window,
                                   max_hz=max_hz)
        out = [tracker.push(t, omega, flags, omega_ref=ref)]
        return TrackResult.concat(out, orders)
    acc = differentiate(omega, fs)
    flags = flags.copy()
    flags[:3] |= FLAG_NO_SIGNAL
    flags[-3:] |= FLAG_NO_SIGNAL
    acc = np.nan_to_num(acc)
    if method == 'angle':
        res = _track_angle(t, ref, theta, acc, flags, orders, revs, hop_revs, window)
    elif method == 'vold_kalman':
        res = _track_vk(t, ref, theta, acc, flags, orders, fs, vk_bandwidth)
    else:
        raise SignalError(f'method {method!r}: expected angle, vold_kalman or streaming')
    res.amplitude = band_limited(res.amplitude, res.rpm, orders, fs, max_hz)
    return res


UPSAMPLE = 4     # the acceleration's band-limited interpolation in time before the angle grid
UPSAMPLE_HALF = 16 * UPSAMPLE   # half the interpolation filter's length (129 taps)


def upsample(a, up=UPSAMPLE, half=UPSAMPLE_HALF, beta=10.0):
    """``a`` interpolated ``up`` x, band-limited: a polyphase Kaiser FIR (2 half + 1 taps, cut
    at the input's Nyquist), the record extended at both ends by odd reflection (each end
    value from its neighbours).  Returns (len(a) - 1) up + 1 samples, every up-th equal to
    ``a`` up to the filter's ripple.  ``scipy.signal.resample_poly(a, up, 1, window=taps,
    padtype='antireflect')`` (taps = ``firwin(2 half + 1, 1 / up, window=('kaiser', beta))``)
    to rounding (test_tracking), in numpy: importing scipy.signal cost 0.22 s of CPU more
    than scipy.interpolate alone, on every ``track``."""
    a = np.asarray(a, dtype=float)
    n = len(a)
    if n < 2:
        return a.copy()
    h = lowpass_taps(2 * half + 1, 1.0, 2.0 * up, beta) * up
    pad = -(-(2 * half + 1) // up) + 1                # input samples under the filter, +1
    x, lo = a, 0                                      # lo: samples added on the left
    while lo < pad:                                   # odd reflection (again, if n is short)
        x = np.concatenate([2.0 * x[0] - x[:0:-1], x, 2.0 * x[-1] - x[-2::-1]])
        lo = (len(x) - n) // 2
    x = x[lo - pad:lo + n + pad]
    m = (n - 1) * up + 1
    out = np.empty(n * up)
    for p in range(up):
        # output j up + p (tap ``half`` the centre) = sum_t h[r + t up] x[j + c - t] with
        # r = (p + half) mod up, c = (p + half) // up: one convolution per phase
        r, c = (p + half) % up, (p + half) // up
        out[p::up] = np.convolve(x, h[r::up])[pad + c:pad + c + n]
    return out[:m]


def _track_angle(t, ref, theta, acc, flags, orders, revs, hop_revs, window, spr=256):
    """Computed order tracking: resample onto spr samples per revolution, FFT per block
    (rectangular, or Hann with unit mean so that an order on a bin keeps its amplitude).

    The acceleration is first interpolated in time, band-limited (UPSAMPLE x, a polyphase
    Kaiser FIR, flat to 1e-5 up to 0.3 fs), then by a cubic spline onto the angle grid: the
    spline straight through the samples (20 a revolution at 6000 rpm and 2 kHz) took 0.5 % off
    an order at 0.2 fs (the 4th at 6000 rpm) and 3.7 % at 0.3 fs."""
    from scipy.interpolate import CubicSpline
    n = len(acc)
    a = np.array(acc, dtype=float)
    if n > 8:                      # the derivative's 3 end samples (flagged): held, not 0
        a[:3], a[-3:] = a[3], a[-4]
    # flat to 1e-5 up to 0.3 fs, the images (above 0.7 fs) 100 dB down (scipy's
    # resample_poly default, Kaiser 5 in 81 taps, rippled by 0.1 %); odd reflection at the
    # ends: each value from its neighbours only (a line fitted to the whole record made the
    # first estimates depend on where the record ends)
    a_f = upsample(a)
    t_f = np.interp(np.arange(len(a_f)) / UPSAMPLE, np.arange(n), t)
    th_f = CubicSpline(t, theta)(t_f)
    th_f[::UPSAMPLE] = theta
    # a stalled or backward-turning stretch (flagged below the minimum speed) has no angle
    # grid of its own: resample only where the angle advances
    adv = np.diff(np.maximum.accumulate(th_f), prepend=-math.inf) > 1e-12
    if not adv.all():
        t_f, th_f, a_f = t_f[adv], np.maximum.accumulate(th_f)[adv], a_f[adv]
    adv = np.diff(np.maximum.accumulate(theta), prepend=-math.inf) > 1e-12
    if not adv.all():
        t, theta = t[adv], np.maximum.accumulate(theta)[adv]
        flags = flags[adv]
    n_block = int(round(spr * revs))
    dth = 2.0 * math.pi / spr
    grid = np.arange(theta[3], theta[-4], dth)
    a_grid = CubicSpline(th_f, a_f)(grid)
    t_grid = np.interp(grid, th_f, t_f)
    bad = np.cumsum(np.concatenate([[0], flags != 0]))          # flagged samples so far
    hop = max(1, int(round(spr * hop_revs)))
    starts = np.arange(0, len(grid) - n_block + 1, hop)
    if not len(starts):
        return TrackResult.empty(orders)
    # block DFTs at the wanted orders from running sums: O(N) whatever the hop.  Hann:
    # w = 1 - cos(d (th - th_s)), d = 1 / revs, adds the sums at orders k -+ d.
    th_s = grid[starts]
    d = 1.0 / revs
    amp = []
    for k in orders:
        def block_sum(x):
            c = np.concatenate([[0.0], np.cumsum(a_grid * np.exp(-1j * x * grid))])
            return c[starts + n_block] - c[starts]
        total = block_sum(k)
        if window == 'hann':
            total = (total - 0.5 * np.exp(-1j * d * th_s) * block_sum(k - d)
                     - 0.5 * np.exp(1j * d * th_s) * block_sum(k + d))
        amp.append(2.0 * np.abs(total) / n_block)
    amp = np.stack(amp, axis=1)
    t0 = t_grid[starts]
    # the window ends one grid step after its last sample: at the angle th_s + 2 pi revs (the
    # step in time there, not the first one's, which biased the rpm during a run-up)
    t1 = np.interp(grid[starts + n_block - 1] + dth, theta, t)
    i0 = np.searchsorted(t, t0, side='right') - 1
    i1 = np.searchsorted(t, t1, side='left') + 1
    n_bad = bad[np.minimum(i1, len(t))] - bad[np.maximum(i0, 0)]
    fl = np.zeros(len(starts), dtype=np.int64)
    for k in range(len(starts)):
        if n_bad[k]:
            fl[k] = np.bitwise_or.reduce(flags[max(i0[k], 0):min(i1[k], len(t))])
    rpm = (2.0 * math.pi * revs) / (t1 - t0) * RAD_S_TO_RPM
    return TrackResult(0.5 * (t0 + t1), rpm, amp, fl, orders)


def _track_vk(t, ref, theta, acc, flags, orders, fs, bandwidth):
    """Vold-Kalman-type reference: x e^{-i k theta} smoothed by (I + r^2 D2^T D2)^-1, zero phase;
    amplitude 2 |c|.  r from the -3 dB bandwidth B: r = 1 / (2 sin(pi B / fs))^2."""
    from scipy.linalg import solveh_banded
    n = len(t)
    r = 1.0 / (2.0 * math.sin(math.pi * bandwidth / fs)) ** 2
    r2 = r * r
    # D2^T D2 for the second difference: bands (1, -4, 6, -4, 1) with edge corrections
    main = np.full(n, 6.0)
    main[[0, -1]] = 1.0
    main[[1, -2]] = 5.0
    off1 = np.full(n - 1, -4.0)
    off1[[0, -1]] = -2.0
    off2 = np.ones(n - 2)
    ab = np.zeros((3, n))
    ab[2] = 1.0 + r2 * main
    ab[1, 1:] = r2 * off1
    ab[0, 2:] = r2 * off2
    amp = []
    for k in orders:
        demod = acc * np.exp(-1j * k * theta)
        c = solveh_banded(ab, demod.real) + 1j * solveh_banded(ab, demod.imag)
        amp.append(2.0 * np.abs(c))
    amp = np.stack(amp, axis=1)
    step = max(1, int(round(fs * 0.01)))
    sel = np.arange(0, n, step)
    # mean speed over +-1 revolution around each estimate
    th = theta[sel]
    lo = np.interp(np.maximum(th - 2 * math.pi, theta[0]), theta, t)
    hi = np.interp(np.minimum(th + 2 * math.pi, theta[-1]), theta, t)
    span = np.minimum(th + 2 * math.pi, theta[-1]) - np.maximum(th - 2 * math.pi, theta[0])
    rpm = span / np.maximum(hi - lo, 1e-12) * RAD_S_TO_RPM
    # flag estimates within 1 / bandwidth of a flagged sample
    reach = int(fs / bandwidth)
    bad = np.convolve((flags != 0).astype(float), np.ones(2 * reach + 1), mode='same') > 0
    fl = np.where(bad[sel], np.bitwise_or.reduce(flags) if flags.any() else 0, 0)
    return TrackResult(t[sel], rpm, amp[sel], fl.astype(np.int64), orders)

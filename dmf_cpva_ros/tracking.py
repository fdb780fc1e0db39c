"""Order tracking of angular acceleration from uniformly sampled speed (2 kHz tacho output).

One result type, three methods behind :func:`track`:

``angle``      offline computed order tracking: the acceleration is resampled onto a uniform
               grid of the reference angle and each block of ``revs`` revolutions is
               Fourier-transformed (order sections); blocks hop by ``hop_revs``.
``vold_kalman`` offline reference: synchronous demodulation by exp(-i k theta) followed by the
               zero-phase two-pole smoothing of the Vold-Kalman filter (banded least squares),
               bandwidth ``vk_bandwidth`` [Hz].
``streaming``  causal, constant memory (:class:`StreamingTracker`): a sliding DFT in the angle
               domain over exactly ``revs`` revolutions (2 cancels every integer and half order
               at steady speed), one estimate every ``hop`` seconds.

``window='hann'`` (unit-mean Hann weighting over the revolutions) trades the exact cancellation
of neighbouring orders for far less leakage from non-order tones: with ``revs`` = 8 a tone
more than 3 / T away from the order (T the window length) leaks under 1 %.

Acceleration is the time derivative of the speed by a 7-point, 6th-order central difference:
gain sin-series error 0.08 % at 233 Hz (order 4 at 3500 rpm) with fs = 2 kHz, against 9 % for
a 2-point difference.  Amplitudes are half peak-to-peak of the order component [rad/s^2].
Each estimate carries the centre time of its window, the mean speed over it [rpm] and a flag
word (bit 0 dropout, bit 1 no signal / gap, bit 2 bad input, bit 3 below minimum speed); an
estimate whose window touches a flagged sample is flagged, never silently bridged.
"""
from dataclasses import dataclass
import math
import os

import numpy as np

from . import aot
from .errors import SignalError
from .measure.tacho import FLAG_BAD_INPUT, FLAG_BELOW_MIN, FLAG_NO_SIGNAL
from .units import RAD_S_TO_RPM

# 6th-order central difference: f'(0) ~ sum c_j f(j h) / h, j = -3..3
D7 = np.array([-1.0, 9.0, -45.0, 0.0, 45.0, -9.0, 1.0]) / 60.0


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


def angle_of(t, omega):
    """Angle [rad] by trapezoidal integration of the speed, 0 at the first sample."""
    th = np.zeros(len(t))
    th[1:] = np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))
    return th


def attenuation(j8, j10):
    """Attenuation J8 -> J10 in percent: 100 (1 - A10 / A8)."""
    return 100.0 * (1.0 - np.asarray(j10) / np.asarray(j8))


# ---------------------------------------------------------------------------------------------
# offline trackers
# ---------------------------------------------------------------------------------------------
def track(t, omega, orders=(2.0,), method='angle', revs=2.0, hop_revs=0.25, flags=None,
          omega_ref=None, fs=None, min_speed=0.0, vk_bandwidth=2.0, hop=0.01, window='rect',
          strict=True):
    """Order amplitudes of d(omega)/dt; see module docstring.  ``omega_ref``: the speed whose
    angle defines the orders (default: ``omega`` itself); ``flags``: per-sample flags from the
    tacho; ``min_speed`` [rad/s]: samples below are flagged.  ``strict`` (default) refuses a
    bad signal with a :class:`SignalError` naming the problem; ``strict=False`` keeps going:
    bad samples are dropped or held and flagged (:func:`sanitize`), as the streaming tracker
    always does."""
    if not strict:
        # keep going on bad samples: sanitise, flag, and mark gaps in the time stamps
        t = np.asarray(t, dtype=float)
        omega = np.asarray(omega, dtype=float)
        ref0 = omega if omega_ref is None else np.asarray(omega_ref, dtype=float)
        fl0 = np.zeros(len(t), dtype=np.int64) if flags is None else np.asarray(flags)
        t, omega, omega_ref, flags = sanitize(t, omega, ref0, fl0)
    t, omega = check_speed_signal(t, omega)
    orders = tuple(float(k) for k in orders)
    if not orders or any(k <= 0 for k in orders):
        raise SignalError(f'orders {orders}: expected positive orders')
    ref = omega if omega_ref is None else check_speed_signal(t, omega_ref)[1]
    fs = fs or 1.0 / np.median(np.diff(t))
    flags = np.zeros(len(t), dtype=np.int64) if flags is None else np.asarray(flags).astype(
        np.int64)
    flags = flags | np.where(ref < min_speed, FLAG_BELOW_MIN, 0)
    # missing samples (a hole in the time stamps) are flagged, never bridged silently
    if len(t) > 2:
        step = np.median(np.diff(t))
        flags[1:] |= np.where(np.diff(t) > 1.5 * step, FLAG_NO_SIGNAL, 0)
    theta = angle_of(t, ref)
    if theta[-1] - theta[0] < 2.0 * math.pi * revs:
        raise SignalError(f'speed signal covers {(theta[-1] - theta[0]) / (2 * math.pi):.2f} '
                          f'revolutions, fewer than the {revs:g}-revolution window')
    if window not in ('rect', 'hann'):
        raise SignalError(f'window {window!r}: expected rect or hann')
    if method == 'streaming':
        tracker = StreamingTracker(orders, revs=revs, hop=hop, fs=fs, window=window)
        out = [tracker.push(t, omega, flags, omega_ref=ref)]
        return TrackResult.concat(out, orders)
    acc = differentiate(omega, fs)
    flags = flags.copy()
    flags[:3] |= FLAG_NO_SIGNAL
    flags[-3:] |= FLAG_NO_SIGNAL
    acc = np.nan_to_num(acc)
    if method == 'angle':
        return _track_angle(t, ref, theta, acc, flags, orders, revs, hop_revs, window)
    if method == 'vold_kalman':
        return _track_vk(t, ref, theta, acc, flags, orders, fs, vk_bandwidth)
    raise SignalError(f'method {method!r}: expected angle, vold_kalman or streaming')


def _track_angle(t, ref, theta, acc, flags, orders, revs, hop_revs, window, spr=256):
    """Computed order tracking: resample onto spr samples per revolution, FFT per block
    (rectangular, or Hann with unit mean so that an order on a bin keeps its amplitude)."""
    from scipy.interpolate import CubicSpline
    # a stalled or backward-turning stretch (flagged below the minimum speed) has no angle
    # grid of its own: resample only where the angle advances
    adv = np.diff(np.maximum.accumulate(theta), prepend=-math.inf) > 1e-12
    if not adv.all():
        t, theta, acc = t[adv], np.maximum.accumulate(theta)[adv], acc[adv]
        flags = flags[adv]
    n_block = int(round(spr * revs))
    dth = 2.0 * math.pi / spr
    grid = np.arange(theta[3], theta[-4], dth)
    a_grid = CubicSpline(theta, acc)(grid)
    t_grid = np.interp(grid, theta, t)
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


# ---------------------------------------------------------------------------------------------
# streaming tracker
# ---------------------------------------------------------------------------------------------
def _arr(x, dtype):
    """A writable C-contiguous 1-D array: the one type the compiled kernel is built for (a
    read-only view, e.g. of a message buffer, would need a compilation of its own)."""
    x = np.ascontiguousarray(x, dtype=dtype).ravel()
    return x if x.flags.writeable else x.copy()


# The compiled kernel (dmf_cpva_ros.tracking_kernel) is loaded at the first push, not when a
# tracker is built: a node subscribes at once.  It is built ahead of time on first use
# (dmf_cpva_ros.aot), so that later processes load it without importing numba; its first
# batch on a fresh machine waits for the compilation.
PUSH = aot.Entry('dmf_cpva_ros.tracking_kernel', 'push',
                 [os.path.join(os.path.dirname(os.path.abspath(__file__)), 'tracking_kernel.py')])


def warm_kernel():
    """Load (on a fresh machine: build) the compiled push, by one sample through a throwaway
    tracker: the argument types are a tracker's own, never a list kept beside them."""
    StreamingTracker().push(np.zeros(1), np.zeros(1))


class StreamingTracker:
    """Causal angle-domain sliding DFT over ``revs`` revolutions, estimates every ``hop`` s.

    Memory is bounded by ``max_window`` seconds of samples (the window at ``min_rpm``).  Push
    batches of (t, omega[, flags]); each push returns the estimates completed by it.  A gap in
    the time stamps larger than 1.5 sample periods, a flagged sample or a speed below
    ``min_speed`` flags every estimate whose window contains it; a time stamp that does not
    increase is dropped and flagged.  After the bad stretch the estimates are clean again as
    soon as the window has slid past it (``revs`` revolutions).

    The work is compiled (:mod:`dmf_cpva_ros.tracking_kernel`): the window integral
    (2 / Theta) |int a e^{-i k th} dth| (trapezoidal, the first partial interval interpolated)
    is the difference of two running sums of the trapezoid pieces kept per stored sample, plus
    the partial interval, so an estimate costs O(1) whatever the window; the Hann weight
    1 - cos(d (th - th_s)), d = 1 / revs, expands into the same sums at orders k -+ d.
    """

    def __init__(self, orders=(2.0,), revs=2.0, hop=0.01, fs=2000.0, min_speed=0.0,
                 min_rpm=200.0, window='rect'):
        self.orders = tuple(float(k) for k in orders)
        if not self.orders or any(k <= 0 for k in self.orders):
            raise SignalError(f'orders {orders}: expected positive orders')
        if not (revs > 0 and hop > 0 and fs > 0):
            raise SignalError('streaming tracker: revs, hop and fs must be positive')
        self.revs = float(revs)
        self.window = 2.0 * math.pi * self.revs
        self.hop = float(hop)
        self.fs = float(fs)
        self.min_speed = float(min_speed)
        self.min_rpm = float(min_rpm)
        if window not in ('rect', 'hann'):
            raise SignalError(f'window {window!r}: expected rect or hann')
        self.window_kind = window
        self.k = np.array(self.orders)
        self._d = 1.0 / self.revs
        self._freqs = (self.k if window == 'rect' else
                       np.concatenate([self.k, self.k - self._d, self.k + self._d]))
        cap = int(self.revs * 60.0 / min_rpm * fs) + 64
        self.cap = cap
        # kernel parameters: min_speed, gap, d, window, hop, cap, hann, n orders, D7 * fs
        self._par = np.concatenate([[self.min_speed, 1.5 / self.fs, self._d, self.window,
                                     self.hop, cap, window == 'hann', len(self.k)],
                                    D7 * self.fs])
        # raw samples held for the derivative stencil: rows t, omega, angle; their flags
        self._raw = np.zeros((3, 7))
        self._raw_f = np.zeros(7, dtype=np.int64)
        self._si = np.zeros(4, dtype=np.int64)
        self._sf = np.zeros(2)
        self._g_last = np.zeros(len(self._freqs), dtype=complex)
        self._alloc(2 * cap + 512)
        self.samples = 0
        self._push = None

    def retune(self, hop=None, min_speed=None):
        """Change the time between estimates [s] and the minimum speed [rad/s] while
        streaming, from the next push on: the estimate already due keeps its time, the
        following ones come every new ``hop``; samples pushed from now on are checked against
        the new ``min_speed`` (an estimate is flagged once its window holds one below it)."""
        if hop is not None:
            if not (hop > 0 and math.isfinite(hop)):
                raise SignalError(f'streaming tracker: hop {hop!r} s: expected > 0')
            self.hop = float(hop)
            self._par[4] = self.hop
        if min_speed is not None:
            if not (min_speed >= 0 and math.isfinite(min_speed)):
                raise SignalError(f'streaming tracker: min_speed {min_speed!r} rad/s: '
                                  f'expected >= 0')
            self.min_speed = float(min_speed)
            self._par[0] = self.min_speed

    def _alloc(self, size):
        # acceleration samples (delayed by 3): rows t, a, angle; flags; running trapezoid sums
        self._buf = np.zeros((3, size))
        self._bf = np.zeros(size, dtype=np.int64)
        self._P = np.zeros((len(self._freqs), size), dtype=complex)

    @property
    def buffered(self):
        """Samples held: the acceleration window plus the derivative stencil."""
        return int(self._si[2] - self._si[1] + self._si[0])

    @property
    def storage(self):
        """Allocated acceleration slots (grows only for a push longer than the window)."""
        return self._buf.shape[1]

    def _make_room(self, n):
        lo, hi = int(self._si[1]), int(self._si[2])
        live = hi - lo
        buf, bf, P = self._buf, self._bf, self._P
        if live + n > self.storage - 256:
            self._alloc(2 * (live + n) + 512)
        self._buf[:, :live] = buf[:, lo:hi]
        self._bf[:live] = bf[lo:hi]
        # only differences of the running sums matter: rebase them
        self._P[:, :live] = P[:, lo:hi] - P[:, lo:lo + 1]
        self._si[1], self._si[2] = 0, live

    def push(self, t, omega, flags=None, omega_ref=None):
        t = _arr(t, float)
        omega = _arr(omega, float)
        n = len(t)
        if omega.shape != t.shape:
            raise SignalError('streaming tracker: t and omega differ in length')
        flags = np.zeros(n, dtype=np.int64) if flags is None else _arr(flags, np.int64)
        ref = omega if omega_ref is None else _arr(omega_ref, float)
        if flags.shape != t.shape or ref.shape != t.shape:
            raise SignalError('streaming tracker: flags or omega_ref differ in length from t')
        if not n:
            return TrackResult.empty(self.orders)
        if self._si[2] + n > self.storage:
            self._make_room(n)
        args = (t, omega, ref, flags, self._raw, self._raw_f, self._si, self._sf, self._buf,
                self._bf, self._P, self._g_last, self._freqs, self._par)
        if self._push is None:      # one type check: every argument's type is fixed (_arr)
            self._push = PUSH.resolve(*args)
        kept, o_t, o_rpm, o_amp, o_f, o_ov = self._push(*args)
        self.samples += kept
        return TrackResult(o_t, o_rpm, o_amp, o_f, self.orders, o_ov)


class DualTracker:
    """The primary-flywheel (J8) and gearbox-input (J10) channels tracked together, as the
    ``order_tracker`` node and the report do: both on the engine angle by default
    (``reference='primary'``), so their windows coincide and the attenuation J8 -> J10 is
    formed estimate by estimate.  :meth:`push` returns rows of :func:`topics.order_fields`.
    """

    def __init__(self, orders=(2.0,), revs=2.0, hop=0.02, fs=2000.0, min_speed=0.0,
                 window='rect', reference='primary'):
        if reference not in ('primary', 'own'):
            raise SignalError(f'reference {reference!r}: expected primary or own')
        self.orders = tuple(float(k) for k in orders)
        self.reference = reference
        self.hop = hop
        kw = dict(orders=self.orders, revs=revs, hop=hop, fs=fs, min_speed=min_speed,
                  window=window)
        self.trackers = (StreamingTracker(**kw), StreamingTracker(**kw))

    def retune(self, hop=None, min_speed=None):
        """:meth:`StreamingTracker.retune` of both channels."""
        for tr in self.trackers:
            tr.retune(hop=hop, min_speed=min_speed)

    def push_array(self, t, omega, flags):
        """The estimates completed by this batch as an (n, fields) array of
        :func:`topics.order_fields` (flags as floats), built without a per-estimate loop."""
        ref = omega[0] if self.reference == 'primary' else omega[1]
        a = self.trackers[0].push(t, omega[0], flags[0])
        b = self.trackers[1].push(t, omega[1], flags[1], omega_ref=ref)
        nk = len(self.orders)
        n = len(a.t)
        out = np.empty((n, 5 + 3 * nk))
        if not n:
            return out
        # Pair the gearbox's estimates with the primary's by their window time, not by index:
        # a gearbox channel that starts later (no signal at first, or none at all: a
        # recording with one shaft) has no estimate for the primary's first windows, and an
        # index pairing put J10 one hop late for the rest of the run (or gave no estimate
        # at all).  Both hop on the same angle, so a pair has the same time.
        # The usual case, both channels' windows the same (a few numpy calls per batch
        # instead of some twenty): every estimate paired with the one of its index.
        if len(b.t) == n and np.array_equal(a.t, b.t):
            out[:, 2] = a.flags | b.flags
            out[:, 4] = b.overall
            a10 = b.amplitude
        else:
            k = np.searchsorted(b.t, a.t) if len(b.t) else np.zeros(n, dtype=np.int64)
            k = np.minimum(k, max(len(b.t) - 1, 0))
            if len(b.t):
                near = np.minimum(k + 1, len(b.t) - 1)
                k = np.where(np.abs(b.t[near] - a.t) < np.abs(b.t[k] - a.t), near, k)
                prev = np.maximum(k - 1, 0)
                k = np.where(np.abs(b.t[prev] - a.t) < np.abs(b.t[k] - a.t), prev, k)
                paired = np.abs(b.t[k] - a.t) <= 0.25 * self.hop
            else:
                paired = np.zeros(n, dtype=bool)
            out[:, 2] = a.flags | np.where(paired, b.flags[k] if len(b.t) else 0,
                                           FLAG_NO_SIGNAL)
            out[:, 4] = np.where(paired, b.overall[k] if len(b.t) else np.nan, np.nan)
            a10 = np.where(paired[:, None], b.amplitude[k] if len(b.t) else np.nan, np.nan)
        out[:, 0] = a.t
        out[:, 1] = a.rpm
        out[:, 3] = a.overall
        a8 = a.amplitude
        out[:, 5::3] = a8
        out[:, 6::3] = a10
        with np.errstate(divide='ignore', invalid='ignore'):
            out[:, 7::3] = np.where(a8 > 0, attenuation(a8, a10), np.nan)
        return out

    def push(self, t, omega, flags):
        """As :meth:`push_array`, as a list of rows (lists, the flags an int)."""
        rows = self.push_array(t, omega, flags).tolist()
        for row in rows:
            row[2] = int(row[2])
        return rows

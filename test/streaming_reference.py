"""The streaming tracker as it was before the vectorised rewrite (issue 12), kept verbatim
as the reference the new :class:`dmf_cpva_ros.tracking.StreamingTracker` must reproduce: a
per-estimate trapezoidal DFT over the window, recomputed from the stored samples."""
import math

import numpy as np

from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.measure.tacho import FLAG_BELOW_MIN, FLAG_NO_SIGNAL
from dmf_cpva_ros.tracking import D7, TrackResult, sanitize
from dmf_cpva_ros.units import RAD_S_TO_RPM


class ReferenceStreamingTracker:
    """Causal angle-domain sliding DFT over ``revs`` revolutions, estimates every ``hop`` s.

    Memory is bounded by ``max_window`` seconds of samples (the window at ``min_rpm``).  Push
    batches of (t, omega[, flags]); each push returns the estimates completed by it.  A gap in
    the time stamps larger than 1.5 sample periods, a flagged sample or a speed below
    ``min_speed`` flags every estimate whose window contains it; a time stamp that does not
    increase is dropped and flagged.  After the bad stretch the estimates are clean again as
    soon as the window has slid past it (``revs`` revolutions).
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
        cap = int(self.revs * 60.0 / min_rpm * fs) + 64
        self.cap = cap
        self._t = np.zeros(0)
        self._w = np.zeros(0)
        self._f = np.zeros(0, dtype=np.int64)
        self._th = np.zeros(0)
        self._a_t = np.zeros(0)          # acceleration samples (delayed by 3)
        self._a = np.zeros(0)
        self._a_th = np.zeros(0)
        self._a_f = np.zeros(0, dtype=np.int64)
        self._next_out = None
        self._acc_next = 3
        self._ref_last = 0.0
        self.samples = 0

    def push(self, t, omega, flags=None, omega_ref=None):
        t = np.asarray(t, dtype=float).ravel()
        omega = np.asarray(omega, dtype=float).ravel()
        if t.shape != omega.shape:
            raise SignalError('streaming tracker: t and omega differ in length')
        flags = (np.zeros(len(t), dtype=np.int64) if flags is None
                 else np.asarray(flags, dtype=np.int64).ravel().copy())
        ref = omega if omega_ref is None else np.asarray(omega_ref, dtype=float).ravel()
        if not len(t):
            return TrackResult.empty(self.orders)
        last_t = self._t[-1] if len(self._t) else -math.inf
        last_w = self._w[-1] if len(self._w) else np.nan
        t, omega, ref, flags = sanitize(t, omega, ref, flags, last_t, last_w)
        if not len(t):
            return TrackResult.empty(self.orders)
        flags |= np.where(ref < self.min_speed, FLAG_BELOW_MIN, 0)
        # gaps in the time stamps, angle of the reference (trapezoid; across a gap it is only
        # an estimate, and flagged)
        if len(self._t):
            tt = np.concatenate([self._t[-1:], t])
            rr = np.concatenate([[self._ref_last], ref])
            th0 = self._th[-1]
        else:
            tt = np.concatenate([t[:1], t])
            rr = np.concatenate([ref[:1], ref])
            th0 = 0.0
        dt = np.diff(tt)
        flags |= np.where(dt > 1.5 / self.fs, FLAG_NO_SIGNAL, 0)
        th = th0 + np.cumsum(0.5 * (rr[1:] + rr[:-1]) * dt)
        self._ref_last = ref[-1]
        self._t = np.concatenate([self._t, t])
        self._w = np.concatenate([self._w, omega])
        self._f = np.concatenate([self._f, flags])
        self._th = np.concatenate([self._th, th])
        self.samples += len(t)
        return self._update()

    def _update(self):
        # acceleration for raw samples [lo, hi): each needs 3 neighbours on both sides
        lo, hi = self._acc_next, len(self._w) - 3
        if hi > lo:
            seg = self._w[lo - 3:hi + 3]
            a = np.convolve(seg, D7[::-1], mode='valid') * self.fs
            f = np.zeros(hi - lo, dtype=np.int64)
            for j in range(7):
                f |= self._f[lo - 3 + j:hi - 3 + j]
            self._a_t = np.concatenate([self._a_t, self._t[lo:hi]])
            self._a = np.concatenate([self._a, a])
            self._a_th = np.concatenate([self._a_th, self._th[lo:hi]])
            self._a_f = np.concatenate([self._a_f, f])
            self._acc_next = hi
        out = self._estimates()
        self._trim()
        return out

    def _estimates(self):
        if len(self._a_t) < 8:
            return TrackResult.empty(self.orders)
        if self._next_out is None:
            self._next_out = self._a_t[0]
        rows_t, rows_rpm, rows_amp, rows_f, rows_o = [], [], [], [], []
        th = self._a_th
        while self._next_out <= self._a_t[-1]:
            i1 = int(np.searchsorted(self._a_t, self._next_out, side='right')) - 1
            th_end = th[i1]
            th_start = th_end - self.window
            if th_start >= th[0]:
                i0 = int(np.searchsorted(th, th_start, side='right')) - 1
                amp, t0 = self._window_dft(i0, i1, th_start)
                t1 = self._a_t[i1]
                rows_t.append(0.5 * (t0 + t1))
                rows_rpm.append(self.window / (t1 - t0) * RAD_S_TO_RPM)
                rows_amp.append(amp)
                rows_f.append(int(np.bitwise_or.reduce(self._a_f[i0:i1 + 1])))
                seg = self._a[i0:i1 + 1]
                rows_o.append(0.5 * (seg.max() - seg.min()))
            self._next_out += self.hop
        if not rows_t:
            return TrackResult.empty(self.orders)
        return TrackResult(np.array(rows_t), np.array(rows_rpm), np.array(rows_amp),
                           np.array(rows_f, dtype=np.int64), self.orders, np.array(rows_o))

    def _window_dft(self, i0, i1, th_start):
        """(2 / Theta) |integral a e^{-i k th} dth| from th_start to th[i1], trapezoidal, with the
        first partial interval interpolated."""
        th = self._a_th[i0:i1 + 1]
        a = self._a[i0:i1 + 1]
        t = self._a_t[i0:i1 + 1]
        frac = (th_start - th[0]) / (th[1] - th[0]) if th[1] > th[0] else 0.0
        a0 = a[0] + frac * (a[1] - a[0])
        t0 = t[0] + frac * (t[1] - t[0])
        th = np.concatenate([[th_start], th[1:]])
        a = np.concatenate([[a0], a[1:]])
        if self.window_kind == 'hann':
            a = a * (1.0 - np.cos(2.0 * math.pi * (th - th_start) / self.window))
        g = a[None, :] * np.exp(-1j * self.k[:, None] * th[None, :])
        integral = np.sum(0.5 * (g[:, 1:] + g[:, :-1]) * np.diff(th)[None, :], axis=1)
        return 2.0 * np.abs(integral) / self.window, t0

    def _trim(self):
        # keep what the next window can reach, bounded by the capacity
        if len(self._a_th) > 2:
            th_need = self._a_th[-1] - self.window * 1.05
            cut = max(0, int(np.searchsorted(self._a_th, th_need)) - 2)
            cut = max(cut, len(self._a_t) - self.cap)
            if cut > 0:
                self._a_t = self._a_t[cut:]
                self._a = self._a[cut:]
                self._a_th = self._a_th[cut:]
                self._a_f = self._a_f[cut:]
        cut = self._acc_next - 3          # keep the stencil of the next acceleration sample
        if cut > 0:
            self._t = self._t[cut:]
            self._w = self._w[cut:]
            self._f = self._f[cut:]
            self._th = self._th[cut:]
            self._acc_next -= cut

"""The causal trackers the nodes run: :class:`StreamingTracker` (one channel, constant
memory, its work in the compiled :mod:`.kernel`) and :class:`DualTracker` (J8 and J10 on the
engine angle, their attenuation estimate by estimate); no rclpy."""
import math
import os

import numpy as np

from .. import aot
from ..errors import SignalError
from ..measure.tacho import FLAG_NO_SIGNAL, WHEEL_BAND, order_gain, wheel_corrected
from .core import BAND_FRACTION, D7, TrackResult, attenuation, check_window


def _arr(x, dtype):
    """A writable C-contiguous 1-D array: the one type the compiled kernel is built for (a
    read-only view, e.g. of a message buffer, would need a compilation of its own)."""
    x = np.ascontiguousarray(x, dtype=dtype).ravel()
    return x if x.flags.writeable else x.copy()


# The compiled kernel (dmf_cpva_ros.tracking.kernel) is loaded at the first push, not when a
# tracker is built: a node subscribes at once.  It is built ahead of time on first use
# (dmf_cpva_ros.aot), so that later processes load it without importing numba; its first
# batch on a fresh machine waits for the compilation.
PUSH = aot.Entry('dmf_cpva_ros.tracking.kernel', 'push',
                 [os.path.join(os.path.dirname(os.path.abspath(__file__)), 'kernel.py')])
PAIR = aot.Entry('dmf_cpva_ros.tracking.kernel', 'pair_rows', PUSH.sources)


def warm_kernel():
    """Load (on a fresh machine: build) the compiled push and the pairing of two channels'
    estimates, by 0.2 s of a steady 3000 rpm shaft through a throwaway :class:`DualTracker`:
    the argument types are a tracker's own, never a list kept beside them."""
    t = np.arange(400) / 2000.0
    omega = np.full((2, len(t)), 100.0 * math.pi)
    DualTracker().push_array(t, omega, np.zeros((2, len(t)), dtype=np.uint8))


def kernels_built():
    """Whether the compiled tracker is on this machine already (a cheap check)."""
    return PUSH.is_built() and PAIR.is_built()


class StreamingTracker:
    """Causal angle-domain sliding DFT over ``revs`` revolutions, estimates every ``hop`` s.

    Memory is bounded by the window at ``min_rpm`` (default 30 rpm: 4 s, 8000 samples at 2 kHz
    for 2 revolutions); a window longer than that gives no estimate.  (It was 200 rpm, not
    the node's ``min_rpm``: fed in the node's 100-sample batches a 180 rpm crank gave a fifth of
    its estimates and 150 rpm none, without a word.)  Push
    batches of (t, omega[, flags]); each push returns the estimates completed by it.  A gap in
    the time stamps larger than 1.5 sample periods, a flagged sample or a speed below
    ``min_speed`` flags every estimate whose window contains it; a time stamp that does not
    increase is dropped and flagged.  After the bad stretch the estimates are clean again as
    soon as the window has slid past it (``revs`` revolutions).  The amplitudes are corrected
    for the derivative's gain; an order above ``max_hz`` (default 0.3 fs) has no value (NaN)
    in that estimate (:func:`.core.band_limited`).

    The work is compiled (:mod:`dmf_cpva_ros.tracking.kernel`): the window integral
    (2 / Theta) |int a e^{-i k th} dth| (trapezoidal, the first partial interval interpolated)
    is the difference of two running sums of the trapezoid pieces kept per stored sample, plus
    the partial interval, so an estimate costs O(1) whatever the window; the Hann weight
    1 - cos(d (th - th_s)), d = 1 / revs, expands into the same sums at orders k -+ d.
    """

    def __init__(self, orders=(2.0,), revs=2.0, hop=0.01, fs=2000.0, min_speed=0.0,
                 min_rpm=30.0, window='rect', max_hz=None):
        self.orders = tuple(float(k) for k in orders)
        if not self.orders or any(k <= 0 for k in self.orders):
            raise SignalError(f'orders {orders}: expected positive orders')
        if not (revs > 0 and hop > 0 and fs > 0):
            raise SignalError('streaming tracker: revs, hop and fs must be positive')
        check_window(self.orders, revs, what='revs', window=window)
        self.revs = float(revs)
        self.window = 2.0 * math.pi * self.revs
        self.hop = float(hop)
        self.fs = float(fs)
        self.min_speed = float(min_speed)
        self.min_rpm = float(min_rpm)
        self.max_hz = None if max_hz is None else float(max_hz)
        if window not in ('rect', 'hann'):
            raise SignalError(f'window {window!r}: expected rect or hann')
        self.window_kind = window
        self.k = np.array(self.orders)
        self._d = 1.0 / self.revs
        self._freqs = (self.k if window == 'rect' else
                       np.concatenate([self.k, self.k - self._d, self.k + self._d]))
        if not min_rpm > 0:
            raise SignalError(f'streaming tracker: min_rpm {min_rpm!r}: expected > 0')
        cap = int(self.revs * 60.0 / min_rpm * fs) + 64
        self.cap = cap
        # kernel parameters: min_speed, gap, d, window, hop, cap, hann, n orders, D7 * fs,
        # fs, the band's upper end (core.band_limited)
        band = BAND_FRACTION * self.fs if self.max_hz is None else self.max_hz
        self._par = np.concatenate([[self.min_speed, 1.5 / self.fs, self._d, self.window,
                                     self.hop, cap, window == 'hann', len(self.k)],
                                    D7 * self.fs, [self.fs, band]])
        # raw samples held for the derivative stencil: rows t, omega, angle; their flags
        self._raw = np.zeros((3, 7))
        self._raw_f = np.zeros(7, dtype=np.int64)
        self._si = np.zeros(4, dtype=np.int64)
        self._sf = np.zeros(2)
        self._g_last = np.zeros(len(self._freqs), dtype=complex)
        # room for the window at 200 rpm to start with; _make_room grows it up to the cap
        self._alloc(2 * min(cap, int(self.revs * 0.3 * fs) + 64) + 512)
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

    ``teeth`` (z_primary, z_gearbox): the speeds come from the tacho chain of wheels of these
    teeth (the node's input:=edges), whose response to each order
    (:func:`measure.tacho.order_gain`) is divided out of the order amplitudes as ``track``
    of tooth edges does (NaN above a quarter of the teeth); None: speeds of unknown origin,
    as they are.
    """

    def __init__(self, orders=(2.0,), revs=2.0, hop=0.02, fs=2000.0, min_speed=0.0,
                 window='rect', reference='primary', teeth=None):
        if reference not in ('primary', 'own'):
            raise SignalError(f'reference {reference!r}: expected primary or own')
        self.teeth = None if teeth is None else tuple(int(z) for z in teeth)
        self.orders = tuple(float(k) for k in orders)
        self.reference = reference
        self.hop = hop
        kw = dict(orders=self.orders, revs=revs, hop=hop, fs=fs, min_speed=min_speed,
                  window=window)
        self.trackers = (StreamingTracker(**kw), StreamingTracker(**kw))
        # the wheels' gain per order, what wheel_corrected divides by (NaN above the band;
        # 1 without a wheel), for the compiled pairing
        k = np.array(self.orders)
        self._gains = tuple(
            np.ones(len(k)) if z is None else
            np.where(k <= WHEEL_BAND * z, order_gain(k, z), np.nan).astype(float)
            for z in (self.teeth or (None, None)))
        self._pair = None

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
            args = (a.t, a.rpm, a.amplitude, a.flags, a.overall, b.amplitude, b.flags,
                    b.overall) + self._gains + (out,)
            if self._pair is None:   # the push's outputs and our own arrays: fixed types
                self._pair = PAIR.resolve(*args)
            self._pair(*args)
            return out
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
        if self.teeth is not None:
            a8 = wheel_corrected(a8, self.orders, self.teeth[0])
            a10 = wheel_corrected(a10, self.orders, self.teeth[1])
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

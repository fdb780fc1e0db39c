"""Speed reconstruction like the SCADAS tacho channel: tooth edges -> 2 kHz speed.

Chain, per channel::

    edges t_k --> speed per tooth interval  w_k = pitch_k / (t_{k+1} - t_k)  at the interval's
              --> cubic (Catmull-Rom) resampling of w_k onto a fine grid (4 fs)        mid-time
              --> anti-alias low-pass (linear-phase FIR, -6 dB at the bandwidth, 800 Hz)
              --> decimation to fs (2000 Hz); the FIR delay is compensated in the time stamps

``pitch_k`` is the nominal 2 pi / z or, after :func:`calibrate_pitches`, each tooth's measured
angle.  A missing edge shows as an interval about twice its neighbours: it is counted (the
tooth index stays aligned) and flagged, never bridged silently; an extra edge (a double
trigger: an interval shorter than 1 / GAP_FACTOR of its neighbour) is flagged and the pitch it
split measured whole, so it stays local; a gap without edges (pickup below its minimum speed)
is flagged as well.  Flags per output sample: bit 0 dropout (missing or extra edge), bit 1 no
signal (gap), bit 2 bad input (edge out of order, dropped); the trackers add bit 3, speed below
the minimum.

The same :class:`TachoChannel` works offline (push everything, then :meth:`flush`) and
streaming (push edges as they come; constant memory).  The per-batch work (intervals and
dropouts, resampling, FIR, decimation, flags) runs in two compiled kernels (numba, compiled
on first use and cached); the filter is evaluated only at the samples the decimation keeps.
"""
import math

import numpy as np

from ..errors import SignalError
from .pickup import _jit

FLAG_DROPOUT = 1
FLAG_NO_SIGNAL = 2
FLAG_BAD_INPUT = 4
FLAG_BELOW_MIN = 8      # set by the trackers: speed below the pickup / tracking minimum

OVERSAMPLE = 4
FIR_TAPS = 97
GAP_FACTOR = 1.5          # an interval this much longer than the previous one lost edges
MAX_MISSING = 4           # longer holes are a loss of signal, not counted dropouts
LEARN_FACTOR = 1.1        # the reference interval follows intervals this close to it only
# samples an offline resampling grid may hold (1.6 GB of float64): more is a time stamp far
# off the others, bridged as a hole, that ran out of memory as 'a shorter --duration?'
MAX_GRID = 2e8


def check_grid(t, n, what):
    """A SignalError when a uniform grid over times ``t`` [s] would hold ``n`` > MAX_GRID
    samples, naming the record's largest hole (the usual cause: one time stamp far off)."""
    if n <= MAX_GRID:
        return
    t = np.asarray(t, dtype=float)
    d = np.diff(t)
    k = int(np.argmax(d))
    raise SignalError(f'{what}: {t[-1] - t[0]:.6g} s would be {n:.3g} samples on the '
                      f'resampling grid, more than {MAX_GRID:.0e}; its largest hole is '
                      f'{d[k]:.6g} s after t = {t[k]:.6f} s (sample {k}): a time stamp off '
                      f'the others? Cut the recording there')


def lowpass_taps(numtaps, cutoff, fs, beta=8.0):
    """Linear-phase low-pass FIR by the window method (Kaiser window ``beta``), unit gain at
    DC: ``scipy.signal.firwin(numtaps, cutoff, fs=fs, window=('kaiser', beta))``, in numpy
    (importing scipy.signal costs more than a second of start-up)."""
    c = cutoff / (0.5 * fs)
    m = np.arange(numtaps, dtype=float) - 0.5 * (numtaps - 1)
    h = c * np.sinc(c * m) * np.kaiser(numtaps, beta)
    return h / np.sum(h)


class TachoChannel:
    """Streaming tooth-edge -> speed reconstruction (see module docstring).

    Parameters: ``teeth`` z; ``fs`` output rate [Hz]; ``bandwidth`` [Hz]; ``pitches`` optional
    calibrated tooth-interval angles [rad] (length z, sum 2 pi), index 0 = the interval that
    starts at tooth ``tooth0``.
    """

    def __init__(self, teeth, fs=2000.0, bandwidth=800.0, pitches=None, tooth0=0,
                 strict=False):
        if int(teeth) != teeth or teeth < 2:
            raise SignalError(f'teeth: {teeth!r}; expected an integer >= 2')
        if not (fs > 0 and 0 < bandwidth < fs / 2):
            raise SignalError(f'fs {fs} Hz / bandwidth {bandwidth} Hz: need 0 < bandwidth < fs/2')
        self.z = int(teeth)
        self.fs = float(fs)
        self.fs_hi = self.fs * OVERSAMPLE
        self.strict = strict
        if pitches is None:
            pitches = np.full(self.z, 2.0 * math.pi / self.z)
        pitches = np.ascontiguousarray(pitches, dtype=float)
        if pitches.shape != (self.z,) or np.any(pitches <= 0) or \
                abs(pitches.sum() - 2.0 * math.pi) > 1e-6:
            raise SignalError(f'pitches: need {self.z} positive tooth angles summing to 2 pi')
        self.pitches = pitches
        self.taps = lowpass_taps(FIR_TAPS, bandwidth, self.fs_hi)
        self.delay = (FIR_TAPS - 1) // 2                 # fine samples
        self._x_hist = np.zeros(FIR_TAPS - 1)              # the FIR's last inputs
        self._flag_hist = np.zeros(FIR_TAPS - 1, dtype=np.int64)
        self._tooth = tooth0 - 1                           # index of the last edge
        self._last_edge = None
        self._last_dt = math.nan                           # NaN: no reference interval
        self._last_short = math.nan                        # an interval ended by an extra edge
        self._mid_t = np.zeros(0)                          # pending interval mid-times
        self._mid_w = np.zeros(0)
        self._mid_f = np.zeros(0, dtype=np.int64)
        self._n_hi = None                                  # next fine-grid index to produce
        self._n_start = None
        self.edges_seen = 0
        self.dropouts = 0
        self.extra_edges = 0
        self.bad_edges = 0

    # -- input ------------------------------------------------------------------------------
    def push(self, edges):
        """Add tooth-edge times [s]; return the new output (t, omega, flags)."""
        edges = np.asarray(edges, dtype=float).ravel()
        if edges.size and not np.isfinite(edges).all():
            if self.strict:
                bad = int(np.nonzero(~np.isfinite(edges))[0][0])
                raise SignalError(f'edge times: non-finite value at edge {self.edges_seen + bad}')
            self.bad_edges += int(np.sum(~np.isfinite(edges)))
            edges = edges[np.isfinite(edges)]
        self._add_edges(self._checked(edges))
        return self._produce(final=False)

    def flush(self):
        """Produce what the pending intervals allow (end of an offline record)."""
        return self._produce(final=True)

    def _checked(self, edges):
        if not edges.size:
            return edges
        prev = self._last_edge if self._last_edge is not None else -math.inf
        if edges[0] > prev and (edges[1:] > edges[:-1]).all():
            return edges
        full = np.concatenate([[prev], edges])
        ok = np.diff(full) > 0
        first = int(np.nonzero(~ok)[0][0])
        kind = 'duplicate' if np.diff(full)[first] == 0 else 'non-monotonic'
        if self.strict:
            raise SignalError(f'edge times: {kind} edge at index {self.edges_seen + first} '
                              f'(t = {edges[first]:.9f} s after {full[first]:.9f} s)')
        # keep a strictly increasing subsequence; flag the region
        keep = []
        last = prev
        for e in edges:
            if e > last:
                keep.append(e)
                last = e
            else:
                self.bad_edges += 1
        if len(self._mid_f):
            self._mid_f = self._mid_f.copy()
            self._mid_f[-1] |= FLAG_BAD_INPUT
        return np.array(keep)

    def _add_edges(self, edges):
        """Intervals from new edges (compiled; a dropout is resolved against the previous
        single-pitch interval)."""
        if not len(edges):
            return
        self.edges_seen += len(edges)
        if self._last_edge is None:
            self._last_edge = float(edges[0])
            self._tooth += 1
            edges = edges[1:]
            if not len(edges):
                return
        mid_t, mid_w, mid_f, tooth, last_dt, short, lost, extra = _jit(_intervals)(
            np.ascontiguousarray(edges), self._last_edge, self._last_dt, self._last_short,
            self._tooth, self.pitches)
        self._tooth = int(tooth)
        self._last_dt = float(last_dt)
        self._last_short = float(short)
        self.dropouts += int(lost)
        self.extra_edges += int(extra)
        self._last_edge = float(edges[-1])
        if len(self._mid_t):
            self._mid_t = np.concatenate([self._mid_t, mid_t])
            self._mid_w = np.concatenate([self._mid_w, mid_w])
            self._mid_f = np.concatenate([self._mid_f, mid_f])
        else:
            self._mid_t, self._mid_w, self._mid_f = mid_t, mid_w, mid_f

    # -- resampling ---------------------------------------------------------------------------
    def _produce(self, final):
        mt = self._mid_t
        if len(mt) < 4:
            return _empty()
        if self._n_hi is None:
            self._n_hi = int(math.ceil(mt[1] * self.fs_hi))
            self._n_start = self._n_hi              # the FIR warms up over FIR_TAPS samples
        # fine samples inside [mt[1], mt[-2]] have both Catmull-Rom neighbours
        t_end = mt[-1] if final else mt[-2]
        n_last = int(math.floor(t_end * self.fs_hi))
        if n_last < self._n_hi:
            return _empty()
        t, y, flags, self._x_hist, self._flag_hist = _jit(_resample)(
            mt, self._mid_w, self._mid_f, self._n_hi, n_last, final, self.fs_hi, self.taps,
            self._x_hist, self._flag_hist, self.delay, self._n_start + FIR_TAPS)
        self._n_hi = n_last + 1
        # keep the last few intervals for the interpolation stencil
        keep_from = max(0, int(np.searchsorted(mt, self._n_hi / self.fs_hi, side='right')) - 3)
        if keep_from > 0:
            self._mid_t = mt[keep_from:]
            self._mid_w = self._mid_w[keep_from:]
            self._mid_f = self._mid_f[keep_from:]
        return t, y, flags


def _intervals(edges, last_edge, last_dt, last_short, tooth, pitches):
    """Compiled: the tooth intervals that end at ``edges`` (the first starts at
    ``last_edge``), with dropouts and extra edges resolved against the reference interval
    (the last single-pitch interval).  An interval more than GAP_FACTOR times the reference
    lost round(dt / ref) - 1 edges, up to MAX_MISSING (flagged FLAG_DROPOUT, the tooth count
    advanced), more is a loss of signal (FLAG_NO_SIGNAL, the reference re-learnt).  One
    shorter than ref / GAP_FACTOR ends at an extra edge (a double trigger, a spike on the
    pickup): it is flagged FLAG_DROPOUT, does not advance the tooth count, reads the
    reference speed, and the interval after it is measured from the edge before it (flagged
    as well), so the reference is not learnt from the split pitch.  Nor is it learnt from
    an interval more than LEARN_FACTOR from it (a pitch split nearer its end: the speed
    cannot change so much from one tooth to the next), which is read as it is; where such an
    interval and the short one after it make one pitch (the extra edge between them), both
    are flagged and read that pitch's speed.  ``last_short``: the
    length of such an interval left open at the end of the previous edges (NaN: none).
    Returns (mid-times, speeds, flags, index of the last tooth, new reference interval or NaN,
    open short interval or NaN, edges lost, extra edges)."""
    n = len(edges)
    z = len(pitches)
    dt = np.empty(n)
    dt[0] = edges[0] - last_edge
    for i in range(1, n):
        dt[i] = edges[i] - edges[i - 1]
    mid_t = np.empty(n)
    mid_w = np.empty(n)
    flag = np.zeros(n, dtype=np.int64)
    lost = 0
    extra = 0
    r = last_dt                     # the reference interval (NaN: none yet)
    short = last_short              # an open interval that ended at an extra edge
    start = tooth
    odd = False                     # this interval was read as it is and not learnt from
    for k in range(n):
        t0 = edges[k - 1] if k > 0 else last_edge
        d = dt[k]
        after_odd, odd = odd, False
        split = short == short      # not NaN: this interval completes a split pitch
        if split:
            t0 -= short
            d += short
            flag[k] = FLAG_DROPOUT
            short = np.nan
        steps = 1
        if d > GAP_FACTOR * r:                        # NaN compares False
            q = round(d / r)                          # half to even, as Python's
            if q > MAX_MISSING + 1:
                flag[k] = FLAG_NO_SIGNAL
                r = np.nan                            # re-learn the speed after a gap
            else:
                flag[k] = FLAG_DROPOUT
                steps = q
                r = d / q
                lost += q - 1
        elif d < r / GAP_FACTOR:
            flag[k] = FLAG_DROPOUT
            extra += 1
            whole = dt[k - 1] + d if after_odd else 0.0
            if r / LEARN_FACTOR <= whole <= LEARN_FACTOR * r:
                # the extra edge began this interval: the one before it, read as it was and
                # not learnt from, and this one are the pitch it split
                flag[k - 1] = FLAG_DROPOUT
                mid_t[k - 1] = (edges[k - 2] if k > 1 else last_edge) + 0.5 * whole
                mid_w[k - 1] = pitches[(start - 1) % z] / whole
                mid_t[k] = t0 + 0.5 * d
                mid_w[k] = mid_w[k - 1]
                continue
            short = d                                 # an extra edge ends this interval
            mid_t[k] = t0 + 0.5 * d
            mid_w[k] = pitches[start % z] / r
            continue
        elif not split and (r != r or r / LEARN_FACTOR <= d <= LEARN_FACTOR * r):
            r = d
        elif not split:     # this far from r: read as it is, not learnt from
            odd = True
        if steps == 1:
            angle = pitches[start % z]
        else:
            angle = 0.0                           # numpy's sum: first + (0 + rest)
            for s in range(1, steps):
                angle += pitches[(start + s) % z]
            angle = pitches[start % z] + angle
        mid_t[k] = t0 + 0.5 * d
        mid_w[k] = angle / d
        start += steps
    return mid_t, mid_w, flag, start, r, short, lost, extra


def _resample(mt, mw, mf, n_first, n_last, final, fs_hi, taps, x_hist, f_hist, delay,
              n_valid):
    """Compiled: Catmull-Rom resampling of the interval speeds onto the fine samples
    ``n_first .. n_last`` (index n at n / fs_hi), flags of the intervals a sample interpolates
    between, no signal -> 0 into the filter; the FIR and the running OR of the flags over its
    reach evaluated at the samples the decimation keeps (n - delay a multiple of OVERSAMPLE,
    n >= n_valid).  Returns (t, omega, flags, new input history, new flag history)."""
    nm = len(mt)
    nt = len(taps)
    nh = nt - 1
    count = n_last - n_first + 1
    x = np.empty(nh + count)
    fl = np.empty(nh + count, dtype=np.int64)
    for i in range(nh):
        x[i] = x_hist[i]
        fl[i] = f_hist[i]
    lo = 0 if final else 1
    p = 0
    flagged = False
    for i in range(nh):
        if f_hist[i] != 0:
            flagged = True
    big = 1.7976931348623157e308                  # np.nan_to_num's bounds
    for i in range(count):
        tf = (n_first + i) / fs_hi
        while p < nm and mt[p] <= tf:
            p += 1
        j = min(max(p - 1, lo), nm - 2)
        j0 = max(j - 1, 0)
        j2 = min(j + 1, nm - 1)
        j3 = min(j + 2, nm - 1)
        h = mt[j2] - mt[j]
        if not h > 0:
            h = 1.0
        d1 = mt[j2] - mt[j0]
        d2 = mt[j3] - mt[j]
        m1 = (mw[j2] - mw[j0]) / (d1 if d1 > 0 else 1.0)
        m2 = (mw[j3] - mw[j]) / (d2 if d2 > 0 else 1.0)
        s = min(max((tf - mt[j]) / h, 0.0), 1.0)
        s2 = s * s
        s3 = s * s * s
        w = ((2 * s3 - 3 * s2 + 1) * mw[j] + (s3 - 2 * s2 + s) * h * m1
             + (-2 * s3 + 3 * s2) * mw[j2] + (s3 - s2) * h * m2)
        if (mf[j] & FLAG_NO_SIGNAL) != 0 or math.isnan(w):
            w = 0.0                               # no signal: zeros into the filter
        elif w > big:
            w = big
        elif w < -big:
            w = -big
        x[nh + i] = w
        fi = mf[j] | mf[min(j + 1, nm - 1)]
        fl[nh + i] = fi
        if fi != 0:
            flagged = True
    # the kept samples: n - delay = 0 mod OVERSAMPLE and n >= n_valid
    first = max(n_first, n_valid)
    first += (delay - first) % OVERSAMPLE
    n_out = 0 if first > n_last else (n_last - first) // OVERSAMPLE + 1
    t_out = np.empty(n_out)
    y_out = np.empty(n_out)
    f_out = np.empty(n_out, dtype=np.int64)
    mask = FLAG_DROPOUT | FLAG_NO_SIGNAL | FLAG_BAD_INPUT
    n4 = nt - nt % 4
    for k in range(n_out):
        nn = first + k * OVERSAMPLE
        c = nh + nn - n_first                 # position of sample nn in x
        a0 = a1 = a2 = a3 = 0.0               # four partial sums: no serial add chain
        for q in range(0, n4, 4):
            a0 += taps[q] * x[c - q]
            a1 += taps[q + 1] * x[c - q - 1]
            a2 += taps[q + 2] * x[c - q - 2]
            a3 += taps[q + 3] * x[c - q - 3]
        for q in range(n4, nt):
            a0 += taps[q] * x[c - q]
        f = 0
        if flagged:
            for q in range(nt):
                f |= fl[c - q]
        t_out[k] = (nn - delay) / fs_hi
        y_out[k] = (a0 + a1) + (a2 + a3)
        f_out[k] = f & mask
    x_new = np.empty(nh)
    f_new = np.empty(nh, dtype=np.int64)
    for i in range(nh):
        x_new[i] = x[count + i]
        f_new[i] = fl[count + i]
    return t_out, y_out, f_out, x_new, f_new


def _empty():
    return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)


WHEEL_BAND = 0.25        # orders up to this fraction of the teeth (gain 0.85 there, 0.69 at 0.5)


def order_gain(orders, teeth):
    """Gain of the chain's speed for engine order k on a ``teeth``-tooth wheel, the exact
    response at nu = k / z (cycles per tooth): the speed of a tooth interval is its mean over
    one pitch, sinc(nu), and the Catmull-Rom resampling between the interval mid-points is the
    kernel's Fourier transform H(nu) (1 - 2e-5 at nu = 1/30, 0.998 at 0.1, 0.939 at 0.25).
    Together 0.18 % for the 2nd order on 60 teeth, 1.8 % for the 6th, 15.5 % for the 2nd on 8
    teeth (measured through the chain to 0.01 %)."""
    nu = np.abs(np.asarray(orders, dtype=float)) / float(teeth)
    x = np.linspace(0.0, 2.0, 4001)
    kern = np.where(x < 1.0, 1.5 * x ** 3 - 2.5 * x ** 2 + 1.0,
                    -0.5 * x ** 3 + 2.5 * x ** 2 - 4.0 * x + 2.0)
    h = 2.0 * np.trapezoid(kern[None, :] * np.cos(2.0 * math.pi * nu.reshape(-1, 1) * x[None, :]),
                           x, axis=1)
    return (np.sinc(nu.ravel()) * h).reshape(nu.shape)


def wheel_corrected(amplitude, orders, teeth):
    """Order amplitudes (n, n_orders) of a speed from a ``teeth``-tooth wheel divided by
    :func:`order_gain`; NaN for an order above WHEEL_BAND * teeth (the wheel samples the speed
    ``teeth`` times a revolution: such an order is mostly lost, at z / 2 aliased)."""
    orders = np.asarray(orders, dtype=float)
    amplitude = np.asarray(amplitude, dtype=float)
    inside = orders <= WHEEL_BAND * teeth
    return np.where(inside[None, :], amplitude / np.where(inside, order_gain(orders, teeth),
                                                          1.0)[None, :], np.nan)


def wheel_notes(orders, teeth, name='the wheel'):
    """The user's notes on the orders :func:`wheel_corrected` gives no value."""
    return [f'note: order {k:g} is above {WHEEL_BAND * teeth:g}, a quarter of the {teeth} teeth '
            f'of {name} (a wheel samples the speed once a tooth: '
            f'{100 * (1 - float(order_gain(k, teeth))):.0f} % of the order lost, at '
            f'{teeth / 2:g} aliased): no value (nan)'
            for k in orders if k > WHEEL_BAND * teeth]


def reconstruct_speed(edges, teeth, fs=2000.0, bandwidth=800.0, pitches=None, tooth0=0,
                      strict=True):
    """Offline: tooth-edge times [s] -> (t, omega [rad/s], flags) at ``fs``."""
    edges = np.asarray(edges, dtype=float)
    if edges.size < 8:
        raise SignalError(f'edge times: {edges.size} edges; need at least 8')
    if np.all(np.isfinite(edges)):
        check_grid(edges, (edges[-1] - edges[0]) * fs, 'edge times')
    chan = TachoChannel(teeth, fs, bandwidth, pitches, tooth0, strict=strict)
    parts = [chan.push(edges), chan.flush()]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))


def calibrate_pitches(edges, teeth, tooth0=0):
    """Tooth-interval angles [rad] from a steady-speed record by synchronous averaging.

    dt_k * (mean speed of the revolution around k) estimates pitch_k; averaged per tooth over
    all revolutions and normalised to 2 pi.  The record must be free of dropouts and should
    carry little torsional vibration (coast-down, motoring, spin rig): a vibration synchronous
    with the wheel cannot be told from a tooth error.
    """
    edges = np.asarray(edges, dtype=float)
    z = int(teeth)
    if edges.size < 3 * z + 1:
        raise SignalError(f'calibration: {edges.size} edges cover fewer than 3 revolutions of '
                          f'a {z}-tooth wheel')
    dt = np.diff(edges)
    if np.any(dt <= 0) or not np.all(np.isfinite(dt)):
        raise SignalError('calibration: edge times must be finite and increasing')
    med = np.median(dt)
    if np.any(dt > GAP_FACTOR * med) or np.any(dt < med / GAP_FACTOR):
        raise SignalError('calibration: the record has dropouts or is not at steady speed')
    n_rev = len(dt) // z
    dt = dt[:n_rev * z].reshape(n_rev, z)
    rev_time = dt.sum(axis=1, keepdims=True)
    est = dt / rev_time * 2.0 * math.pi           # pitch estimate per interval
    pitch = est.mean(axis=0)
    pitch *= 2.0 * math.pi / pitch.sum()
    return np.roll(pitch, tooth0)

"""Speed reconstruction like the SCADAS tacho channel: tooth edges -> 2 kHz speed.

Chain, per channel::

    edges t_k --> speed per tooth interval  w_k = pitch_k / (t_{k+1} - t_k)  at the interval's
              --> cubic (Catmull-Rom) resampling of w_k onto a fine grid (4 fs)        mid-time
              --> anti-alias low-pass (linear-phase FIR, -6 dB at the bandwidth, 800 Hz)
              --> decimation to fs (2000 Hz); the FIR delay is compensated in the time stamps

``pitch_k`` is the nominal 2 pi / z or, after :func:`calibrate_pitches`, each tooth's measured
angle.  A missing edge shows as an interval about twice its neighbours: it is counted (the
tooth index stays aligned) and flagged, never bridged silently; a gap without edges (pickup
below its minimum speed) is flagged as well.  Flags per output sample: bit 0 dropout (missing
edge), bit 1 no signal (gap), bit 2 bad input (edge out of order, dropped); the trackers add
bit 3, speed below the minimum.

The same :class:`TachoChannel` works offline (push everything, then :meth:`flush`) and
streaming (push edges as they come; constant memory).
"""
import math

import numpy as np
from scipy.signal import firwin, lfilter

from ..errors import SignalError

FLAG_DROPOUT = 1
FLAG_NO_SIGNAL = 2
FLAG_BAD_INPUT = 4
FLAG_BELOW_MIN = 8      # set by the trackers: speed below the pickup / tracking minimum

OVERSAMPLE = 4
FIR_TAPS = 97
GAP_FACTOR = 1.5          # an interval this much longer than the previous one lost edges
MAX_MISSING = 4           # longer holes are a loss of signal, not counted dropouts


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
        pitches = np.asarray(pitches, dtype=float)
        if pitches.shape != (self.z,) or np.any(pitches <= 0) or \
                abs(pitches.sum() - 2.0 * math.pi) > 1e-6:
            raise SignalError(f'pitches: need {self.z} positive tooth angles summing to 2 pi')
        self.pitches = pitches
        self.taps = firwin(FIR_TAPS, bandwidth, fs=self.fs_hi, window=('kaiser', 8.0))
        self.delay = (FIR_TAPS - 1) // 2                 # fine samples
        self._zi = np.zeros(FIR_TAPS - 1)
        self._zf = np.zeros(FIR_TAPS - 1)
        self._tooth = tooth0 - 1                           # index of the last edge
        self._last_edge = None
        self._last_dt = None
        self._mid_t = []                                   # pending interval mid-times
        self._mid_w = []
        self._mid_f = []
        self._n_hi = None                                  # next fine-grid index to produce
        self._n_start = None
        self._flag_hist = np.zeros(FIR_TAPS - 1, dtype=np.int64)
        self.edges_seen = 0
        self.dropouts = 0
        self.bad_edges = 0

    # -- input ------------------------------------------------------------------------------
    def push(self, edges):
        """Add tooth-edge times [s]; return the new output (t, omega, flags)."""
        edges = np.asarray(edges, dtype=float).ravel()
        if edges.size and not np.all(np.isfinite(edges)):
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
        full = np.concatenate([[prev], edges])
        ok = np.diff(full) > 0
        if not np.all(ok):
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
            if self._mid_f:
                self._mid_f[-1] |= FLAG_BAD_INPUT
            return np.array(keep)
        return edges

    def _add_edges(self, edges):
        """Intervals from new edges (vectorised; the rare dropouts are resolved one by one)."""
        if not len(edges):
            return
        self.edges_seen += len(edges)
        if self._last_edge is None:
            self._last_edge = edges[0]
            self._tooth += 1
            edges = edges[1:]
            if not len(edges):
                return
        full = np.concatenate([[self._last_edge], edges])
        dt = np.diff(full)
        prev = np.concatenate([[self._last_dt if self._last_dt is not None else np.nan],
                               dt[:-1]])
        steps = np.ones(len(dt), dtype=np.int64)
        flag = np.zeros(len(dt), dtype=np.int64)
        ref = prev.copy()                # reference: the previous single-pitch interval
        done = -1
        for k in np.nonzero(dt > GAP_FACTOR * prev)[0]:       # NaN compares False
            if k <= done:
                continue
            m = k
            while m < len(dt):
                done = m
                if not dt[m] > GAP_FACTOR * ref[m]:
                    break                                     # back to normal
                n = int(round(dt[m] / ref[m]))
                if n > MAX_MISSING + 1:
                    flag[m], nxt = FLAG_NO_SIGNAL, np.nan     # re-learn the speed after a gap
                else:
                    flag[m], steps[m], nxt = FLAG_DROPOUT, n, dt[m] / n
                    self.dropouts += n - 1
                if m + 1 < len(dt):
                    ref[m + 1] = nxt
                m += 1
        first_tooth = self._tooth
        start = first_tooth + np.concatenate([[0], np.cumsum(steps)[:-1]])
        angle = self.pitches[start % self.z]
        for k in np.nonzero(steps > 1)[0]:
            angle[k] = np.sum(self.pitches[(start[k] + np.arange(steps[k])) % self.z])
        self._tooth = first_tooth + int(steps.sum())
        self._mid_t.extend((full[:-1] + 0.5 * dt).tolist())
        self._mid_w.extend((angle / dt).tolist())
        self._mid_f.extend(flag.tolist())
        self._last_edge = full[-1]
        last = len(dt) - 1
        if flag[last] == FLAG_NO_SIGNAL:
            self._last_dt = None
        else:
            self._last_dt = dt[last] / steps[last]

    # -- resampling ---------------------------------------------------------------------------
    def _produce(self, final):
        mt = np.asarray(self._mid_t)
        if len(mt) < 4:
            return _empty()
        mw = np.asarray(self._mid_w)
        mf = np.asarray(self._mid_f, dtype=np.int64)
        if self._n_hi is None:
            self._n_hi = int(math.ceil(mt[1] * self.fs_hi))
            self._n_start = self._n_hi              # the FIR warms up over FIR_TAPS samples
        # fine samples inside [mt[1], mt[-2]] have both Catmull-Rom neighbours
        t_end = mt[-1] if final else mt[-2]
        n_last = int(math.floor(t_end * self.fs_hi))
        if n_last < self._n_hi:
            return _empty()
        n = np.arange(self._n_hi, n_last + 1)
        tf = n / self.fs_hi
        j = np.clip(np.searchsorted(mt, tf, side='right') - 1, 1 if not final else 0,
                    len(mt) - 2)
        w_fine = _catmull_rom(mt, mw, j, tf)
        # a sample is tainted by the flags of the intervals it interpolates between
        f_fine = mf[j] | mf[np.minimum(j + 1, len(mf) - 1)]
        gap = (mf[j] & FLAG_NO_SIGNAL) != 0
        w_fine = np.where(gap, np.nan, w_fine)
        self._n_hi = n_last + 1
        y, self._zi = lfilter(self.taps, 1.0, np.nan_to_num(w_fine), zi=self._zi)
        flags = self._or_flags(f_fine)
        keep = (((n - self.delay) % OVERSAMPLE) == 0) & (n >= self._n_start + FIR_TAPS)
        self._trim(mt)
        return (n[keep] - self.delay) / self.fs_hi, y[keep], flags[keep]

    def _or_flags(self, f_fine):
        """Running OR of the flags over the FIR's reach (the last FIR_TAPS fine samples)."""
        span = FIR_TAPS
        full = np.concatenate([self._flag_hist, f_fine])
        out = np.zeros(len(f_fine), dtype=np.int64)
        for bit in (FLAG_DROPOUT, FLAG_NO_SIGNAL, FLAG_BAD_INPUT):
            c = np.concatenate([[0], np.cumsum((full & bit) != 0)])
            cnt = c[span:] - c[:-span]
            out |= np.where(cnt[-len(f_fine):] > 0, bit, 0)
        self._flag_hist = full[-(span - 1):]
        return out

    def _trim(self, mt):
        # keep the last few intervals for the interpolation stencil
        keep_from = max(0, np.searchsorted(mt, self._n_hi / self.fs_hi, side='right') - 3)
        if keep_from > 0:
            del self._mid_t[:keep_from]
            del self._mid_w[:keep_from]
            del self._mid_f[:keep_from]


def _catmull_rom(x, y, j, xq):
    """Cubic Hermite interpolation with finite-difference (non-uniform) slopes on [x_j, x_j+1]."""
    n = len(x)
    j0 = np.maximum(j - 1, 0)
    j2 = np.minimum(j + 1, n - 1)
    j3 = np.minimum(j + 2, n - 1)
    h = x[j2] - x[j]
    h = np.where(h > 0, h, 1.0)
    m1 = (y[j2] - y[j0]) / np.where(x[j2] - x[j0] > 0, x[j2] - x[j0], 1.0)
    m2 = (y[j3] - y[j]) / np.where(x[j3] - x[j] > 0, x[j3] - x[j], 1.0)
    s = np.clip((xq - x[j]) / h, 0.0, 1.0)
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y[j] + (s3 - 2 * s2 + s) * h * m1
            + (-2 * s3 + 3 * s2) * y[j2] + (s3 - s2) * h * m2)


def _empty():
    return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)


def reconstruct_speed(edges, teeth, fs=2000.0, bandwidth=800.0, pitches=None, tooth0=0,
                      strict=True):
    """Offline: tooth-edge times [s] -> (t, omega [rad/s], flags) at ``fs``."""
    edges = np.asarray(edges, dtype=float)
    if edges.size < 8:
        raise SignalError(f'edge times: {edges.size} edges; need at least 8')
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

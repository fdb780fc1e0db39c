"""Compiled core of :class:`dmf_cpva_ros.tracking.streaming.StreamingTracker` (numba,
``cache=True``).

Imported at the first push, not with :mod:`dmf_cpva_ros.tracking`, so that a node's start-up
(and ``--help``) does not load numba.  The functions mutate the tracker's state arrays:

:func:`ingest` takes a batch sample by sample: the input handling of
:func:`dmf_cpva_ros.tracking.sanitize` (a time stamp that does not increase is dropped and the
next kept sample flagged; a non-finite speed is held at the previous good value and flagged),
the minimum-speed and gap flags, the trapezoidal angle of the reference, the 7-point
derivative (delayed by 3 samples) and, per acceleration sample, the running trapezoid sums
``P[q, j] = sum_{i < j} (g_i + g_{i+1}) / 2 (th_{i+1} - th_i)`` of ``g = a e^{-i f_q th}``.

:func:`estimates` forms every estimate due (one per ``hop``): the window integral
``int_{th_s}^{th_1} a e^{-i k th} dth`` is ``P[i1] - P[i0 + 1]`` plus the first, partial
interval (interpolated), so each estimate costs O(1) plus the window's max / min for the
overall level; then it trims what no later window can reach.  :func:`band_limit` corrects
the estimates for the derivative's gain (NaN above the band), as the offline trackers do.

State: ``si`` = [raw samples held (<= 6 between batches), first live slot, end slot, next
estimate time set]; ``sf`` = [next estimate time, last reference speed].
"""
import math

import numba as nb
import numpy as np

from ..measure.tacho import FLAG_BAD_INPUT, FLAG_BELOW_MIN, FLAG_NO_SIGNAL
from ..units import RAD_S_TO_RPM


@nb.njit(cache=True)
def ingest(t, w, r, f, raw, raw_f, si, sf, buf, bf, P, g_last, freqs, d7, min_speed, gap):
    """Append a batch; returns the number of samples kept."""
    n = t.shape[0]
    nf = freqs.shape[0]
    nr = si[0]
    lo = si[1]
    hi = si[2]
    last_t = raw[0, nr - 1] if nr > 0 else -np.inf
    fill = raw[1, nr - 1] if nr > 0 else np.nan
    pending = False
    kept = 0
    for i in range(n):
        ti = t[i]
        if not (ti > last_t and ti < np.inf):
            pending = True                      # dropped: NaN, duplicate or reversed stamp
            continue
        last_t = ti
        fi = f[i]
        if pending:
            fi |= FLAG_BAD_INPUT
            pending = False
        wi = w[i]
        ri = r[i]
        if math.isfinite(wi) and math.isfinite(ri):
            fill = wi
        else:
            fi |= FLAG_BAD_INPUT
            wi = fill if math.isfinite(fill) else 0.0
            ri = wi
        if ri < min_speed:
            fi |= FLAG_BELOW_MIN
        if nr > 0:
            dt = ti - raw[0, nr - 1]
            if dt > gap:
                fi |= FLAG_NO_SIGNAL
            th = raw[2, nr - 1] + 0.5 * (ri + sf[1]) * dt
        else:
            th = 0.0
        sf[1] = ri
        raw[0, nr] = ti
        raw[1, nr] = wi
        raw[2, nr] = th
        raw_f[nr] = fi
        nr += 1
        kept += 1
        if nr == 7:
            a = 0.0
            fl = 0
            for j in range(7):
                a += d7[j] * raw[1, j]
                fl |= raw_f[j]
            tc = raw[0, 3]
            thc = raw[2, 3]
            buf[0, hi] = tc
            buf[1, hi] = a
            buf[2, hi] = thc
            bf[hi] = fl
            if hi > lo:
                h = 0.5 * (thc - buf[2, hi - 1])
                for q in range(nf):
                    g = a * np.exp(-1j * freqs[q] * thc)
                    P[q, hi] = P[q, hi - 1] + (g_last[q] + g) * h
                    g_last[q] = g
            else:
                for q in range(nf):
                    P[q, hi] = 0.0
                    g_last[q] = a * np.exp(-1j * freqs[q] * thc)
            hi += 1
            for j in range(6):
                raw[0, j] = raw[0, j + 1]
                raw[1, j] = raw[1, j + 1]
                raw[2, j] = raw[2, j + 1]
                raw_f[j] = raw_f[j + 1]
            nr = 6
    si[0] = nr
    si[2] = hi
    return kept


@nb.njit(cache=True)
def estimates(si, sf, buf, bf, P, freqs, nk, hann, d, window, hop, cap):
    """Every estimate due; returns (t, rpm, amplitude (n, nk), flags, overall).  Then trims."""
    lo = si[1]
    hi = si[2]
    nf = freqs.shape[0]
    count = 0
    nmax = 0
    if hi - lo >= 8:
        if si[3] == 0:
            sf[0] = buf[0, lo]
            si[3] = 1
        t_last = buf[0, hi - 1]
        if sf[0] <= t_last:
            nmax = int((t_last - sf[0]) / hop) + 3
    o_t = np.empty(nmax)
    o_rpm = np.empty(nmax)
    o_amp = np.empty((nmax, nk))
    o_f = np.zeros(nmax, dtype=np.int64)
    o_ov = np.empty(nmax)
    if nmax > 0:
        at = buf[0, lo:hi]
        ath = buf[2, lo:hi]
        integral = np.empty(nf, dtype=np.complex128)
        nxt = sf[0]
        t_last = buf[0, hi - 1]
        while nxt <= t_last and count < nmax:
            i1 = np.searchsorted(at, nxt, side='right') - 1 + lo
            th_s = buf[2, i1] - window
            if th_s >= buf[2, lo] and i1 > lo:
                i0 = np.searchsorted(ath, th_s, side='right') - 1 + lo
                if i0 >= i1:
                    i0 = i1 - 1
                if i0 < lo:
                    i0 = lo
                th0 = buf[2, i0]
                th1 = buf[2, i0 + 1]
                frac = (th_s - th0) / (th1 - th0) if th1 > th0 else 0.0
                a0 = buf[1, i0] + frac * (buf[1, i0 + 1] - buf[1, i0])
                t0 = buf[0, i0] + frac * (buf[0, i0 + 1] - buf[0, i0])
                a1 = buf[1, i0 + 1]
                h = 0.5 * (th1 - th_s)
                for q in range(nf):
                    integral[q] = ((a0 * np.exp(-1j * freqs[q] * th_s)
                                    + a1 * np.exp(-1j * freqs[q] * th1)) * h
                                   + P[q, i1] - P[q, i0 + 1])
                if hann:
                    rot = np.exp(1j * d * th_s)
                    for k in range(nk):
                        v = integral[k] - 0.5 * (integral[nk + k] * np.conj(rot)
                                                 + integral[2 * nk + k] * rot)
                        o_amp[count, k] = 2.0 * abs(v) / window
                else:
                    for k in range(nk):
                        o_amp[count, k] = 2.0 * abs(integral[k]) / window
                amax = -np.inf
                amin = np.inf
                fl = 0
                for j in range(i0, i1 + 1):
                    v = buf[1, j]
                    if v > amax:
                        amax = v
                    if v < amin:
                        amin = v
                    fl |= bf[j]
                t1 = buf[0, i1]
                o_t[count] = 0.5 * (t0 + t1)
                o_rpm[count] = window / (t1 - t0) * RAD_S_TO_RPM
                o_f[count] = fl
                o_ov[count] = 0.5 * (amax - amin)
                count += 1
            nxt += hop
        sf[0] = nxt
    # keep what the next window can reach, bounded by the capacity
    if hi - lo > 2:
        th_need = buf[2, hi - 1] - window * 1.05
        cut = np.searchsorted(buf[2, lo:hi], th_need) - 2
        if cut < 0:
            cut = 0
        if hi - lo - cap > cut:
            cut = hi - lo - cap
        si[1] = lo + cut
    return o_t[:count], o_rpm[:count], o_amp[:count], o_f[:count], o_ov[:count]


@nb.njit(cache=True)
def band_limit(o_rpm, o_amp, freqs, fs, max_hz):
    """In place, as :func:`..core.band_limited`: each order's amplitude divided by the 7-point
    derivative's gain at its frequency k rpm / 60, NaN above ``max_hz`` (0.1 % margin) or
    where the speed is not known (the same formula, compiled: numpy's calls on a batch's few
    estimates cost more than the tracking)."""
    for i in range(o_amp.shape[0]):
        for k in range(o_amp.shape[1]):
            f = abs(o_rpm[i]) / 60.0 * freqs[k]
            if not f <= max_hz * 1.001:
                o_amp[i, k] = np.nan
                continue
            x = 2.0 * math.pi * f / fs
            if abs(x) >= 1e-8:
                o_amp[i, k] *= 30.0 * x / (45.0 * math.sin(x) - 9.0 * math.sin(2.0 * x)
                                           + math.sin(3.0 * x))


@nb.njit(cache=True)
def push(t, w, r, f, raw, raw_f, si, sf, buf, bf, P, g_last, freqs, par):
    """:func:`ingest`, :func:`estimates` and :func:`band_limit` in one call (one dispatch per
    batch).  ``par`` = [min_speed, gap, d, window, hop, cap, hann, nk, d7[0..6], fs,
    max_hz]."""
    kept = ingest(t, w, r, f, raw, raw_f, si, sf, buf, bf, P, g_last, freqs, par[8:15],
                  par[0], par[1])
    o_t, o_rpm, o_amp, o_f, o_ov = estimates(si, sf, buf, bf, P, freqs, int(par[7]),
                                             par[6] != 0.0, par[2], par[3], par[4],
                                             int(par[5]))
    band_limit(o_rpm, o_amp, freqs, par[15], par[16])
    return kept, o_t, o_rpm, o_amp, o_f, o_ov



@nb.njit(cache=True)
def pair_rows(a_t, a_rpm, a_amp, a_f, a_ov, b_amp, b_f, b_ov, g8, g10, out):
    """The rows of :class:`DualTracker` for two channels whose estimates coincide (estimate
    i of both at the same window time): ``out[i]`` = t, rpm, flags (either channel's),
    overall J8, overall J10, then per order A_J8, A_J10 (divided by ``g8`` / ``g10``: 1
    without a wheel, its gain or NaN above its band) and the attenuation 100 (1 - A_J10 /
    A_J8), NaN where A_J8 is not positive.  One call per batch, in place of a dozen numpy
    calls, which cost some 0.1 ms a batch when the node runs paced."""
    n, nk = a_amp.shape
    for i in range(n):
        out[i, 0] = a_t[i]
        out[i, 1] = a_rpm[i]
        out[i, 2] = a_f[i] | b_f[i]
        out[i, 3] = a_ov[i]
        out[i, 4] = b_ov[i]
        for k in range(nk):
            x8 = a_amp[i, k] / g8[k]
            x10 = b_amp[i, k] / g10[k]
            out[i, 5 + 3 * k] = x8
            out[i, 6 + 3 * k] = x10
            out[i, 7 + 3 * k] = 100.0 * (1.0 - x10 / x8) if x8 > 0.0 else np.nan

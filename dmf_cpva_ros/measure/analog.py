"""Analog pickup / tacho voltage -> tooth-edge times, and the teeth per revolution.

A Schmitt trigger: an edge is a rising passage through ``level`` that is confirmed by the
signal reaching ``level + hysteresis / 2`` after it was last below ``level - hysteresis / 2``
(noise around the level gives one edge, not a burst).  The edge time is the last rising
crossing of ``level`` itself before the confirmation, to sub-sample accuracy: the root of the
cubic through the four samples around it (``interpolation='cubic'``, the default), or of the
straight line through the two that bracket it (``'linear'``).  At 3500 rpm a 133-tooth wheel
gives 6.6 samples per tooth at 51.2 kHz; on the test run-up (docs/measurement_formats.md) the
cubic root halves the 2nd-order error of the linear one (p95 1.7 % -> 0.76 %).

Defaults from the signal's range (robust percentiles 0.5 / 99.5 %): level at the middle,
hysteresis 20 % of the range.

The teeth per revolution: given, or estimated from a once-per-revolution gap (missing teeth,
e.g. a 60-2 wheel: one interval 3 pitches long every 58 edges) or from a known mean speed
(:func:`teeth_from_speed`); otherwise the caller refuses and asks for ``--teeth``.
"""
import math

import numpy as np

from ..errors import SignalError

AUTO_HYSTERESIS = 0.2       # fraction of the signal range
MIN_EDGES = 8


def trigger_settings(v, level=None, hysteresis=None):
    """(level, hysteresis) in the signal's units: given values checked, missing ones from the
    signal's robust range."""
    v = np.asarray(v, dtype=float)
    finite = v[np.isfinite(v)]
    if finite.size < 2:
        raise SignalError('analog signal: fewer than 2 finite samples')
    lo, hi = np.percentile(finite, [0.5, 99.5])
    span = hi - lo
    if level is None:
        level = 0.5 * (lo + hi)
    if hysteresis is None:
        hysteresis = AUTO_HYSTERESIS * span
    if not math.isfinite(level):
        raise SignalError(f'trigger level {level!r}: expected a finite number')
    if not (math.isfinite(hysteresis) and hysteresis >= 0):
        raise SignalError(f'hysteresis {hysteresis!r}: expected a number >= 0')
    return float(level), float(hysteresis)


def crossing_fraction(v, j, level, interpolation='cubic'):
    """Where between samples j - 1 and j (fraction 0..1) the signal crosses ``level``:
    linear, or the root of the cubic through samples j - 2 .. j + 1 (Lagrange; Newton from the
    linear estimate, kept only where it stays inside the interval and the cubic rises)."""
    v0, v1 = v[j - 1], v[j]
    s = (level - v0) / (v1 - v0)
    if interpolation == 'linear':
        return s
    n = len(v)
    vm = v[np.maximum(j - 2, 0)]
    vp = v[np.minimum(j + 1, n - 1)]
    # cubic on nodes -1, 0, 1, 2 (samples j-2, j-1, j, j+1) in the local coordinate s
    a0 = v0
    a1 = -vm / 3.0 - v0 / 2.0 + v1 - vp / 6.0
    a2 = vm / 2.0 - v0 + v1 / 2.0
    a3 = -vm / 6.0 + v0 / 2.0 - v1 / 2.0 + vp / 6.0
    x = s.copy()
    for _ in range(4):
        p = a0 + x * (a1 + x * (a2 + x * a3)) - level
        dp = a1 + x * (2.0 * a2 + 3.0 * x * a3)
        x = x - p / np.where(dp > 0, dp, np.inf)
    edge = (j < 2) | (j > n - 2)
    ok = np.isfinite(x) & (x >= 0.0) & (x <= 1.0) & ~edge
    return np.where(ok, x, s)


def find_edges(t, v, level=None, hysteresis=None, name='analog signal', unit='V',
               interpolation='cubic'):
    """Rising-edge times [s] of a sampled voltage; returns (edges, level, hysteresis).

    ``t`` sample times [s] (increasing), ``v`` the voltage.  Raises :class:`SignalError` when
    no edge passes the trigger (naming the level and the signal's range)."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(v, dtype=float)
    if t.shape != v.shape or t.ndim != 1:
        raise SignalError(f'{name}: time base and samples differ in length')
    level, hysteresis = trigger_settings(v, level, hysteresis)
    v = np.where(np.isfinite(v), v, level)          # a non-finite sample crosses nothing
    hi_th = level + 0.5 * hysteresis
    lo_th = level - 0.5 * hysteresis
    above = v >= hi_th
    below = v <= lo_th
    # the Schmitt state: +1 after the upper threshold, -1 after the lower one, held between
    state = np.zeros(len(v), dtype=np.int8)
    state[above] = 1
    state[below] = -1
    idx = np.where(state != 0, np.arange(len(v)), -1)
    np.maximum.accumulate(idx, out=idx)
    held = np.where(idx >= 0, state[np.maximum(idx, 0)], 0)
    # a trigger: the held state turns from -1 to +1 (starting high does not count)
    trig = np.nonzero((held[1:] == 1) & (held[:-1] == -1))[0] + 1
    # the last rising crossing of the level at or before each trigger sample
    cross = np.nonzero((v[:-1] < level) & (v[1:] >= level))[0] + 1
    if hysteresis == 0:
        trig = cross
    if not len(trig) or not len(cross):
        raise SignalError(f'{name}: no edges at trigger level {level:.6g} {unit} with '
                          f'hysteresis {hysteresis:.6g} {unit} (signal range '
                          f'{np.min(v):.6g} .. {np.max(v):.6g} {unit})')
    j = cross[np.maximum(np.searchsorted(cross, trig, side='right') - 1, 0)]
    j = np.unique(j)
    frac = crossing_fraction(v, j, level, interpolation)
    edges = t[j - 1] + frac * (t[j] - t[j - 1])
    if len(edges) < MIN_EDGES:
        raise SignalError(f'{name}: only {len(edges)} edges at trigger level {level:.6g} '
                          f'{unit} (hysteresis {hysteresis:.6g} {unit}); need at least '
                          f'{MIN_EDGES}')
    return edges, level, hysteresis


def gap_wheel(edges, min_revs=3):
    """A once-per-revolution gap in the edge intervals (missing teeth), or None.

    Returns (edges_per_rev, missing, first_gap_interval, gap_intervals) when for at least
    ``min_revs`` revolutions an interval about (missing + 1) times its neighbours comes every
    edges_per_rev intervals.  A dropped edge elsewhere (an interval about twice its
    neighbours, the revolution one edge short) does not hide the gap: at least 80 % of the
    gaps must follow each other at edges_per_rev, the others at up to 4 fewer (a record of a
    60-2 wheel with one dropped edge was taken as a plain wheel with a dropout a turn)."""
    dt = np.diff(np.asarray(edges, dtype=float))
    if len(dt) < 8:
        return None
    # ratio to the neighbours' mean: 1 on a plain wheel, missing + 1 at the gap
    nb = np.empty_like(dt)
    nb[1:-1] = 0.5 * (dt[:-2] + dt[2:])
    nb[0], nb[-1] = dt[1], dt[-2]
    ratio = dt / nb
    high = np.nonzero(ratio > 1.6)[0]
    if len(high) < min_revs:
        return None
    missing = int(round(float(np.median(ratio[high]))) - 1)
    if missing < 1:
        return None
    gaps = high[np.abs(ratio[high] - (missing + 1)) <= 0.3]
    if len(gaps) < min_revs:
        return None
    spacing = np.diff(gaps)
    per_rev = int(np.bincount(spacing).argmax())
    if per_rev < 4 or np.mean(spacing == per_rev) < 0.8 or \
            np.any((spacing > per_rev) | (spacing < per_rev - 4)):
        return None
    return per_rev, missing, int(gaps[0]), gaps


def fill_gaps(edges, edges_per_rev, missing, first, gaps=None):
    """The edges of a wheel with a gap, the missing teeth put in (the tacho chain sees a full
    wheel of edges_per_rev + missing teeth instead of a dropout every revolution) where the
    quintic through the three edges either side of the gap puts them: the time of each tooth
    position as a function of its index, so a speed that varies across the gap (the 2nd order)
    is followed.  Evenly spaced (the gap's mean speed), the fill put 0.6 / 1.1 / 2.4 % of a
    2nd order into the 3rd / 4th / 6th; a cubic through two either side 0.015 / 0.03 / 0.06 %;
    the quintic 0.001 / 0.01 / 0.001 %, as a full wheel (steady 1000 and 3000 rpm).  A gap
    near either end of the record, or where the quintic would not keep the edges in order, is
    filled evenly.  ``gaps``:
    the gap intervals (:func:`gap_wheel`), default every edges_per_rev-th from ``first``."""
    edges = np.asarray(edges, dtype=float)
    if gaps is None:
        gaps = np.arange(first, len(edges) - 1, edges_per_rev)
    gaps = np.asarray(gaps)
    frac = np.arange(1, missing + 1) / (missing + 1.0)
    extra = edges[gaps, None] + frac[None, :] * (edges[gaps + 1] - edges[gaps])[:, None]
    inner = (gaps >= 2) & (gaps + 3 < len(edges))
    if inner.any():
        g = gaps[inner]
        # tooth positions -2 .. 0 | 1 .. missing | missing + 1 .. missing + 3 (Lagrange)
        x = np.array([-2.0, -1.0, 0.0, missing + 1.0, missing + 2.0, missing + 3.0])
        y = np.stack([edges[g + k] for k in (-2, -1, 0, 1, 2, 3)], axis=1)
        q = np.arange(1, missing + 1, dtype=float)
        basis = np.ones((len(q), len(x)))
        for j in range(len(x)):
            for m in range(len(x)):
                if m != j:
                    basis[:, j] *= (q - x[m]) / (x[j] - x[m])
        fit = y @ basis.T
        seq = np.concatenate([edges[g, None], fit, edges[g + 1, None]], axis=1)
        ok = np.all(np.diff(seq, axis=1) > 0, axis=1)
        extra[np.nonzero(inner)[0][ok]] = fit[ok]
    return np.sort(np.concatenate([edges, extra.ravel()]))


def gap_filled(edges, teeth=None, name='tooth edges'):
    """Edges of a wheel with a once-per-revolution gap (:func:`gap_wheel`) with the missing
    teeth put in (:func:`fill_gaps`), whether the teeth were given or not.  Returns (edges,
    teeth or None, missing): without a gap the edges and ``teeth`` as given, ``missing`` 0.
    A given count must be the wheel's tooth positions, the missing ones included (60 for a
    60-2 wheel): the wheel's edges alone (58) are refused, as is a count the gap contradicts.
    (A 60-2 wheel with --teeth 60 had a dropout flagged every revolution, so every estimate;
    with --teeth 58 its speed came out 3.4 % high.)"""
    gap = gap_wheel(edges)
    if gap is None:
        return edges, teeth, 0
    per_rev, missing, first, gaps = gap
    z = per_rev + missing
    wheel = f'{z}-{missing} wheel ({per_rev} teeth, a gap of {missing} missing once a revolution)'
    if teeth is not None and teeth != z:
        hint = (f'give the tooth positions, the missing ones included: {z}' if teeth == per_rev
                else f'its teeth per revolution are {z}')
        raise SignalError(f'{name}: {teeth} teeth given, but the edges are those of a {wheel}; '
                          f'{hint}')
    return fill_gaps(edges, per_rev, missing, first, gaps), z, missing


def teeth_from_speed(edges, t_speed, omega):
    """Teeth per revolution from the edge rate and a known mean speed [rad/s] over the same
    time; refuses when the ratio is not close to an integer."""
    edges = np.asarray(edges, dtype=float)
    t_speed = np.asarray(t_speed, dtype=float)
    t0, t1 = max(edges[0], t_speed[0]), min(edges[-1], t_speed[-1])
    if not t1 > t0:
        raise SignalError('teeth estimate: the speed channel does not overlap the tacho')
    sel = (t_speed >= t0) & (t_speed <= t1)
    if sel.sum() < 2:
        raise SignalError('teeth estimate: fewer than 2 speed samples over the tacho record')
    ts = t_speed[sel]
    # tooth intervals over exactly the span of the speed samples (fractional edge index)
    index = np.arange(len(edges), dtype=float)
    n_edges = np.interp(ts[-1], edges, index) - np.interp(ts[0], edges, index)
    revs = np.trapezoid(omega[sel], ts) / (2.0 * math.pi)
    if not revs > 1:
        raise SignalError('teeth estimate: less than one revolution on the speed channel')
    z = n_edges / revs
    zr = int(round(z))
    if zr < 2 or abs(z - zr) > 0.02 * z + 0.5:
        raise SignalError(f'teeth estimate: {z:.2f} edges per revolution is not a whole '
                          f'number of teeth; give --teeth')
    return zr

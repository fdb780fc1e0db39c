"""What every figure of the package shares: one colour per shaft and damper (a damper reads the
same in the report, the study and the bag plots), lines broken where an estimate is flagged
(a line drawn through the clean ones only had bridged a dropout as if it were data), a log
axis where the amplitudes span a decade, tick labels without an offset (a steady 2000 rpm
had read ``1e-5+2e3``), and the order cut of ``dmf-cpva track``.  Pure: matplotlib axes in,
no pyplot state here."""
import numpy as np

# J8 (the primary) and J10 of each damper, in every figure
COLOURS = {'J8': 'tab:blue', 'dmf': 'tab:green', 'simple': 'tab:red', 'bifilar': 'black'}
# the series of an order cut, in order (J8 first: blue as everywhere)
CYCLE = ('tab:blue', 'tab:orange', 'tab:purple', 'tab:brown', 'tab:cyan', 'tab:olive',
         'tab:pink', 'tab:gray')
STEADY_RPM = 200.0        # a record whose clean speeds span less (and < 5 %) is steady


def gapped(y, ok):
    """``y`` as float with NaN where not ``ok``: a line drawn through it breaks there."""
    y = np.array(y, dtype=float)
    y[~np.asarray(ok, bool)] = np.nan
    return y


def spans_decade(*arrays):
    """The finite positive values of ``arrays`` span more than a factor 10."""
    v = np.concatenate([np.asarray(a, float).ravel() for a in arrays]) if arrays else []
    v = v[np.isfinite(v) & (v > 0)]
    return v.size > 1 and v.max() / v.min() > 10.0


def plain_ticks(ax):
    """No offset or scientific notation on a linear axis (``+2.9999e2`` over 300 rad/s^2)."""
    from matplotlib.ticker import ScalarFormatter
    for axis in (ax.xaxis, ax.yaxis):
        fmt = axis.get_major_formatter()
        if isinstance(fmt, ScalarFormatter):
            fmt.set_useOffset(False)
            fmt.set_scientific(False)


def is_steady(rpm, ok):
    """A steady record: its clean speeds (all of them when none is clean) span less than
    200 rpm and 5 % of their median; plotted against time (against rpm it is one column)."""
    rpm = np.asarray(rpm, float)
    fin = np.isfinite(rpm)
    basis = rpm[fin & ok] if np.any(fin & ok) else rpm[fin]
    return basis.size == 0 or \
        np.ptp(basis) < min(STEADY_RPM, 0.05 * max(float(np.median(basis)), 1.0))


def order_cut(ax, t, rpm, flags, series, title):
    """Order cut(s) on ``ax``: ``series`` [(label, amplitude)] against rpm (a run-up or a
    coast-down) or time (a steady record).  The axis is scaled to the clean estimates (to the
    flagged ones when none is clean, the title says so), logarithmic where they span a
    decade; flagged estimates are crosses in the series' colour, clipped into the axis."""
    t, rpm = np.asarray(t, float), np.asarray(rpm, float)
    flags = np.asarray(flags)
    ok = flags == 0
    steady = is_steady(rpm, ok)
    x = t if steady else rpm
    amps = [np.asarray(a, float) for _, a in series]
    clean = [a[ok & np.isfinite(a)] for a in amps]
    n_clean = int(ok.sum())
    ref = clean if n_clean else [a[np.isfinite(a)] for a in amps]
    log = spans_decade(*ref)
    vals = np.concatenate(ref) if ref else np.array([])
    pos = vals[vals > 0]
    if log:
        lo, hi = float(pos.min()) / 1.6, float(pos.max()) * 1.6
        clip = (lo * 1.1, hi / 1.1)
    elif vals.size and np.max(vals) > 0:
        lo, hi = 0.0, 1.15 * float(np.max(vals))
        clip = (0.0, hi / 1.15 * 1.1)
    else:
        lo = hi = clip = None
    for (label, _), amp, colour in zip(series, amps, CYCLE):
        ax.plot(x[ok], amp[ok], '.', ms=2, color=colour,
                label=f'{label} ({n_clean} clean estimates)')
    for (label, _), amp, colour in zip(series, amps, CYCLE):
        bad = ~ok & np.isfinite(amp)
        if bad.any():
            shown = np.clip(amp[bad], *clip) if clip else amp[bad]
            ax.plot(x[bad], shown, 'x', ms=4, color=colour, alpha=0.6,
                    label=f'flagged, {label} ({int(bad.sum())}; clipped to the axis)')
    if log:
        ax.set_yscale('log')
    if lo is not None:
        ax.set_ylim(lo, hi)
    clean_rpm = rpm[ok & np.isfinite(rpm)]
    if not clean_rpm.size:
        clean_rpm = rpm[np.isfinite(rpm)]
    if steady and clean_rpm.size:
        ax.set_xlabel(f'time [s] (steady, {float(np.median(clean_rpm)):.0f} rpm)')
    else:
        ax.set_xlabel('time [s]' if steady else 'speed [rpm]')
    ax.set_ylabel('order amplitude of the angular acceleration [rad/s$^2$]')
    if not n_clean and len(t):
        title = f'{title}\n(all {len(t)} estimates flagged: drawn as crosses)'
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, which='both')
    plain_ticks(ax)
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.16), ncol=2, fontsize=8,
              frameon=False)

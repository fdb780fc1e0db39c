"""Pickup + tacho emulation and the whole measurement chain against known order amplitudes."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.signal import firwin, lfilter

from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.measure.pickup import WheelSpec, edge_times, pickup_detects
from dmf_cpva_ros.measure.tacho import (
    FIR_TAPS,
    FLAG_BAD_INPUT,
    FLAG_DROPOUT,
    FLAG_NO_SIGNAL,
    GAP_FACTOR,
    MAX_MISSING,
    OVERSAMPLE,
    TachoChannel,
    calibrate_pitches,
    lowpass_taps,
    reconstruct_speed,
)
from dmf_cpva_ros.tracking import track

from signals import runup, steady

FINE = 20000.0


def chain(t, theta, omega, wheel, **kw):
    edges, tooth = edge_times(t, theta, omega, wheel)
    ts, ws, fl = reconstruct_speed(edges, wheel.teeth, pitches=kw.pop('pitches', None),
                                   tooth0=int(tooth[0]))
    return track(ts, ws, flags=fl, **kw), (edges, tooth, ts, ws, fl)


def test_edges_at_constant_speed_are_exact():
    W = 150.0
    t = np.linspace(0, 1.0, 20001)
    wheel = WheelSpec(teeth=60)
    edges, tooth = edge_times(t, W * t + 0.01, np.full_like(t, W), wheel)
    expect = (np.arange(1, len(edges) + 1) * 2 * math.pi / 60 - 0.01) / W
    np.testing.assert_allclose(edges, expect, atol=1e-12)
    np.testing.assert_array_equal(tooth, np.arange(1, len(edges) + 1) % 60)


def test_counter_clock_quantises_edge_times():
    t = np.linspace(0, 0.5, 10001)
    wheel = WheelSpec(teeth=133, clock_hz=1.0e6)
    edges, _ = edge_times(t, 200.0 * t, np.full_like(t, 200.0), wheel)
    ticks = edges * 1.0e6
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)


def test_no_edges_below_the_pickup_minimum_speed_with_hysteresis():
    """Speed ramps 0 -> 60 -> 0 rad/s: edges start above on_speed, stop below off_speed."""
    t = np.linspace(0, 4.0, 80001)
    omega = 60.0 * (1 - np.abs(t - 2.0) / 2.0)
    theta = np.concatenate([[0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))])
    wheel = WheelSpec(teeth=60, on_speed=15.0, off_speed=10.0)
    edges, _ = edge_times(t, theta, omega, wheel)
    w_at = np.interp(edges, t, omega)
    up = edges < 2.0
    assert w_at[up].min() >= 15.0 and w_at[up].min() < 15.5
    assert w_at[~up].min() < 10.5 and w_at[~up].min() >= 10.0


@pytest.mark.parametrize('teeth', [60, 133])
@pytest.mark.parametrize('rpm', [750, 2000, 3500])
def test_steady_speed_through_the_chain(teeth, rpm):
    """Shaft -> edges (20 MHz counter) -> 2 kHz speed (800 Hz) -> order 2 within 1 %."""
    t, theta, omega, truth = steady(rpm, 3.0, [(2, 1.0, 0.2), (4, 0.3, 0.0)], fs=FINE)
    res, (_, _, ts, _, fl) = chain(t, theta, omega, WheelSpec(teeth=teeth, clock_hz=20e6))
    assert np.all(np.diff(ts) == pytest.approx(5e-4))
    assert not fl.any()
    sel = (res.t > 0.3) & (res.t < 2.7)
    err = np.abs(res.order(2)[sel] / truth[2] - 1)
    assert err.max() < 0.01, f'{100 * err.max():.2f} %'


def test_runup_through_the_chain_on_the_133_tooth_wheel():
    t, theta, omega, a_true, rpm = runup(fs=FINE)
    res, _ = chain(t, theta, omega, WheelSpec(teeth=133, clock_hz=20e6))
    truth = np.interp(res.t, t, a_true)
    rpm_at = np.interp(res.t, t, rpm)
    sel = (rpm_at > 1050) & (rpm_at < 3450)
    err = np.abs(res.order(2)[sel] / truth[sel] - 1)
    assert err.max() < 0.02, f'{100 * err.max():.2f} % at {rpm_at[sel][np.argmax(err)]:.0f} rpm'


def test_tooth_spacing_errors_need_calibration():
    """A 133-tooth wheel with random pitch errors and a 2nd-harmonic pattern E2 makes a fake
    synchronous 2nd order of (2 W)^2 E2; calibrating each tooth on a vibration-free steady
    record removes it (within 2 %)."""
    wheel = WheelSpec(teeth=133, spacing_error_rms=2e-4, harmonic_errors=((2, 3e-4, 0.4),),
                      clock_hz=20e6, seed=3)
    rpm = 2500
    W = rpm * math.pi / 30
    # calibration: spin at steady speed without vibration
    tc = np.linspace(0, 2.0, 40001)
    edges_c, tooth_c = edge_times(tc, W * tc, np.full_like(tc, W), wheel)
    pitches = calibrate_pitches(edges_c, 133, tooth0=int(tooth_c[0]))
    # within the 20 MHz counter resolution of one tooth interval (~1e-5 rad at 2500 rpm)
    np.testing.assert_allclose(pitches, wheel.pitches(), atol=2e-5)
    t, theta, omega, truth = steady(rpm, 3.0, [(2, 0.5, 0.0)], fs=FINE)
    raw, _ = chain(t, theta, omega, wheel)
    cal, _ = chain(t, theta, omega, wheel, pitches=pitches)
    sel = (raw.t > 0.3) & (raw.t < 2.7)
    fake = (2 * W) ** 2 * 3e-4
    assert fake / truth[2] > 0.05
    assert np.abs(raw.order(2)[sel] / truth[2] - 1).max() > 0.03
    assert np.abs(cal.order(2)[sel] / truth[2] - 1).max() < 0.02


def test_dropouts_are_counted_flagged_and_never_bridged():
    wheel = WheelSpec(teeth=60, missing_probability=0.003, seed=5, clock_hz=20e6)
    t, theta, omega, truth = steady(1500, 4.0, [(2, 1.0, 0.0)], fs=FINE)
    res, (edges, tooth, ts, ws, fl) = chain(t, theta, omega, wheel)
    n_missing = int(np.sum((np.diff(tooth) % 60) - 1))
    assert n_missing > 3
    chan = TachoChannel(60, tooth0=int(tooth[0]))
    chan.push(edges)
    assert chan.dropouts == n_missing
    assert (fl & FLAG_DROPOUT).any()
    assert (res.flags != 0).any()
    good = (res.flags == 0) & (res.t > 0.3) & (res.t < 3.7)
    assert good.sum() > 50
    assert np.abs(res.order(2)[good] / truth[2] - 1).max() < 0.01


@pytest.mark.parametrize('teeth, profile', [(133, 'steady'), (60, 'runup')])
def test_an_extra_edge_is_flagged_where_it_is_and_nowhere_else(teeth, profile):
    """A double trigger of the pickup (one edge more, anywhere in a pitch): the estimates
    around it flagged, every other estimate clean and as without it, the tooth count kept.
    It used to be taken for a dropout of the interval after it, whose reference (a third of
    a pitch) then made every later interval a dropout: the rest of the record read 3 x the
    speed, all flagged.  Also with the pieces pushed split at the extra edge."""
    if profile == 'steady':
        t, theta, omega, _ = steady(2000, 4.0, [(2, 1.0, 0.0)], fs=FINE)
        t_extra = 2.0
    else:
        t, theta, omega, _, _ = runup(fs=FINE)
        t_extra = 0.5 * (t[0] + t[-1])
    wheel = WheelSpec(teeth=teeth, clock_hz=20e6)
    edges, tooth = edge_times(t, theta, omega, wheel)
    base, _ = run_channel(TachoChannel, edges, teeth, [], tooth0=int(tooth[0]))
    ref = track(base[0], base[1], flags=base[2])
    i = int(np.searchsorted(edges, t_extra))
    for frac in (0.02, 0.3, 0.5, 0.7, 0.8, 0.9, 0.98):
        extra = edges[i] + frac * (edges[i + 1] - edges[i])
        dirty = np.insert(edges, i + 1, extra)
        for splits in ([], [i + 2], [i + 1]):            # whole; split after / at the extra edge
            out, chan = run_channel(TachoChannel, dirty, teeth, splits, tooth0=int(tooth[0]))
            assert chan.extra_edges == 1 and chan.dropouts == 0, (frac, splits)
            res = track(out[0], out[1], flags=out[2])
            # the flagged speeds near it shift the angle the later windows start at: by 1 %
            # of a pitch at most (5e-6 s here), by up to 10 % (4e-5 s) where the pieces part
            # between the halves of a pitch split late (the first half is then read as it
            # is, flagged): the same estimates otherwise
            late_boundary = splits == [i + 2] and frac < 0.95
            np.testing.assert_allclose(res.t, ref.t, rtol=0,
                                       atol=1e-4 if late_boundary else 1e-5)
            flagged = res.flags != 0
            near = np.abs(res.t - extra) < 0.1
            assert flagged[near].any() and not flagged[~near].any(), (frac, splits)
            np.testing.assert_allclose(res.order(2)[~near], ref.order(2)[~near],
                                       rtol=1e-3 if late_boundary else 1e-4)


@pytest.mark.parametrize('case,match', [
    ('duplicate', r'duplicate edge at index 10'),
    ('reversed', r'non-monotonic edge at index 10'),
    ('nan', r'non-finite value at edge 4'),
    ('few', r'3 edges; need at least 8'),
])
def test_bad_edge_input(case, match):
    edges = np.arange(200) * 1e-3
    if case == 'duplicate':
        edges[10] = edges[9]
    elif case == 'reversed':
        edges[10] = edges[8]
    elif case == 'nan':
        edges[4] = np.nan
    elif case == 'few':
        edges = edges[:3]
    with pytest.raises(SignalError, match=match):
        reconstruct_speed(edges, 60)


def run_cli(*args):
    return subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', *args],
                          capture_output=True, text=True)


def test_track_command_on_edge_and_speed_csvs(tmp_path):
    t, theta, omega, truth = steady(1800, 3.0, [(2, 1.0, 0.0)], fs=FINE)
    edges, _ = edge_times(t, theta, omega, WheelSpec(teeth=60))
    f_edges = tmp_path / 'edges.csv'
    np.savetxt(f_edges, edges, header='t_s', comments='', fmt='%.9f')
    out = tmp_path / 'o2.csv'
    proc = run_cli('track', str(f_edges), '--order', '2', '--teeth', '60', '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    data = np.genfromtxt(out, delimiter=',', names=True)
    assert data.dtype.names[:3] == ('t_s', 'rpm', 'amplitude_rad_s2')
    mid = (data['t_s'] > 0.3) & (data['t_s'] < 2.7)
    assert np.abs(data['amplitude_rad_s2'][mid] / truth[2] - 1).max() < 0.01
    assert np.abs(data['rpm'][mid] / 1800 - 1).max() < 0.01
    assert (tmp_path / 'o2.png').stat().st_size > 1000
    ts, ws, _ = reconstruct_speed(edges, 60)
    f_speed = tmp_path / 'speed.csv'
    np.savetxt(f_speed, np.column_stack([ts, ws]), delimiter=',', header='t_s,omega_rad_s',
               comments='', fmt='%.9f')
    proc = run_cli('track', str(f_speed), '--out', str(tmp_path / 's.csv'))
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize('content,args,match', [
    ('', [], 'empty file'),
    ('t_s\n', ['--teeth', '60'], 'no data rows'),
    # another tool's table (a time column and named channels) is read as one since
    # 2026-12-25: what is wrong with it is named instead of its header
    ('time,speed\n1,2\n', [], '1 data row(s); a signal needs many samples'),
    ('speed,rpm\n1,2\n3,4\n', [], 'no time column among speed, rpm; expected one in s'),
    ('t_s\n0.1\n0.2\n', [], '--teeth is required'),
    ('t_s,omega_rad_s\n0,1\n0,2\n0.1,3\n', [], 'duplicate time stamp at sample 1'),
    ('t_s,omega_rad_s\n0,1\nx,2\n', [], 'not a number'),
])
def test_track_command_rejects_bad_files_clearly(tmp_path, content, args, match):
    path = tmp_path / 'in.csv'
    path.write_text(content)
    proc = run_cli('track', str(path), *args, '--out', str(tmp_path / 'o.csv'))
    assert proc.returncode == 2
    assert 'Traceback' not in proc.stderr
    assert match in proc.stderr


# -- reference copies of the numpy implementation before issue 12 (pickup edges, tacho chain);
#    the compiled kernels must reproduce them on the same inputs --------------------------------

def ref_edge_times(t, theta, omega, wheel, rng=None, armed=False, state=None):
    """Times [s] at which ``theta`` (unwrapped, increasing) crosses the wheel's teeth, and the
    tooth index of each edge.  ``theta``, ``omega`` sampled at ``t``; the crossing is solved on
    the cubic Hermite interpolant of (theta, omega), accurate to O(dt^4).

    Returns (times, tooth_index), edges the pickup did not see removed.  For chunked use pass
    ``state`` (a dict): the trigger's armed state is kept in it from chunk to chunk.
    """
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if not (t.shape == theta.shape == omega.shape) or t.size < 2:
        raise SignalError('edge_times: t, theta and omega must be equal-length arrays')
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(omega))):
        raise SignalError('edge_times: non-finite shaft angle or speed')
    if np.any(np.diff(t) <= 0):
        raise SignalError('edge_times: sample times must increase')
    z = wheel.teeth
    angles = wheel.tooth_angles
    two_pi = 2.0 * math.pi
    rev0 = math.floor((theta[0] - angles.max()) / two_pi)
    rev1 = math.floor(theta[-1] / two_pi) + 1
    revs = np.arange(rev0, rev1 + 1)
    targets = (revs[:, None] * two_pi + angles[None, :]).ravel()
    tooth = np.tile(np.arange(z), len(revs))
    # only the forward crossings of a monotonic stretch are emulated
    if np.any(np.diff(theta) < 0):
        raise SignalError('edge_times: the shaft turns backwards; the pickup emulation needs a '
                          'monotonic angle')
    keep = (targets > theta[0]) & (targets <= theta[-1])
    targets, tooth = targets[keep], tooth[keep]
    j = np.searchsorted(theta, targets) - 1
    j = np.clip(j, 0, len(t) - 2)
    h = t[j + 1] - t[j]
    th0, th1 = theta[j], theta[j + 1]
    m0, m1 = omega[j] * h, omega[j + 1] * h
    s = (targets - th0) / np.maximum(th1 - th0, 1e-300)      # linear first guess
    for _ in range(4):                                         # Newton on the Hermite cubic
        s2, s3 = s * s, s * s * s
        f = ((2 * s3 - 3 * s2 + 1) * th0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * th1
             + (s3 - s2) * m1 - targets)
        df = ((6 * s2 - 6 * s) * th0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * th1
              + (3 * s2 - 2 * s) * m1)
        s = np.clip(s - f / np.where(np.abs(df) > 1e-300, df, 1e-300), 0.0, 1.0)
    times = t[j] + s * h
    speed = omega[j] + s * (omega[j + 1] - omega[j])
    if state is not None:
        armed = state.get('armed', armed)
    seen = pickup_detects(speed, wheel, armed)
    if state is not None and len(seen):
        state['armed'] = bool(seen[-1])
    if rng is None:
        rng = np.random.default_rng(wheel.seed + 1)
    if wheel.missing_probability > 0:
        seen &= rng.random(len(times)) >= wheel.missing_probability
    times = times[seen]
    tooth = tooth[seen]
    if wheel.jitter_rms > 0:
        times = times + rng.normal(0.0, wheel.jitter_rms, len(times))
    if wheel.clock_hz > 0:
        times = np.floor(times * wheel.clock_hz) / wheel.clock_hz
    # noise or quantisation must never reorder edges
    order = np.argsort(times, kind='stable')
    return times[order], tooth[order]


class RefTachoChannel:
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
            return _ref_empty()
        mw = np.asarray(self._mid_w)
        mf = np.asarray(self._mid_f, dtype=np.int64)
        if self._n_hi is None:
            self._n_hi = int(math.ceil(mt[1] * self.fs_hi))
            self._n_start = self._n_hi              # the FIR warms up over FIR_TAPS samples
        # fine samples inside [mt[1], mt[-2]] have both Catmull-Rom neighbours
        t_end = mt[-1] if final else mt[-2]
        n_last = int(math.floor(t_end * self.fs_hi))
        if n_last < self._n_hi:
            return _ref_empty()
        n = np.arange(self._n_hi, n_last + 1)
        tf = n / self.fs_hi
        j = np.clip(np.searchsorted(mt, tf, side='right') - 1, 1 if not final else 0,
                    len(mt) - 2)
        w_fine = _ref_catmull_rom(mt, mw, j, tf)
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


def _ref_catmull_rom(x, y, j, xq):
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


def _ref_empty():
    return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)


def run_channel(cls, edges, teeth, splits, **kw):
    """Push ``edges`` in the pieces ``splits`` gives, then flush; the joined output and the
    channel."""
    chan = cls(teeth, **kw)
    parts = [chan.push(p) for p in np.split(edges, splits)] + [chan.flush()]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3)), chan


def ramp_shaft(w_peak=60.0, duration=4.0, fs=20000.0):
    """0 -> w_peak -> 0 rad/s: the trigger arms, and later loses the signal."""
    t = np.linspace(0, duration, int(duration * fs) + 1)
    omega = w_peak * (1 - np.abs(t - duration / 2) / (duration / 2))
    theta = np.concatenate([[0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))])
    return t, theta, omega


WHEELS = [
    dict(teeth=133, clock_hz=20e6, seed=1),
    dict(teeth=60, spacing_error_rms=3e-4, eccentricity=2e-4, harmonic_errors=((2, 3e-4, 0.4),),
         clock_hz=1e6, seed=3),
    dict(teeth=60, missing_probability=0.01, jitter_rms=2e-7, clock_hz=20e6, seed=5),
    dict(teeth=133, spacing_error_rms=0.03, seed=7),        # errors that reorder the teeth
]


@pytest.mark.parametrize('spec', range(len(WHEELS)))
@pytest.mark.parametrize('shaft', ['runup', 'ramp'])
def test_edges_reproduce_the_reference_implementation(spec, shaft):
    """Compiled edge search == the numpy reference: whole records and chunked ones (trigger
    state and random stream carried over), to 1e-9 relative (in practice bit for bit)."""
    wheel = WheelSpec(**WHEELS[spec])
    if shaft == 'runup':
        t, theta, omega, _, _ = runup(fs=FINE)
        t, theta, omega = t[:60000], theta[:60000], omega[:60000]
    else:
        t, theta, omega = ramp_shaft()
    e_new, k_new = edge_times(t, theta, omega, wheel)
    e_ref, k_ref = ref_edge_times(t, theta, omega, wheel)
    assert len(e_ref) > 100
    np.testing.assert_allclose(e_new, e_ref, rtol=1e-9, atol=0)
    np.testing.assert_array_equal(k_new, k_ref)
    # chunked as the live simulator calls it: one shared sample between chunks
    cuts = np.unique(np.linspace(0, len(t) - 1, 23).astype(int))
    got, want = [], []
    states, rngs = ({}, {}), (np.random.default_rng(9), np.random.default_rng(9))
    for a, b in zip(cuts[:-1], cuts[1:]):
        sl = slice(a, b + 1)
        got.append(edge_times(t[sl], theta[sl], omega[sl], wheel, rng=rngs[0],
                              state=states[0]))
        want.append(ref_edge_times(t[sl], theta[sl], omega[sl], wheel, rng=rngs[1],
                                   state=states[1]))
    for (e1, k1), (e0, k0) in zip(got, want):
        np.testing.assert_allclose(e1, e0, rtol=1e-9, atol=0)
        np.testing.assert_array_equal(k1, k0)
    assert states[0] == states[1]


@pytest.mark.parametrize('case', ['nominal', 'dropouts', 'gap', 'bad_input', 'calibrated'])
def test_tacho_reproduces_the_reference_implementation(case):
    """Compiled tacho chain (intervals, dropouts, Catmull-Rom, FIR at the kept samples, flags)
    == the numpy / scipy.signal reference on the same edges, pushed in uneven pieces: same
    time stamps, flags and counters, speeds to 1e-9 relative."""
    t, theta, omega, _, _ = runup(fs=FINE)
    t, theta, omega = t[:80000], theta[:80000], omega[:80000]
    kw = {}
    teeth = 60
    if case == 'nominal':
        wheel = WheelSpec(teeth=133, clock_hz=20e6)
        teeth = 133
    elif case == 'dropouts':
        wheel = WheelSpec(teeth=60, missing_probability=0.01, clock_hz=20e6, seed=5)
    elif case == 'gap':
        t, theta, omega = ramp_shaft(w_peak=80.0, duration=6.0)
        theta = np.concatenate([theta, theta[-1] + 5.0 * (t[1:] - t[0])])
        omega = np.concatenate([omega, np.full(len(t) - 1, 5.0)])
        t = np.concatenate([t, t[-1] + t[1:]])
        wheel = WheelSpec(teeth=60, on_speed=15.0, off_speed=10.0)
    elif case == 'bad_input':
        wheel = WheelSpec(teeth=60, clock_hz=20e6)
    else:
        wheel = WheelSpec(teeth=60, spacing_error_rms=2e-4, clock_hz=20e6, seed=3)
        kw['pitches'] = wheel.pitches()
    edges, tooth = edge_times(t, theta, omega, wheel)
    if case == 'gap':                                    # pickup lost and found again
        edges = np.concatenate([edges, edges[-1] + 0.5 + np.arange(1, 400) * 2e-3])
    if case == 'bad_input':
        edges = edges.copy()
        edges[[500, 1700]] = edges[[499, 1690]]          # a duplicate, a step back
        edges[900] = np.nan
    kw['tooth0'] = int(tooth[0])
    rng = np.random.default_rng(4)
    splits = np.sort(rng.choice(np.arange(1, len(edges)), 60, replace=False))
    (t1, w1, f1), new = run_channel(TachoChannel, edges, teeth, splits, **kw)
    (t0, w0, f0), ref = run_channel(RefTachoChannel, edges, teeth, splits, **kw)
    assert len(t0) > 1000
    np.testing.assert_array_equal(t1, t0)
    np.testing.assert_array_equal(f1, f0)
    np.testing.assert_allclose(w1, w0, rtol=1e-9, atol=1e-9 * np.abs(w0).max())
    assert (new.dropouts, new.bad_edges, new.edges_seen) == \
        (ref.dropouts, ref.bad_edges, ref.edges_seen)
    if case in ('dropouts', 'gap', 'bad_input'):
        assert f0.any()
    if case == 'dropouts':
        assert ref.dropouts > 5


def test_tacho_output_does_not_depend_on_the_push_pieces():
    t, theta, omega, _, _ = runup(fs=FINE)
    wheel = WheelSpec(teeth=60, missing_probability=0.005, clock_hz=20e6, seed=2)
    edges, tooth = edge_times(t[:60000], theta[:60000], omega[:60000], wheel)
    whole, _ = run_channel(TachoChannel, edges, 60, [], tooth0=int(tooth[0]))
    pieces, _ = run_channel(TachoChannel, edges, 60, np.arange(7, len(edges), 37),
                            tooth0=int(tooth[0]))
    np.testing.assert_array_equal(whole[0], pieces[0])
    np.testing.assert_array_equal(whole[2], pieces[2])
    np.testing.assert_allclose(whole[1], pieces[1], rtol=1e-12)


def test_fir_taps_are_scipys_kaiser_window_design():
    for taps, cutoff, fs in ((97, 800.0, 8000.0), (97, 500.0, 8000.0), (41, 300.0, 4000.0)):
        np.testing.assert_allclose(lowpass_taps(taps, cutoff, fs),
                                   firwin(taps, cutoff, fs=fs, window=('kaiser', 8.0)),
                                   rtol=1e-10, atol=1e-14)


def test_live_batches_carry_the_tacho_output_of_their_own_edges():
    """LiveSimulator's bookkeeping against an independent path: the edges its batches carry,
    through the reference tacho, give the speeds and flags of its batches, on one contiguous
    2 kHz grid; the true accelerations lie on the same grid."""
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    cfg = load_config(os.path.join(os.path.dirname(__file__), '..', 'config',
                                   'driving_bifilar.yaml'))
    wheels = (WheelSpec(teeth=133, clock_hz=20e6, seed=1, missing_probability=0.003),
              WheelSpec(teeth=60, clock_hz=20e6, seed=2))
    sim = LiveSimulator(cfg, 'runup', duration=2.0, wheels=wheels)
    batches = []
    while (b := sim.next_batch(100)) is not None:
        batches.append(b)
    assert len(batches) > 30 and all(len(b.t) == 100 for b in batches[:-1])
    assert 0 < len(batches[-1].t) <= 100
    t = np.concatenate([b.t for b in batches])
    assert t[-1] == pytest.approx(2.0 - 0.5e-3, abs=1e-9)    # the stream covers [0, 2 s)
    k = np.round(t * 2000.0).astype(int)
    np.testing.assert_array_equal(np.diff(k), 1)
    acc_t = np.concatenate([b.accel_t for b in batches])
    np.testing.assert_allclose(acc_t * 2000.0, np.round(acc_t * 2000.0), atol=1e-6)
    assert np.all(np.diff(acc_t) > 0) and acc_t[-1] <= t[-1] + 0.25e-3
    for ch, z in ((0, 133), (1, 60)):
        edges = np.concatenate([b.edges[ch] for b in batches])
        ref = RefTachoChannel(z)
        rt, rw, rf = ref.push(edges)
        pos = np.searchsorted(np.round(rt * 2000.0).astype(int), k)
        assert np.all(pos < len(rt))
        np.testing.assert_array_equal(np.round(rt[pos] * 2000.0).astype(int), k)
        w = np.concatenate([b.omega[ch] for b in batches])
        f = np.concatenate([b.flags[ch] for b in batches])
        np.testing.assert_allclose(w, rw[pos], rtol=1e-9)
        np.testing.assert_array_equal(f, rf[pos])
        if ch == 0:
            assert f.any()                                # the dropouts came through


def test_live_batches_do_not_depend_on_the_chunk_or_on_taking_a_chunk_at_once():
    """powertrain_sim integrates 1 s chunks (0.25 s with profile command) and takes each
    chunk's batches at once (next_batches): the same batches, sample for sample, as one at a
    time from 0.25 s chunks (the integration continues across chunks: equal to rounding);
    the tooth edges, handed out with the first batch taken after the chunk that found them,
    are the same edges."""
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    cfg = load_config(os.path.join(os.path.dirname(__file__), '..', 'config',
                                   'driving_bifilar.yaml'))
    one = LiveSimulator(cfg, 'runup', duration=2.3, chunk=0.25)
    singles = []
    while (b := one.next_batch(100)) is not None:
        singles.append(b)
    many = LiveSimulator(cfg, 'runup', duration=2.3, chunk=1.0)
    groups = []
    while (bs := many.next_batches(100)):
        groups.append(bs)
    assert many.next_batches(100) == [] and many.next_batch(100) is None
    assert len(groups) >= 3 and max(len(g) for g in groups) >= 19     # a chunk at once
    batches = [b for g in groups for b in g]
    assert [len(b.t) for b in batches] == [len(b.t) for b in singles]
    assert len(batches[-1].t) < 100                                   # the short last one
    for a, b in zip(singles, batches):
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_allclose(b.omega, a.omega, rtol=1e-9)
        np.testing.assert_array_equal(b.flags, a.flags)
        np.testing.assert_allclose(b.accel_t, a.accel_t, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.accel, a.accel, rtol=1e-6, atol=1e-6)
    for ch in (0, 1):
        np.testing.assert_allclose(np.concatenate([b.edges[ch] for b in batches]),
                                   np.concatenate([b.edges[ch] for b in singles]),
                                   rtol=0, atol=1e-9)


def test_live_shaft_turning_backwards_is_named_with_its_time():
    """The driving chain at the simulator's lowest rpm (300, inside its range) swings the
    primary through zero speed; the pickup's bare 'the shaft turns backwards' named neither
    the shaft nor the time nor what to change."""
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    cfg = load_config(os.path.join(os.path.dirname(__file__), '..', 'config',
                                   'driving_bifilar.yaml'))
    sim = LiveSimulator(cfg, 'steady', rpm=300.0, duration=1.0)
    with pytest.raises(SignalError) as err:
        while sim.next_batch(100) is not None:
            pass
    text = str(err.value)
    assert '\n' not in text
    assert text.startswith('the primary flywheel (J8) turns backwards at t = '), text
    assert 'rad/s' in text and 'driving_bifilar at a higher speed' in text, text

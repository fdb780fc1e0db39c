"""Audit 12: the measurement chain and the order tracking as a user runs them on real data,
against analytical truth or an independent tracker written here (numpy resampling of the
exact acceleration onto the shaft angle and a DFT over 2-revolution windows), never against
the package's own output."""
import csv
import math

import numpy as np
import pytest

from dmf_cpva_ros import cli

from signals import steady


def run(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out + out.err


def read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(x) for x in r] for r in rows[1:]])


def read_mf4(path, name):
    from asammdf import MDF
    with MDF(path) as mdf:
        return np.asarray(mdf.get(name).samples, dtype=float)


def write_speed_csv(path, t, omega):
    np.savetxt(path, np.c_[t, omega], header='t_s,omega_rad_s', comments='', delimiter=',',
               fmt='%.12g')


def test_fast_speed_channel_keeps_the_2nd_order_at_6000_rpm(tmp_path, capsys):
    """A speed channel sampled at 51.2 kHz is put on the 2 kHz line through the 800 Hz
    anti-alias filter: the 2nd order at 6000 rpm (200 Hz) must pass (the tacho chain's FIR is
    flat to 0.1 % there).  The filter had 129 taps at 51.2 kHz, run twice: -5.5 % at 200 Hz,
    -1.4 % at 100 Hz, and the .csv and .mf4 outputs of one input disagreed by as much."""
    for rpm in (3000.0, 6000.0):
        t, _, omega, truth = steady(rpm, 1.0, [(2, 8.0, 0.3)], fs=51200.0)
        src = tmp_path / f'speed_{rpm:.0f}.csv'
        write_speed_csv(src, t, omega)
        out = tmp_path / f'o_{rpm:.0f}.mf4'
        code, text = run(['track', str(src), '--out', str(out)], capsys)
        assert code == 0, text
        amp = read_mf4(out, 'o2_J8_rad_s2')
        flags = read_mf4(out, 'flags')
        clean = amp[flags == 0]
        assert len(clean) > 50
        err = np.abs(clean / truth[2] - 1.0)
        assert np.max(err) < 0.003, (rpm, np.max(err))


# -- an independent truth for run-ups: an analytic shaft angle, its tooth edges and an
#    angle-domain tracker of its exact acceleration --------------------------------------------
class Motion:
    """theta(t) = Th(t) + sum c_k(t) sin(k Th + p_k), c_k = A_k / (k W)^2 (order-k acceleration
    amplitude ~A_k); the mean speed W ramps rpm0 -> rpm1 over [t_a, t_a + ramp] by a C2
    smoothstep.  Everything analytic, first and second derivatives included."""

    def __init__(self, rpm0, rpm1, ramp, t_a, comps):
        self.W0, self.W1 = rpm0 * math.pi / 30, rpm1 * math.pi / 30
        self.ramp, self.ta, self.comps = ramp, t_a, comps

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        dW = self.W1 - self.W0
        x = np.clip((t - self.ta) / self.ramp, 0.0, 1.0)
        over = np.maximum((t - self.ta) / self.ramp - 1.0, 0.0)
        Th = self.W0 * t + dW * self.ramp * (x ** 4 * (2.5 - 3 * x + x * x) + over)
        W = self.W0 + dW * x ** 3 * (10 - 15 * x + 6 * x * x)
        al = dW * 30 * x * x * (1 - x) ** 2 / self.ramp
        dal = dW * 60 * x * (1 - x) * (1 - 2 * x) / self.ramp ** 2
        th, w, a = Th.copy(), W.copy(), al.copy()
        for k, A, p in self.comps:
            c = A / (k * W) ** 2
            dc = -2 * A * al / (k ** 2 * W ** 3)
            ddc = -2 * A * (dal / W ** 3 - 3 * al * al / W ** 4) / k ** 2
            s, co = np.sin(k * Th + p), np.cos(k * Th + p)
            th += c * s
            w += dc * s + c * k * W * co
            a += ddc * s + 2 * dc * k * W * co + c * (k * al * co - (k * W) ** 2 * s)
        return th, w, a


def tooth_edges(m, z, t_end):
    t = np.linspace(0.0, t_end, int(t_end * 20000) + 2)
    th = m(t)[0]
    pitch = 2 * math.pi / z
    target = np.arange(math.floor(th[0] / pitch) + 1, math.floor(th[-1] / pitch) + 1) * pitch
    te = np.interp(target, th, t)
    for _ in range(6):
        f, w, _ = m(te)
        te -= (f - target) / w
    return te


def reference_orders(m, orders, t_end, revs=2.0, spr=512):
    """(centre time, mean rpm, amplitudes) of the exact acceleration over revs-revolution
    windows of the true angle hopping by a quarter revolution."""
    t = np.linspace(0.0, t_end, int(t_end * 40000) + 2)
    th = m(t)[0]
    grid = np.arange(th[0], th[-1], 2 * math.pi / spr)
    tg = np.interp(grid, th, t)
    for _ in range(3):
        f, w, _ = m(tg)
        tg -= (f - grid) / w
    ag = m(tg)[2]
    n = int(spr * revs)
    starts = np.arange(0, len(grid) - n - 1, spr // 4)
    amp = np.array([[2 * abs(np.sum(ag[s:s + n] * np.exp(-1j * k * grid[s:s + n]))) / n
                     for k in orders] for s in starts])
    t0, t1 = tg[starts], tg[starts + n]
    return 0.5 * (t0 + t1), 2 * math.pi * revs / (t1 - t0) * 30 / math.pi, amp


COMPS = [(2.0, 1000.0, 0.3), (4.0, 300.0, 1.1)]


@pytest.mark.parametrize('case', ['runup_133', 'coast_133', 'runup_60'])
def test_fast_runup_through_tooth_edges_against_an_independent_tracker(case, tmp_path, capsys):
    """800 -> 6000 rpm in 3 s (and the coast-down), a 2nd and a 4th order, exact tooth edges
    in a CSV through ``dmf-cpva track``: amplitudes and speed against the exact acceleration
    tracked here.  The 4th order at 6000 rpm (400 Hz on the 2 kHz line) came out 2.7 %
    (133 teeth) and 3.3 % (60 teeth) low: the 7-point derivative's gain (0.979 at 400 Hz)
    and the cubic spline through 20 samples a revolution.  What is left is the tooth
    interval's averaging, sinc(k / z), and the resampling between teeth, divided out now
    (they took 0.15 % off the 4th order on 133 teeth, 0.77 % on 60)."""
    kind, z = case.split('_')
    z = int(z)
    m = Motion(800, 6000, 3.0, 0.5, COMPS) if kind == 'runup' else \
        Motion(6000, 800, 3.0, 0.5, COMPS)
    src = tmp_path / 'edges.csv'
    np.savetxt(src, tooth_edges(m, z, 4.0), header='t_s', comments='', fmt='%.12f')
    out = tmp_path / 'o.csv'
    code, text = run(['track', str(src), '--teeth', str(z), '--order', '2,4', '--out',
                      str(out)], capsys)
    assert code == 0, text
    assert 'note' not in text
    _, d = read_csv(out)
    rt, rrpm, ra = reference_orders(m, (2.0, 4.0), 4.0)
    ok = d[:, -1] == 0
    assert ok.sum() > 0.95 * len(ok) and d[ok, 1].min() < 900 and d[ok, 1].max() > 5900
    for j, (p95_max, max_max) in enumerate(((0.0015, 0.0025), (0.006, 0.01))):
        ref = np.interp(d[ok, 0], rt, ra[:, j])
        err = np.abs(d[ok, 2 + j] / ref - 1.0)
        assert np.percentile(err, 95) < p95_max, (j, np.percentile(err, 95))
        assert err.max() < max_max, (j, err.max(), d[ok, 1][np.argmax(err)])
    rel = np.abs(d[ok, 1] / np.interp(d[ok, 0], rt, rrpm) - 1.0)
    assert rel.max() < 1e-3


@pytest.mark.parametrize('method', ['angle', 'streaming'])
def test_orders_up_to_the_band_are_exact_and_above_it_have_no_value(method, tmp_path, capsys):
    """Orders 2, 4 and 6 of a steady 6000 rpm on the 2 kHz line (200, 400, 600 Hz) to 0.1 % (the
    6th to 0.3 %: the derivative's gain, divided out at the mean frequency, moves by 0.1 %
    per Hz at 600 Hz, and the 2nd order swings the speed by 0.3 %; they were 2.1 % and 16 -
    20 % low: the 7-point derivative's gain, and the angle tracker's spline through 20
    samples a revolution); the 8th (800 Hz, the FIR's -6 dB) and the 12th (above the 1 kHz
    Nyquist) have no value (nan) and a note says why: they were returned as numbers 80 % and
    96 % low, unflagged."""
    t, _, omega, truth = steady(6000.0, 1.0, [(2, 2.0, 0.3), (4, 0.3, 1.0), (6, 0.05, 2.0)])
    src = tmp_path / 'speed.csv'
    write_speed_csv(src, t, omega)
    out = tmp_path / 'o.csv'
    code, text = run(['track', str(src), '--order', '2,4,6,8,12', '--method', method, '--out',
                      str(out)], capsys)
    assert code == 0, text
    header, d = read_csv(out)
    assert header[2:7] == ['o2_rad_s2', 'o4_rad_s2', 'o6_rad_s2', 'o8_rad_s2', 'o12_rad_s2']
    ok = d[:, -1] == 0
    assert ok.sum() > 20
    for j, (k, tol) in enumerate(((2, 1e-3), (4, 1e-3), (6, 3e-3))):
        err = np.abs(d[ok, 2 + j] / truth[k] - 1.0)
        assert err.max() < tol, (k, err.max())
    assert np.isnan(d[:, 5]).all() and np.isnan(d[:, 6]).all()
    assert 'note: order 8 is above the 600 Hz' in text and 'from 4500 rpm' in text
    assert 'note: order 12 is above the 600 Hz' in text and 'from 3000 rpm' in text
    assert 'order 6 ' not in text and 'order 4 ' not in text


def wheel_60_2(m, t_end, drop=()):
    """Edges of a 60-2 trigger wheel (teeth 58 and 59 of every turn missing) and, by index
    into those, edges dropped by the acquisition."""
    te = tooth_edges(m, 60, t_end)
    th = m(te)[0]
    tooth = np.round(th / (2 * math.pi / 60)).astype(int) % 60
    e = te[tooth < 58]
    return np.delete(e, list(drop))


@pytest.mark.parametrize('drop', [(), (2000,)], ids=['clean', 'one_dropped_edge'])
@pytest.mark.parametrize('path', ['csv', 'recording'])
def test_a_60_2_trigger_wheel_with_its_teeth_given(path, drop, tmp_path, capsys):
    """A 60-2 wheel on a run-up 1000 -> 6000 rpm in 3 s, given as ``--teeth 60`` (or
    ``--teeth-primary 60``): the gap is filled as when the teeth are estimated, the estimates
    are clean and right (2nd order within 0.25 %, speed 0.1 %); one dropped edge
    flags the estimates around it only.  Every estimate was flagged (a dropout a turn), and
    with the dropped edge the gap was not found even without --teeth."""
    m = Motion(1000, 6000, 3.0, 0.5, COMPS)
    src = tmp_path / 'edges.csv'
    np.savetxt(src, wheel_60_2(m, 4.0, drop), header='t_s', comments='', fmt='%.12f')
    out = tmp_path / 'o.csv'
    teeth = ['--teeth', '60'] if path == 'csv' else ['--teeth-primary', '60']
    code, text = run(['track', str(src), *teeth, '--out', str(out)], capsys)
    assert code == 0, text
    assert '60-2 wheel' in text
    header, d = read_csv(out)
    col = header.index('amplitude_rad_s2' if path == 'csv' else 'o2_J8_rad_s2')
    ok = d[:, header.index('flags')] == 0
    assert ok.mean() > (0.97 if not drop else 0.9)
    rt, rrpm, ra = reference_orders(m, (2.0,), 4.0)
    ref = np.interp(d[ok, 0], rt, ra[:, 0])
    err = np.abs(d[ok, col] / ref - 1.0)
    assert err.max() < 0.0025, err.max()
    rel = np.abs(d[ok, header.index('rpm')] / np.interp(d[ok, 0], rt, rrpm) - 1.0)
    assert rel.max() < 1e-3


@pytest.mark.parametrize('rpm', [1000.0, 3000.0])
def test_the_60_2_gap_fill_leaks_no_2nd_order_into_other_orders(rpm, tmp_path, capsys):
    """Steady speed with the 2nd order alone (1000 rad/s^2) on a 60-2 wheel: the filled gap
    gives the orders 1, 3, 4, 6 what a full 60-tooth wheel gives them, within 0.05 rad/s^2.
    The missing edges, put in evenly, read 0.7 / 6.1 / 10.8 / 23.6 rad/s^2 there (session 18's
    audit; the documentation said 1e-4 of the 2nd order)."""
    m = Motion(rpm, rpm, 1.0, 0.5, [(2.0, 1000.0, 0.3)])
    got = {}
    for name, e in (('full', tooth_edges(m, 60, 4.0)), ('gap', wheel_60_2(m, 4.0))):
        src = tmp_path / f'{name}.csv'
        np.savetxt(src, e, header='t_s', comments='', fmt='%.12f')
        out = tmp_path / f'{name}_o.csv'
        code, text = run(['track', str(src), '--teeth', '60', '--order', '1,2,3,4,6', '--out',
                          str(out)], capsys)
        assert code == 0, text
        header, d = read_csv(out)
        ok = d[:, header.index('flags')] == 0
        assert ok.mean() > 0.97
        got[name] = {k: np.median(d[ok, header.index(f'o{k}_rad_s2')]) for k in (1, 2, 3, 4, 6)}
    for k in (1, 3, 4, 6):
        assert abs(got['gap'][k] - got['full'][k]) < 0.05, (k, got)
    assert abs(got['gap'][2] / got['full'][2] - 1.0) < 1e-4, got


def test_a_60_2_wheel_given_as_58_teeth_is_refused(tmp_path, capsys):
    """--teeth 58 (the teeth a 60-2 wheel has) made the chain count 60 intervals of 2 pi / 58
    a turn: the speed 3.4 % high.  It is refused, naming the wheel and the count to give."""
    m = Motion(1500, 1500, 1.0, 0.0, COMPS[:1])
    src = tmp_path / 'edges.csv'
    np.savetxt(src, wheel_60_2(m, 2.0), header='t_s', comments='', fmt='%.12f')
    for teeth in (['--teeth', '58'], ['--teeth-primary', '58'], ['--teeth', '36']):
        code, text = run(['track', str(src), *teeth, '--out', str(tmp_path / 'o.csv')], capsys)
        assert code == 2, text
        assert 'Traceback' not in text and len(text.strip().splitlines()) == 1
        assert 'the edges are those of a 60-2 wheel' in text
        assert ('the missing ones included: 60' if teeth[1] == '58'
                else 'its teeth per revolution are 60') in text
    assert not (tmp_path / 'o.csv').exists()


@pytest.mark.parametrize('rpm', [150.0, 180.0, 300.0])
def test_the_streaming_tracker_fed_in_batches_tracks_a_crank(rpm):
    """The node's tracker, fed 100-sample batches at 2 kHz as /dmf/speeds brings them: a
    steady crank at 150 - 300 rpm gives an estimate every hop once the first 2-revolution
    window is full, each the analytical amplitude.  Its memory bound was the window at
    200 rpm, whatever the node's min_rpm: 180 rpm gave a fifth of the estimates, 150 rpm
    none at all, and nothing said so."""
    from dmf_cpva_ros.tracking import DualTracker, StreamingTracker, TrackResult
    W = rpm * math.pi / 30
    t, _, omega, truth = steady(rpm, 6.0, [(2, 0.05 * W, 0.3)])
    tracker = StreamingTracker(orders=(2.0,), revs=2.0, hop=0.02)
    parts = [tracker.push(t[i:i + 100], omega[i:i + 100]) for i in range(0, len(t), 100)]
    res = TrackResult.concat(parts, (2.0,))
    expected = (t[-1] - t[0] - 2 * 60.0 / rpm) / 0.02
    assert len(res.t) >= expected - 5, (len(res.t), expected)
    np.testing.assert_allclose(res.amplitude[:, 0], truth[2], rtol=1e-3)
    dual = DualTracker(orders=(2.0,), hop=0.02)
    rows = np.concatenate([dual.push_array(t[i:i + 100], np.vstack([omega[i:i + 100]] * 2),
                                           np.zeros((2, len(t[i:i + 100])), dtype=np.int64))
                           for i in range(0, len(t), 100)])
    assert len(rows) >= expected - 5
    np.testing.assert_allclose(rows[:, 5], truth[2], rtol=1e-3)


@pytest.mark.parametrize('method', ['angle', 'streaming', 'vold_kalman'])
def test_a_speed_record_with_standstills_is_tracked_and_the_stops_flagged(method, tmp_path,
                                                                         capsys):
    """A 2 kHz speed record that starts at standstill, runs at 800 rpm, stops for a second
    (engine off) and starts again: tracked (.csv and .mf4 alike), every estimate whose window
    holds the standstill flagged below the minimum speed (bit 3), the steady ones clean.  The
    .csv gave clean estimates across the stop (a window from 3.8 to 5.6 s, "75 rpm"), the
    .mf4 refused the whole record ("speed 0 rad/s <= 0 at t = 0")."""
    fs = 2000.0
    t = np.arange(int(8 * fs)) / fs
    W8 = 800 * math.pi / 30

    def ramp(a, b):
        x = np.clip((t - a) / (b - a), 0, 1)
        return x * x * (3 - 2 * x)
    W = W8 * (ramp(0.5, 1.5) - ramp(3.5, 4.5) + ramp(5.5, 6.5))
    Th = np.concatenate([[0.0], np.cumsum(0.5 * (W[1:] + W[:-1]) * np.diff(t))])
    omega = W + 0.005 * W * np.cos(2 * Th)
    src = tmp_path / 'speed.csv'
    write_speed_csv(src, t, omega)
    out = tmp_path / 'o.csv'
    code, text = run(['track', str(src), '--method', method, '--out', str(out)], capsys)
    assert code == 0, text
    _, d = read_csv(out)
    code, text = run(['track', str(src), '--method', method, '--out', str(tmp_path / 'o.mf4')],
                     capsys)
    assert code == 0, text
    np.testing.assert_array_equal(read_mf4(tmp_path / 'o.mf4', 'flags'), d[:, -1])
    flags = d[:, -1].astype(int)
    ok = flags == 0
    assert ok.any() and (flags & 8).any()
    # a clean estimate is above the minimum speed and its window misses the standstills
    reach = 60.0 / d[ok, 1]                        # half of a 2-revolution window
    assert d[ok, 1].min() > 100.0
    for a, b in ((0.0, 0.5), (4.5, 5.5)):
        assert not np.any((d[ok, 0] + reach > a) & (d[ok, 0] - reach < b))
    steady_ = ok & (((d[:, 0] > 1.8) & (d[:, 0] < 3.3)) | ((d[:, 0] > 6.8) & (d[:, 0] < 7.7)))
    assert steady_.sum() > 10
    np.testing.assert_allclose(d[steady_, 2], 2 * 0.005 * W8 ** 2, rtol=0.01)


@pytest.mark.parametrize('z', [8, 24, 60, 133])
@pytest.mark.parametrize('path', ['csv', 'recording'])
def test_the_wheels_response_to_each_order_is_divided_out(z, path, tmp_path, capsys):
    """Orders 0.5 - 10 of a steady 600 rpm on wheels of 8 - 133 teeth: the speed of a tooth
    interval is its mean over the pitch (sinc(k / z)) and the resampling between the teeth
    is a Catmull-Rom cubic (its kernel's transform): both divided out, every order up to a
    quarter of the teeth within 0.05 % of the independent tracker.  They were 0.19, 0.43, 0.77,
    1.8, 5.8 % low for orders 2, 3, 4, 6, 10 on 60 teeth, 15.5 % for the 2nd on 8 teeth; and an
    order above z / 4 has no value (nan, a note): the 2nd on 3 teeth (aliased) was 93 % low."""
    orders = tuple(k for k in (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0) if k <= z / 4)
    above = tuple(k for k in (3.0, 6.0, 10.0) if k > z / 4)
    m = Motion(600, 600, 1.0, 0.0, [(k, 30.0, 0.3 * k) for k in orders])
    src = tmp_path / 'edges.csv'
    np.savetxt(src, tooth_edges(m, z, 6.0), header='t_s', comments='', fmt='%.12f')
    out = tmp_path / 'o.csv'
    teeth = ['--teeth', str(z)] if path == 'csv' else ['--teeth-primary', str(z)]
    names = ','.join(f'{k:g}' for k in orders + above)
    code, text = run(['track', str(src), *teeth, '--order', names, '--out', str(out)], capsys)
    assert code == 0, text
    header, d = read_csv(out)
    ok = d[:, header.index('flags')] == 0
    assert ok.sum() > 100
    rt, _, ra = reference_orders(m, orders, 6.0)
    for j, k in enumerate(orders):
        col = header.index(f'o{k:g}_rad_s2' if path == 'csv' else f'o{k:g}_J8_rad_s2')
        err = np.abs(d[ok, col] / np.interp(d[ok, 0], rt, ra[:, j]) - 1.0)
        assert err.max() < 5e-4, (k, err.max())
    for k in above:
        col = header.index(f'o{k:g}_rad_s2' if path == 'csv' else f'o{k:g}_J8_rad_s2')
        assert np.isnan(d[:, col]).all()
        assert f'note: order {k:g} is above {z / 4:g}, a quarter of the {z} teeth' in text


@pytest.mark.parametrize('n', [2, 5, 17, 40, 3001])
@pytest.mark.parametrize('up,half', [(4, 64), (4, 10), (3, 10), (2, 7)])
def test_the_band_limited_interpolation_is_scipys_resample_poly(n, up, half):
    """offline.upsample (numpy, so that `track` does not import scipy.signal) against scipy's
    own resample_poly with the same Kaiser taps and odd reflection at the ends, records
    shorter than the filter included (reflected again)."""
    from scipy.signal import firwin, resample_poly

    from dmf_cpva_ros.tracking.offline import upsample
    rng = np.random.default_rng(n + 100 * up + half)
    a = np.cumsum(rng.normal(size=n)) + 5.0 * np.sin(0.7 * np.arange(n))
    taps = firwin(2 * half + 1, 1.0 / up, window=('kaiser', 10.0))
    ref = resample_poly(a, up, 1, window=taps, padtype='antireflect')[:(n - 1) * up + 1]
    got = upsample(a, up, half)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_track_does_not_import_scipy_signal(tmp_path):
    """The angle tracker's interpolation is numpy: scipy.signal (0.22 s of CPU more than
    scipy.interpolate) stays out of a `track` of a speed CSV."""
    import subprocess
    import sys
    t = np.arange(4000) / 2000.0
    w = 157.0 + 0.5 * np.sin(2.0 * 157.0 * t)
    src = tmp_path / 's.csv'
    src.write_text('t_s,omega_rad_s\n' + ''.join(f'{a:.6f},{b:.9f}\n' for a, b in zip(t, w)))
    code = ('import sys; from dmf_cpva_ros import cli; '
            f'rc = cli.main(["track", {str(src)!r}, "--out", {str(tmp_path / "o.csv")!r}]); '
            'print("scipy.signal" in sys.modules); sys.exit(rc)')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == 'False', proc.stdout

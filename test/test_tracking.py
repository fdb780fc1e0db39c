"""Order tracking against synthetic signals with analytically known order amplitudes."""
import math

import numpy as np
import pytest

from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.tracking import StreamingTracker, TrackResult, attenuation, track

from signals import runup, steady

METHODS = ['angle', 'vold_kalman', 'streaming']


def interior(res, t0, t1):
    return (res.t > t0) & (res.t < t1)


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('rpm', [750, 2000, 3500])
def test_steady_speed_several_orders(method, rpm):
    """omega = W + sum b_k cos(k W t): order-k acceleration amplitude k W b_k, within 1 %
    in every window, beside orders 1 and 1.5."""
    t, _, omega, truth = steady(rpm, 4.0, [(2, 1.0, 0.3), (4, 0.3, 1.0), (1, 0.2, 0.0),
                                           (1.5, 0.1, 0.5)])
    res = track(t, omega, orders=(2.0, 4.0), method=method)
    sel = interior(res, 0.5, 3.5)
    assert sel.sum() > 10
    assert np.all(res.flags[sel] == 0)
    for k in (2, 4):
        err = np.abs(res.order(k)[sel] / truth[k] - 1)
        assert err.max() < 0.01, f'order {k}: {100 * err.max():.2f} %'
    assert np.abs(res.rpm[sel] / rpm - 1).max() < 2e-3


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('rpm', [750, 3500])
def test_steady_speed_with_noise(method, rpm):
    """White speed noise of 0.01 rad/s rms (about twice the 20 MHz counter's): the mean of
    the estimates stays within 1 %, and no single window is off by more than 5 %."""
    t, _, omega, truth = steady(rpm, 6.0, [(2, 1.0, 0.3), (4, 0.3, 1.0)], noise=0.01)
    res = track(t, omega, orders=(2.0, 4.0), method=method)
    sel = interior(res, 0.5, 5.5)
    for k in (2, 4):
        est = res.order(k)[sel]
        assert abs(est.mean() / truth[k] - 1) < 0.01
        assert np.abs(est / truth[k] - 1).max() < 0.05


def test_differentiator_loss_at_order_4_and_3500_rpm():
    """The 7-point derivative keeps order 4 at 3500 rpm (233 Hz at 2 kHz) within 0.5 %, where
    a 2-point difference loses 9 %."""
    t, _, omega, truth = steady(3500, 2.0, [(4, 0.2, 0.0)])
    res = track(t, omega, orders=(4.0,), method='angle')
    sel = interior(res, 0.2, 1.8)
    assert np.abs(res.order(4)[sel] / truth[4] - 1).max() < 0.005
    two_point = np.gradient(omega) * 2000.0           # (w[n+1] - w[n-1]) / (2 T)
    W = 3500 * math.pi / 30
    amp2 = 2 * abs(np.mean(two_point[1:-1] * np.exp(-4j * W * t[1:-1])))
    assert amp2 / truth[4] == pytest.approx(math.sin(4 * W / 2000) / (4 * W / 2000), rel=2e-3)
    assert amp2 / truth[4] < 0.92


@pytest.mark.parametrize('rpm', [750, 1500, 3500])
def test_streaming_and_offline_agree_at_steady_speed(rpm):
    """Same samples (with speed noise), same 2-revolution windows: the streaming estimates
    agree with the offline order sections within 1 % each, and with the VK reference within
    1 % on average."""
    t, _, omega, truth = steady(rpm, 4.0, [(2, 1.5, 0.0), (6, 0.1, 0.0)], noise=0.01)
    live = track(t, omega, method='streaming')
    off = track(t, omega, method='angle', hop_revs=0.05)
    vk = track(t, omega, method='vold_kalman')
    sel = interior(live, 0.5, 3.5)
    nearest = np.abs(off.t[None, :] - live.t[sel][:, None]).argmin(axis=1)
    assert np.abs(off.t[nearest] - live.t[sel]).max() < 0.2 * 60 / rpm
    assert np.abs(live.order(2)[sel] / off.order(2)[nearest] - 1).max() < 0.01
    vsel = interior(vk, 0.5, 3.5)
    assert abs(live.order(2)[sel].mean() / vk.order(2)[vsel].mean() - 1) < 0.01


@pytest.mark.parametrize('method', METHODS)
def test_runup_through_a_resonance(method):
    """1000 -> 3500 rpm in 17 s through a resonance at 2200 rpm (zeta 0.05): every estimate,
    the peak included, within 2 % (default 2-revolution windows; VK 2 Hz)."""
    t, _, omega, a_true, rpm = runup()
    res = track(t, omega, method=method)
    truth = np.interp(res.t, t, a_true)
    rpm_at = np.interp(res.t, t, rpm)
    sel = (rpm_at > 1050) & (rpm_at < 3450)
    err = np.abs(res.order(2)[sel] / truth[sel] - 1)
    assert err.max() < 0.02, f'{100 * err.max():.2f} % at {rpm_at[sel][np.argmax(err)]:.0f} rpm'
    assert res.order(2)[sel].max() == pytest.approx(truth[sel].max(), rel=0.02)


@pytest.mark.parametrize('method,opts', [
    ('angle', {'revs': 8.0, 'window': 'hann'}),
    ('streaming', {'revs': 8.0, 'window': 'hann'}),
    ('vold_kalman', {}),
])
def test_runup_past_a_fixed_frequency_tone(method, opts):
    """The same run-up with a 90 Hz tone of half the order's level at its crossing (2700 rpm):
    within 2 % wherever the tone is more than 3 resolutions away from order 2 (3 / T for a
    window of T seconds, 3 bandwidths for VK)."""
    t, _, omega, a_true, rpm = runup(tone_hz=90.0, tone_amp=150.0)
    res = track(t, omega, method=method, **opts)
    truth = np.interp(res.t, t, a_true)
    rpm_at = np.interp(res.t, t, rpm)
    resolution = 2.0 if method == 'vold_kalman' else rpm_at / 60.0 / opts['revs']
    apart = np.abs(2 * rpm_at / 60.0 - 90.0) > 3 * resolution
    sel = (rpm_at > 1050) & (rpm_at < 3450) & apart
    err = np.abs(res.order(2)[sel] / truth[sel] - 1)
    assert err.max() < 0.02, f'{100 * err.max():.2f} % at {rpm_at[sel][np.argmax(err)]:.0f} rpm'
    # the peak is caught: within 2 % of the true peak
    assert res.order(2)[sel].max() == pytest.approx(truth[sel].max(), rel=0.02)


def test_streaming_latency_is_one_revolution_plus_10_ms():
    fs = 2000.0
    t, _, omega, _ = steady(750, 2.0, [(2, 1.0, 0.0)], fs=fs)
    tracker = StreamingTracker((2.0,), hop=0.005, fs=fs)
    lat = []
    batch = 10
    for i in range(0, len(t), batch):
        out = tracker.push(t[i:i + batch], omega[i:i + batch])
        lat.extend(t[min(i + batch, len(t)) - 1] - out.t)
    t_rev = 60.0 / 750
    assert len(lat) > 100
    assert max(lat) <= t_rev + 0.010


def test_streaming_memory_is_bounded():
    t, _, omega, _ = steady(800, 20.0, [(2, 1.0, 0.0)])
    tracker = StreamingTracker((2.0,))
    sizes, storage = [], []
    for i in range(0, len(t), 100):
        tracker.push(t[i:i + 100], omega[i:i + 100])
        sizes.append(tracker.buffered)
        storage.append(tracker.storage)
    assert max(sizes[50:]) <= max(sizes[10:50]) + 10
    assert max(sizes) <= tracker.cap + 16
    # the preallocated storage never grows for batches shorter than the window
    assert storage[-1] == storage[0]


def test_attenuation_percent():
    assert attenuation(200.0, 20.0) == pytest.approx(90.0)


@pytest.mark.parametrize('case,match', [
    ('duplicate', r'duplicate time stamp at sample 5'),
    ('reversed', r'non-monotonic time stamp at sample 5'),
    ('nan', r'non-finite speed at sample 7'),
    ('empty', r'empty'),
    ('short', r'covers 0\.\d+ revolutions, fewer than the 2-revolution window'),
    # "covers -33.31 revolutions, fewer than the 2-revolution window" before
    ('negative', r'negative speed from sample 0 on \(t = 0 s: -104\.\d+ rad/s\), the shaft '
                 r'turning backwards'),
])
def test_bad_speed_signals_get_clear_errors(case, match):
    t, _, omega, _ = steady(1000, 1.0, [(2, 1.0, 0.0)])
    if case == 'duplicate':
        t[5] = t[4]
    elif case == 'reversed':
        t[5] = t[3]
    elif case == 'nan':
        omega[7] = np.nan
    elif case == 'empty':
        t, omega = t[:0], omega[:0]
    elif case == 'short':
        t, omega = t[:100], omega[:100]
    elif case == 'negative':
        omega = -omega
    with pytest.raises(SignalError, match=match):
        track(t, omega)


def test_streaming_flags_gaps_and_recovers():
    """A 50 ms hole in the stream flags the windows that contain it; two revolutions later the
    estimates are clean and accurate again."""
    t, _, omega, truth = steady(1200, 3.0, [(2, 1.0, 0.0)])
    hole = (t > 1.0) & (t < 1.05)
    tracker = StreamingTracker((2.0,))
    res = TrackResult.concat([tracker.push(t[~hole][i:i + 50], omega[~hole][i:i + 50])
                              for i in range(0, (~hole).sum(), 50)], (2.0,))
    t_rev = 60 / 1200
    around = (res.t > 1.0) & (res.t < 1.05)
    assert np.all(res.flags[around] != 0)
    after = res.t > 1.05 + 2 * t_rev + 0.01
    assert np.all(res.flags[after] == 0)
    assert np.abs(res.order(2)[after] / truth[2] - 1).max() < 0.01


def _feed(tracker, t, omega, batch, flags=None, ref=None):
    parts = []
    for i in range(0, len(t), batch):
        sl = slice(i, i + batch)
        parts.append(tracker.push(t[sl], omega[sl], None if flags is None else flags[sl],
                                  omega_ref=None if ref is None else ref[sl]))
    return TrackResult.concat(parts, tracker.orders)


def _faulty_signal():
    """A run-up with speed noise, a 40 ms hole, a NaN, a duplicate stamp, a time reversal and
    a stretch below 600 rpm: every path of the tracker's input handling."""
    t, _, omega, _, _ = runup(rpm0=500.0, rpm1=2500.0, ramp=4.0)
    omega = omega + np.random.default_rng(3).normal(0.0, 0.02, len(t))
    keep = ~((t > 1.0) & (t < 1.04))
    t, omega = t[keep].copy(), omega[keep].copy()
    omega[2500] = np.nan
    t[3001] = t[3000]
    t[3500] = t[3490]
    flags = np.zeros(len(t), dtype=np.int64)
    flags[4000:4005] = 1
    return t, omega, flags


@pytest.mark.parametrize('window', ['rect', 'hann'])
@pytest.mark.parametrize('batch', [1, 7, 100, 100000])
@pytest.mark.parametrize('signal', ['steady', 'runup', 'faulty'])
def test_streaming_reproduces_the_reference_implementation(window, batch, signal):
    """The vectorised tracker gives the estimates of the former per-estimate implementation
    (kept verbatim in streaming_reference.py): same windows, times, speeds and flags, the
    amplitudes and overall levels within 1e-9 (the bar is 0.1 %).  The reference predates the
    derivative's gain correction: its amplitudes are corrected here as the tracker's are
    (tracking.band_limited, checked against the analytical gain in test_audit12_tracking.py)."""
    from streaming_reference import ReferenceStreamingTracker

    from dmf_cpva_ros.tracking import band_limited
    flags, ref, min_speed = None, None, 0.0
    if signal == 'steady':
        t, _, omega, _ = steady(1500, 3.0, [(2, 1.0, 0.3), (4, 0.3, 1.0)], noise=0.01)
    elif signal == 'runup':
        t, _, omega, _, _ = runup(ramp=6.0)
        ref = omega + 0.05 * np.sin(7.0 * t)          # a second channel tracked on this one
    else:
        t, omega, flags = _faulty_signal()
        min_speed = 600 * math.pi / 30
    if batch == 1:
        t, omega = t[:2500], omega[:2500]
        flags = None if flags is None else flags[:2500]
        ref = None if ref is None else ref[:2500]
    kw = dict(orders=(2.0, 4.0), revs=8.0 if window == 'hann' else 2.0, hop=0.01,
              min_speed=min_speed, window=window, min_rpm=200.0)   # the reference's default
    new = _feed(StreamingTracker(**kw), t, omega, batch, flags, ref)
    old = _feed(ReferenceStreamingTracker(**kw), t, omega, batch, flags, ref)
    old.amplitude = band_limited(old.amplitude, old.rpm, old.orders, 2000.0)
    assert len(old.t) > 20
    assert len(new.t) == len(old.t)
    np.testing.assert_allclose(new.t, old.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(new.rpm, old.rpm, rtol=1e-9)
    np.testing.assert_array_equal(new.flags, old.flags)
    np.testing.assert_allclose(new.amplitude, old.amplitude, rtol=1e-9,
                               atol=1e-9 * np.abs(old.amplitude).max())
    np.testing.assert_allclose(new.overall, old.overall, rtol=1e-9)
    if signal == 'faulty' and batch > 1:
        assert (old.flags != 0).any() and (old.flags == 0).any()


def test_streaming_matches_the_analytical_amplitudes_batch_by_batch():
    """Fed as the node feeds it (100 samples at 2 kHz), order 2 and 4 of a steady shaft within
    0.1 % of their closed-form amplitudes in every unflagged window."""
    t, _, omega, truth = steady(2000, 3.0, [(2, 1.0, 0.3), (4, 0.3, 1.0)])
    res = _feed(StreamingTracker((2.0, 4.0)), t, omega, 100)
    sel = interior(res, 0.3, 2.7)
    assert sel.sum() > 100 and np.all(res.flags[sel] == 0)
    for k in (2, 4):
        assert np.abs(res.order(k)[sel] / truth[k] - 1).max() < 1e-3


def test_dual_tracker_rows_are_the_two_channels_estimates():
    """DualTracker.push_array (the node's path, no per-estimate loop) holds, row by row, the
    J8 tracker's time, speed and amplitudes, the J10 tracker's (on the J8 angle), the OR of
    their flags and the attenuation 100 (1 - A10 / A8); push gives the same rows as lists."""
    from dmf_cpva_ros.tracking import DualTracker
    t, _, w8, _ = steady(1800, 2.0, [(2, 1.0, 0.3), (4, 0.3, 1.0)])
    w10 = w8 - 0.8 * (w8 - w8.mean())                  # the same orders, 80 % smaller
    omega = np.vstack([w8, w10])
    flags = np.zeros((2, len(t)), dtype=np.int64)
    flags[1, 1500:1504] = 1                            # a dropout on the gearbox channel only
    dual, other = DualTracker((2.0, 4.0)), DualTracker((2.0, 4.0))
    kw = dict(orders=(2.0, 4.0), hop=0.02)
    j8, j10 = StreamingTracker(**kw), StreamingTracker(**kw)
    rows, lists, a, b = [], [], [], []
    for i in range(0, len(t), 100):
        s = slice(i, i + 100)
        rows.append(dual.push_array(t[s], omega[:, s], flags[:, s]))
        lists += other.push(t[s], omega[:, s], flags[:, s])
        a.append(j8.push(t[s], w8[s], flags[0, s]))
        b.append(j10.push(t[s], w10[s], flags[1, s], omega_ref=w8[s]))
    rows = np.concatenate(rows)
    a, b = TrackResult.concat(a, kw['orders']), TrackResult.concat(b, kw['orders'])
    assert rows.shape == (len(a.t), 11) and len(a.t) > 50
    np.testing.assert_array_equal(rows[:, 0], a.t)
    np.testing.assert_array_equal(rows[:, 1], a.rpm)
    np.testing.assert_array_equal(rows[:, 2], a.flags | b.flags)
    assert (rows[:, 2] != 0).any() and (rows[:, 2] == 0).any()
    np.testing.assert_array_equal(rows[:, 3], a.overall)
    np.testing.assert_array_equal(rows[:, 4], b.overall)
    for j in range(2):
        np.testing.assert_array_equal(rows[:, 5 + 3 * j], a.amplitude[:, j])
        np.testing.assert_array_equal(rows[:, 6 + 3 * j], b.amplitude[:, j])
        clean = rows[:, 2] == 0
        np.testing.assert_allclose(rows[clean, 7 + 3 * j], 80.0, rtol=1e-3)
    assert [type(r[2]) for r in lists] == [int] * len(lists)
    np.testing.assert_array_equal(np.array(lists, dtype=float), rows)


def test_dual_tracker_rows_divide_out_the_wheels_exactly():
    """With the wheels known (the node's input:=edges) each channel's amplitudes are divided
    by its wheel's gain, an order above a quarter of its teeth NaN with its attenuation, as
    measure.tacho.wheel_corrected does, to the last bit."""
    from dmf_cpva_ros.measure.tacho import wheel_corrected
    from dmf_cpva_ros.tracking import DualTracker
    orders = (2.0, 4.0, 16.0)                     # 16 > 60 / 4: no value on the gearbox
    t, _, w8, _ = steady(1200, 2.0, [(2, 1.0, 0.3), (4, 0.3, 1.0), (16, 0.05, 0.0)])
    w10 = w8 - 0.7 * (w8 - w8.mean())
    omega = np.vstack([w8, w10])
    flags = np.zeros((2, len(t)), dtype=np.int64)
    dual = DualTracker(orders, teeth=(133, 60))
    j8, j10 = (StreamingTracker(orders=orders, hop=0.02) for _ in range(2))
    rows, a, b = [], [], []
    for i in range(0, len(t), 100):
        s = slice(i, i + 100)
        rows.append(dual.push_array(t[s], omega[:, s], flags[:, s]))
        a.append(j8.push(t[s], w8[s], flags[0, s]))
        b.append(j10.push(t[s], w10[s], flags[1, s], omega_ref=w8[s]))
    rows = np.concatenate(rows)
    a, b = TrackResult.concat(a, orders), TrackResult.concat(b, orders)
    a8, a10 = wheel_corrected(a.amplitude, orders, 133), wheel_corrected(b.amplitude, orders, 60)
    assert len(a.t) > 40 and np.isnan(a10[:, 2]).all() and np.isfinite(a8[:, 2]).all()
    np.testing.assert_array_equal(rows[:, 5::3], a8)
    np.testing.assert_array_equal(rows[:, 6::3], a10)
    with np.errstate(divide='ignore', invalid='ignore'):
        np.testing.assert_array_equal(rows[:, 7::3], np.where(a8 > 0, attenuation(a8, a10),
                                                               np.nan))
    np.testing.assert_array_equal(rows[:, :5], np.column_stack(
        [a.t, a.rpm, a.flags | b.flags, a.overall, b.overall]))


@pytest.mark.parametrize('method', ['angle', 'streaming'])
def test_hann_refuses_orders_within_its_main_lobe(method):
    """``--window hann`` (today's option) over the default 2 revolutions: the Hann main lobe
    is two bins either side, so order 1.5 took in half of a strong 2nd order beside it and
    order 0.5 the mean acceleration of a run-up (16 rad/s^2 of a true 0.5 on the shipped
    run-up bag), silently.  Refused in one line naming the window that fits; there it reads
    the truth."""
    t, _, omega, truth = steady(2000, 4.0, [(2, 1.0, 0.3), (1.5, 0.02, 1.0)])
    for orders in ((1.5, 2.0), (0.5,)):
        with pytest.raises(SignalError, match=r'Hann window: .* main lobe .*--revs 4 fits'):
            track(t, omega, orders=orders, method=method, window='hann')
    with pytest.raises(SignalError, match=r'revs 4 fits'):
        StreamingTracker(orders=(0.5,), window='hann')
    res = track(t, omega, orders=(1.5, 2.0), method=method, window='hann', revs=4.0)
    ok = res.flags == 0
    assert ok.sum() > 10
    assert np.allclose(res.order(1.5)[ok], truth[1.5], rtol=0.02)
    assert np.allclose(res.order(2.0)[ok], truth[2], rtol=0.02)

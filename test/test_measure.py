"""Pickup + tacho emulation and the whole measurement chain against known order amplitudes."""
import math
import subprocess
import sys

import numpy as np
import pytest

from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.measure.pickup import WheelSpec, edge_times
from dmf_cpva_ros.measure.tacho import (
    FLAG_DROPOUT,
    TachoChannel,
    calibrate_pitches,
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
    ('time,speed\n1,2\n', [], "header 'time,speed'; expected t_s"),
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

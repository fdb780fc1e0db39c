"""An NVH engineer's audit (session 18): measurement files with the mistakes users make and
the options that used to be ignored.  The truth, as in audit 8: a steady 1500 rpm speed
with an exact 2nd order of the angular acceleration (A = 1000 rad/s^2)."""
import csv
import math
import os

import numpy as np
import pytest
from test_audit7_inputs import run
from test_audit8_formats import one_line_error, rpm_of

W0 = 1500.0 * math.pi / 30.0


def speed_csv(path, fs=2000.0, duration=3.0, time_scale=1.0):
    t = np.arange(int(duration * fs)) / fs
    w = rpm_of(t) * math.pi / 30.0
    np.savetxt(path, np.c_[t * time_scale, w], delimiter=',', header='t_s,omega_rad_s',
               comments='', fmt='%.9f')
    return str(path)


@pytest.mark.parametrize('form', ['csv', 'mdf'])
def test_time_stamps_in_ms_under_an_s_label_are_refused_before_any_work(tmp_path, capsys,
                                                                         form):
    """A speed record whose time stamps are ms but read as s (a 2 Hz "speed" of an engine at
    1500 rpm, 6000 s long): one line naming the likely mistake, before the record is
    resampled or tracked, and nothing written.  It used to take 5 - 9 GB of memory and
    16 - 35 s, and then wrote 1.4 M rows of NaN (CSV) or refused (MDF)."""
    if form == 'csv':
        src = speed_csv(tmp_path / 'ms.csv', time_scale=1000.0)
        extra = []
    else:
        from asammdf import MDF, Signal
        t = np.arange(6000) / 2000.0
        src = str(tmp_path / 'ms.mf4')
        m = MDF(version='4.10')
        m.append([Signal(rpm_of(t), t * 1000.0, name='n', unit='rpm')])
        m.save(src, overwrite=True)
        m.close()
        extra = ['--primary', 'n']
    out = str(tmp_path / 'o.csv')
    line = one_line_error(['track', src, '--out', out] + extra, capsys,
                          ['sampled at 2 Hz', 'order 2 is at 49',
                           'are its time stamps in ms'])
    assert 'no estimate of it is possible' in line
    assert not os.path.exists(out) and not os.path.exists(str(tmp_path / 'o.png'))
    if form == 'mdf':                                 # import: no order asked for yet
        bag = str(tmp_path / 'bag')
        one_line_error(['import', src, '--out', bag, '--primary', 'n'], capsys,
                       ['sampled at 2 Hz', 'order 0.5 is at 12.2'])
        assert not os.path.exists(bag)


def test_a_slow_but_sound_speed_record_is_still_tracked(tmp_path, capsys):
    """The check refuses only records that carry no estimate at all: a 500 Hz speed record
    carries the 2nd order of 1500 rpm (50 Hz) and is tracked as before."""
    src = speed_csv(tmp_path / 'slow.csv', fs=500.0)
    out = str(tmp_path / 'o.csv')
    code, _, err = run(['track', src, '--out', out], capsys)
    assert code == 0, err
    res = np.genfromtxt(out, delimiter=',', names=True)
    ok = res['flags'] == 0
    np.testing.assert_allclose(res['amplitude_rad_s2'][ok], 1000.0, rtol=5e-3)


@pytest.mark.parametrize('revs, orders, fit', [(1.0, '1.5,2', '--revs 2'),
                                               (3.0, '1.5,2', '--revs 4'),
                                               (0.5, '1,2', '--revs 1')])
def test_an_order_between_the_windows_bins_is_refused(tmp_path, capsys, revs, orders, fit):
    """Order 1.5 in a 1-revolution window is read between the DFT's bins, with the leakage of
    the 2nd order beside it: 615 rad/s^2 for a true 50, unflagged.  Refused naming a window
    that fits every order asked for; that window gives the true amplitudes."""
    t = np.arange(6000) / 2000.0
    w = rpm_of(t) * math.pi / 30.0
    src = str(tmp_path / 's.csv')
    np.savetxt(src, np.c_[t, w], delimiter=',', header='t_s,omega_rad_s', comments='',
               fmt='%.12f')
    out = str(tmp_path / 'o.csv')
    first = orders.split(',')[0]
    one_line_error(['track', src, '--order', orders, '--revs', f'{revs:g}', '--out', out],
                   capsys, [f'order {first} makes {float(first) * revs:g} cycles in the '
                            f'{revs:g}-revolution window', f'{fit} fits every order'])
    code, _, err = run(['track', src, '--order', orders, '--out', out] + fit.split(), capsys)
    assert code == 0, err
    with open(out) as fh:
        rows = list(csv.DictReader(fh))
    ok = [r for r in rows if r['flags'] == '0']
    assert len(ok) > 30
    col = lambda k: np.array([float(r[f'o{k}_rad_s2']) for r in ok])  # noqa: E731
    assert np.abs(col('2') - 1000.0).max() < 5.0            # the record's only order
    assert np.abs(col(first)).max() < 5.0


def test_the_streaming_tracker_refuses_such_a_window_too():
    from dmf_cpva_ros.errors import SignalError
    from dmf_cpva_ros.tracking.streaming import StreamingTracker
    with pytest.raises(SignalError, match='order 1.5 makes 1.5 cycles .* revs 2 fits'):
        StreamingTracker(orders=(1.5, 2.0), revs=1.0)
    StreamingTracker(orders=(1.5, 2.0), revs=2.0)


def test_a_bag_imported_from_a_slow_speed_channel_keeps_its_band(tmp_path, capsys):
    """A 1 kHz speed channel imported into a bag (resampled onto 2 kHz) carries orders up
    to fs / 5 = 200 Hz, as when the recording itself is tracked.  track of the bag used the
    2 kHz grid's 600 Hz and gave the 4th order 8 - 16 % low above 3000 rpm, unflagged; now it
    is refused naming the channel (--lenient: flagged), and with --topic it has no value
    there, with a note."""
    n = 12000
    t = np.arange(n) / 1000.0
    rpm = 1000.0 + 5000.0 * t / t[-1]
    src = str(tmp_path / 'slow.csv')
    np.savetxt(src, np.c_[t, rpm * math.pi / 30.0], delimiter=',',
               header='t_s,omega_rad_s', comments='', fmt='%.12f')
    bag = str(tmp_path / 'bag')
    code, _, err = run(['import', src, '--out', bag], capsys)
    assert code == 0, err
    out = str(tmp_path / 'o.csv')
    one_line_error(['track', bag, '--order', '2,4', '--out', out], capsys,
                   ["channel 'omega_rad_s' is sampled at 1000 Hz", 'orders up to 200 Hz',
                    'order 4 reaches'])
    code, text, err = run(['track', bag, '--order', '2,4', '--out', out, '--lenient'],
                          capsys)
    assert code == 0, err
    res = np.genfromtxt(out, delimiter=',', names=True)
    high = res['rpm'] > 3010.0
    assert high.any() and np.all(res['flags'][high].astype(int) & 4)
    code, text, err = run(['track', bag, '--topic', '/dmf/speeds', '--order', '2,4', '--out',
                           out], capsys)
    assert code == 0, err
    assert 'order 4 is above the 200 Hz the bag carries' in text
    res = np.genfromtxt(out, delimiter=',', names=True)
    assert np.all(np.isnan(res['o4_rad_s2'][res['rpm'] > 3010.0]))


def test_the_live_page_takes_a_shaft_without_signal_quietly():
    """A one-shaft bag's gearbox row is NaN: the page's speed trace took numpy's mean of
    it, and 'RuntimeWarning: Mean of empty slice' reached the terminal of `dmf-cpva view`."""
    import warnings

    from dmf_cpva_ros.dashboard.state import State
    state = State(orders=(2.0,))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        run = state.add_speeds(np.arange(5) / 2000.0,
                               np.vstack([np.full(5, W0), np.full(5, np.nan)]))
    assert run.speed[-1][1] == pytest.approx(1500.0) and run.speed[-1][2] is None


def test_options_that_do_not_apply_are_refused_not_ignored(tmp_path, capsys):
    """--revs with --method vold_kalman (no window: the same output for any) and --teeth for
    a speed channel of a recording (refused for a speed CSV already) were accepted and
    ignored.  (--unit for a channel the file gives a unit is kept ignored, as its help says:
    it names the unit of those the file gives none, test_audit14_interop.)"""
    from asammdf import MDF, Signal
    t = np.arange(6000) / 2000.0
    src = str(tmp_path / 'n.mf4')
    m = MDF(version='4.10')
    m.append([Signal(rpm_of(t), t, name='n', unit='rpm')])
    m.save(src, overwrite=True)
    m.close()
    out = str(tmp_path / 'o.csv')
    csv_src = speed_csv(tmp_path / 's.csv')
    one_line_error(['track', csv_src, '--method', 'vold_kalman', '--revs', '3', '--out', out],
                   capsys, '--method vold_kalman has none')
    one_line_error(['track', src, '--primary', 'n', '--teeth', '60', '--out', out], capsys,
                   "--teeth applies to tooth edges and tacho voltages; channel 'n' is a "
                   "speed (rpm)")
    assert not os.path.exists(out)
    code, _, err = run(['track', csv_src, '--method', 'vold_kalman', '--out', out], capsys)
    assert code == 0, err


def test_the_sample_rate_of_epoch_time_stamps():
    """Time stamps of the epoch (1.7e9 s) are rounded to 2.4e-7 s: the median step of a 2 kHz
    record read 2000.14 Hz (in the tracker's derivative gain and its notes); the span over
    the samples reads 2000 Hz.  A record with holes keeps the median step's rate."""
    from dmf_cpva_ros.tracking.core import sample_rate
    t = 1.7e9 + np.arange(20000) / 2000.0
    assert 1.0 / np.median(np.diff(t)) != pytest.approx(2000.0, rel=1e-5)   # the rounding
    assert sample_rate(t) == pytest.approx(2000.0, rel=1e-7)
    holes = np.delete(np.arange(20000) / 2000.0, np.s_[5000:9000])
    assert sample_rate(holes) == pytest.approx(2000.0, rel=1e-9)

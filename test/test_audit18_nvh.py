"""An NVH engineer's audit (session 18): measurement files with the mistakes users make and
the options that used to be ignored.  The truth, as in audit 8: a steady 1500 rpm speed
with an exact 2nd order of the angular acceleration (A = 1000 rad/s^2)."""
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
    assert 'no estimate could have a value' in line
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

"""Time stamps that do not increase in an MDF or a UFF channel are told as a CSV's are: the
sample, the two times, how many (session 20's interop audit: "no usable time base (time stamps
not finite and strictly increasing)" named nothing, and --lenient, which tracks through a CSV's
duplicate, refused the same defect in an MDF).  An ASCII UFF's uneven abscissa (E13.5) cannot
resolve a 2 kHz step past 100 s: the refusal says so."""
import math

import numpy as np
import pytest

from dmf_cpva_ros.errors import SignalError
from dmf_cpva_ros.formats.readers import Recording, channel_speed

FS = 2000.0
W = 1500.0 * math.pi / 30.0
A = 800.0                                    # 2nd-order angular acceleration [rad/s^2]


def speed(t):
    return W + A / (2 * W) * np.cos(2 * W * t)


def mdf_with(tmp_path, t, name='n'):
    from asammdf import MDF, Signal
    path = str(tmp_path / f'{name}.mf4')
    m = MDF(version='4.10')
    m.append([Signal(samples=speed(np.arange(len(t)) / FS) * 30 / math.pi, timestamps=t,
                     name=name, unit='rpm')])
    m.save(path, overwrite=True)
    m.close()
    return path


@pytest.mark.parametrize('defect, words', [
    ('duplicate', 'duplicate time stamp at sample 5000 (t = 2.499500 s after 2.499500 s), 1 in '
                  'the record'),
    ('swap', 'non-monotonic time stamp at sample 5001 (t = 2.500000 s after 2.500500 s), 1 in '
             'the record')])
def test_an_mdf_channel_whose_stamps_do_not_increase_is_named_and_lenient_tracks_it(
        tmp_path, defect, words):
    t = np.arange(12000) / FS
    if defect == 'duplicate':
        t[5000] = t[4999]
    else:
        t[5000], t[5001] = t[5001], t[5000]
    rec = Recording(mdf_with(tmp_path, t))
    with pytest.raises(SignalError, match='no usable time base') as err:
        rec.channel('n')
    assert words in str(err.value) and '--lenient' in str(err.value), str(err.value)
    ch = rec.channel('n', lenient=True)
    assert len(ch.t) == 11999 and np.all(np.diff(ch.t) > 0)
    tt, w, flags, info, _ = channel_speed(ch)
    assert info.get('bridged', 0) >= 1
    assert flags.any() and not flags[np.abs(tt - 2.5) > 0.05].any()    # only around it
    from dmf_cpva_ros.tracking import track
    res = track(tt, w, orders=(2.0,), flags=flags)
    clean = res.flags == 0
    assert clean.sum() > 0.8 * len(clean) and (~clean).any()
    np.testing.assert_allclose(res.amplitude[clean, 0], A, rtol=2e-3)


def test_an_ascii_uff_with_an_uneven_abscissa_past_100_s_says_why(tmp_path):
    import pyuff
    t = 100.0 + np.arange(4000) / FS           # E13.5: 1.00000e+02, 1.00001e+02 ...
    path = str(tmp_path / 'late.uff')
    pyuff.UFF(path).write_sets([pyuff.prepare_58(
        binary=0, id1='n', func_type=1, rsp_node=1, rsp_dir=1, ref_node=0, ref_dir=0,
        abscissa_spacing=0, abscissa_spec_data_type=17, abscissa_axis_units_lab='s',
        ordinate_spec_data_type=19, ordinate_axis_units_lab='rpm', orddenom_spec_data_type=0,
        z_axis_spec_data_type=0, data=speed(t) * 30 / math.pi, x=t)], mode='add')
    with pytest.raises(SignalError, match='duplicate time stamp at sample') as err:
        Recording(path).channel('n')
    assert '6 significant digits' in str(err.value) and 'binary 58b' in str(err.value)
    # written evenly spaced, the same record reads
    even = str(tmp_path / 'even.uff')
    pyuff.UFF(even).write_sets([pyuff.prepare_58(
        binary=0, id1='n', func_type=1, rsp_node=1, rsp_dir=1, ref_node=0, ref_dir=0,
        abscissa_spacing=1, abscissa_min=100.0, abscissa_inc=1 / FS,
        abscissa_spec_data_type=17, abscissa_axis_units_lab='s', ordinate_spec_data_type=19,
        ordinate_axis_units_lab='rpm', orddenom_spec_data_type=0, z_axis_spec_data_type=0,
        data=speed(t) * 30 / math.pi, x=t)], mode='add')
    ch = Recording(even).channel('n')
    assert len(ch.t) == 4000 and 'stamp_hint' not in ch.info

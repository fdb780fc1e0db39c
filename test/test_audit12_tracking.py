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

"""DualTracker (order_tracker, dmf-cpva view, the report) with a gearbox channel that starts
late or is absent: found in the user audit (replay of a bag imported from a one-shaft
recording gave 'order_tracker made no estimate')."""
import numpy as np

from dmf_cpva_ros.measure.tacho import FLAG_NO_SIGNAL
from dmf_cpva_ros.tracking import DualTracker, StreamingTracker

FS = 2000.0
W = 1500.0 * np.pi / 30.0


def signals(start):
    """Primary and gearbox speeds with an exact 2nd order, the gearbox's growing with time
    (so that an estimate paired with the wrong window shows), no gearbox signal (NaN,
    flagged no signal) before sample ``start``."""
    t = np.arange(0.0, 4.0, 1.0 / FS)
    w8 = W + 1000.0 / (2 * W) * np.sin(2 * W * t)
    w10 = W + (200.0 + 100.0 * t) / (2 * W) * np.sin(2 * W * t + 1.0)
    w10[:start] = np.nan
    flags = np.zeros((2, len(t)), dtype=np.int64)
    flags[1, :start] = FLAG_NO_SIGNAL
    return t, np.vstack([w8, w10]), flags


def batches(tracker, t, omega, flags, n=100):
    rows = []
    for k in range(0, len(t), n):
        rows += tracker.push(t[k:k + n], omega[:, k:k + n], flags[:, k:k + n])
    return np.array(rows)


def test_a_gearbox_starting_late_is_paired_by_time():
    """Each J10 amplitude is the gearbox tracker's own estimate of the same window (a tracker
    of its own, run beside), not the one a hop later; the primary keeps all its estimates,
    those without a gearbox estimate are flagged no signal with J10 NaN."""
    t, omega, flags = signals(1000)
    rows = batches(DualTracker((2.0,), hop=0.02, fs=FS), t, omega, flags)
    full = batches(DualTracker((2.0,), hop=0.02, fs=FS), *signals(0))
    np.testing.assert_array_equal(rows[:, 0], full[:, 0])           # every primary estimate
    np.testing.assert_array_equal(rows[:, 5], full[:, 5])
    own = StreamingTracker((2.0,), hop=0.02, fs=FS)
    ref = []
    for k in range(0, len(t), 100):
        ref.append(own.push(t[k:k + 100], omega[1, k:k + 100], flags[1, k:k + 100],
                            omega_ref=omega[0, k:k + 100]))
    bt = np.concatenate([r.t for r in ref])
    ba = np.concatenate([r.amplitude[:, 0] for r in ref])
    j = np.clip(np.searchsorted(bt, rows[:, 0] - 1e-6), 0, len(bt) - 1)
    has = np.abs(bt[j] - rows[:, 0]) < 1e-6                         # the same window
    assert has.sum() > 150
    np.testing.assert_array_equal(rows[has, 6], ba[j[has]])
    assert np.all(rows[~has, 2].astype(int) & FLAG_NO_SIGNAL)
    assert np.all(np.isnan(rows[~has, 6])) and np.all(rows[~has, 0] < t[1000] + 0.1)
    clean = rows[:, 2] == 0
    np.testing.assert_allclose(rows[clean, 6], 200.0 + 100.0 * rows[clean, 0], rtol=5e-3)


def test_a_recording_of_one_shaft_gives_primary_estimates():
    t, omega, flags = signals(len(signals(0)[0]))
    rows = batches(DualTracker((2.0,), hop=0.02, fs=FS), t, omega, flags)
    assert len(rows) > 150
    np.testing.assert_allclose(rows[5:, 5], 1000.0, rtol=2e-3)
    assert np.all(np.isnan(rows[:, 6])) and np.all(rows[:, 2].astype(int) & FLAG_NO_SIGNAL)

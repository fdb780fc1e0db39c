#!/usr/bin/env python3
"""Benchmark (not a test): throughput of the order trackers and the tacho reconstruction.

Offline trackers on a long 2 kHz record; the streaming tracker pushed in batches of 100
samples (20 Hz, as the node receives them); per-sample costs in microseconds.
Bars (issue 3): offline >= 1e6 samples/s, streaming <= 5 us/sample.
"""
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros.measure.pickup import WheelSpec, edge_times  # noqa: E402
from dmf_cpva_ros.measure.tacho import reconstruct_speed  # noqa: E402
from dmf_cpva_ros.tracking import StreamingTracker, track  # noqa: E402


def main():
    fs = 2000.0
    duration = 600.0                                        # 1.2 M samples
    t = np.arange(int(duration * fs)) / fs
    W = 2000 * math.pi / 30 + 50 * np.sin(2 * math.pi * t / 60)
    theta = np.concatenate([[0], np.cumsum(0.5 * (W[1:] + W[:-1]) / fs)])
    omega = W + 1.0 * np.cos(2 * theta) + 0.1 * np.cos(4 * theta)
    n = len(t)
    for method in ('angle', 'vold_kalman'):
        t0 = time.perf_counter()
        track(t, omega, orders=(2.0,), method=method)
        wall = time.perf_counter() - t0
        print(f'offline {method:12s}: {n / wall / 1e6:6.2f} M samples/s ({n} samples, '
              f'{wall:.2f} s)')
    tracker = StreamingTracker((2.0,), fs=fs)
    m = 200000
    t0 = time.perf_counter()
    for i in range(0, m, 100):
        tracker.push(t[i:i + 100], omega[i:i + 100])
    wall = time.perf_counter() - t0
    print(f'streaming (batches of 100): {wall / m * 1e6:6.2f} us/sample')
    tf = np.arange(int(60 * 20000)) / 20000.0
    thf = np.interp(tf, t, theta)
    wf = np.interp(tf, t, omega)
    edges, _ = edge_times(tf, thf, wf, WheelSpec(teeth=133, clock_hz=20e6))
    t0 = time.perf_counter()
    reconstruct_speed(edges, 133)
    wall = time.perf_counter() - t0
    print(f'tacho 133 teeth: {len(edges) / wall / 1e6:6.2f} M edges/s '
          f'({60 / wall:.0f} x real time at 2000 rpm)')


if __name__ == '__main__':
    main()

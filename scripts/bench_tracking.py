#!/usr/bin/env python3
"""Benchmark (not a test): cost of the order trackers against baselines timed in the same run.

- streaming: ``StreamingTracker.push`` fed batches of 100 samples at 2 kHz, as the
  ``order_tracker`` node feeds it, against a plain per-sample pure-Python angle-domain tracker
  (below: trapezoidal angle, the same 7-point derivative, a sliding DFT over 2 revolutions kept
  as a running sum with the samples leaving the window subtracted, one estimate per hop) on
  the same signal.  Bar (issue 12): ratio <= 0.2.  Both trackers' 2nd-order estimates are
  compared, to show that the baseline does the same work.
- offline: ``track(method=...)`` in samples/s and as a multiple of the tacho's 2 kHz.
- tacho: tooth edges -> 2 kHz speed, in edges/s and as a multiple of real time.

Each figure is the least process CPU time of ``--repeat`` runs (the machine is shared: CPU
time does not count the time other processes hold the core); the load average is printed.
"""
import argparse
import cmath
from collections import deque
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros.measure.pickup import WheelSpec, edge_times  # noqa: E402
from dmf_cpva_ros.measure.tacho import reconstruct_speed  # noqa: E402
from dmf_cpva_ros.tracking import D7, StreamingTracker, track  # noqa: E402

FS = 2000.0
BATCH = 100


class PlainTracker:
    """The baseline: a straightforward per-sample sliding DFT in pure Python (floats, cmath,
    deques), order ``k`` over ``revs`` revolutions, an estimate every ``hop`` seconds."""

    def __init__(self, k=2.0, revs=2.0, hop=0.01, fs=FS):
        self.k = k
        self.window = 2.0 * math.pi * revs
        self.hop = hop
        self.fs = fs
        self.coef = [float(c) * fs for c in D7]
        self.stencil = deque(maxlen=7)            # (t, omega, theta)
        self.win = deque()                        # (theta, contribution)
        self.s = 0j
        self.theta = 0.0
        self.last = None
        self.th_prev = None
        self.next_out = None
        self.out_t, self.out_a = [], []

    def push(self, t, omega):
        for ti, wi in zip(t.tolist(), omega.tolist()):
            if self.last is not None:
                t_l, w_l = self.last
                self.theta += 0.5 * (wi + w_l) * (ti - t_l)
            self.last = (ti, wi)
            st = self.stencil
            st.append((ti, wi, self.theta))
            if len(st) < 7:
                continue
            c = self.coef
            a = (c[0] * st[0][1] + c[1] * st[1][1] + c[2] * st[2][1] + c[4] * st[4][1]
                 + c[5] * st[5][1] + c[6] * st[6][1])
            tc, _, thc = st[3]
            if self.th_prev is None:
                self.th_prev = thc
                self.next_out = tc
                continue
            contrib = a * cmath.exp(-1j * self.k * thc) * (thc - self.th_prev)
            self.th_prev = thc
            self.s += contrib
            self.win.append((thc, contrib))
            full = False
            while self.win[0][0] <= thc - self.window:
                self.s -= self.win.popleft()[1]
                full = True
            if tc >= self.next_out:
                if full:
                    self.out_t.append(tc)
                    self.out_a.append(2.0 * abs(self.s) / self.window)
                self.next_out += self.hop


def signal(duration):
    t = np.arange(int(duration * FS)) / FS
    W = 2000 * math.pi / 30 + 50 * np.sin(2 * math.pi * t / 60)
    theta = np.concatenate([[0], np.cumsum(0.5 * (W[1:] + W[:-1]) / FS)])
    omega = W + 1.0 * np.cos(2 * theta) + 0.1 * np.cos(4 * theta)
    return t, theta, omega


def best(fn, repeat):
    """Least process CPU time of ``repeat`` runs (CPU time, not wall: on a shared machine the
    wall clock also counts the time other processes hold the core)."""
    cpu = []
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        cpu.append(time.process_time() - t0)
    return min(cpu), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0, help='signal for the streaming pair')
    ap.add_argument('--repeat', type=int, default=5)
    args = ap.parse_args()
    print(f'machine: {os.cpu_count()} cores, load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    t, theta, omega = signal(max(args.seconds, 10.0))
    m = len(t)

    def run_streaming():
        tr = StreamingTracker((2.0,), fs=FS)
        parts = [tr.push(t[i:i + BATCH], omega[i:i + BATCH]) for i in range(0, m, BATCH)]
        return (np.concatenate([p.t for p in parts]),
                np.concatenate([p.order(2.0) for p in parts]))

    def run_plain():
        tr = PlainTracker()
        for i in range(0, m, BATCH):
            tr.push(t[i:i + BATCH], omega[i:i + BATCH])
        return np.array(tr.out_t), np.array(tr.out_a)

    run_streaming()                                    # warm-up (imports, caches)
    # interleaved, so that both see the same load on the shared machine; the least of each
    plain, stream = [], []
    for _ in range(args.repeat):
        plain.append(best(run_plain, 1))
        stream.append(best(run_streaming, 1))
    w_plain, (pt, pa) = min(plain, key=lambda x: x[0])
    w_stream, (st, sa) = min(stream, key=lambda x: x[0])
    us_plain, us_stream = w_plain / m * 1e6, w_stream / m * 1e6
    near = np.clip(np.searchsorted(st, pt), 0, len(st) - 1)
    sel = (pt > 1.0) & (np.abs(st[near] - pt) < 0.2 * 60 / 2000)
    agree = np.median(np.abs(pa[sel] / sa[near[sel]] - 1)) * 100
    print(f'streaming (batches of {BATCH} at 2 kHz): {us_stream:6.3f} us/sample; plain '
          f'per-sample Python tracker on the same {m} samples: {us_plain:6.3f} us/sample')
    print(f'  ratio streaming / plain = {us_stream / us_plain:.3f} (bar <= 0.2); order-2 '
          f'estimates of the two agree within {agree:.3f} % (median)')
    # the bar's "same estimates as now": the former implementation (test/streaming_reference)
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
    from streaming_reference import ReferenceStreamingTracker
    ref = ReferenceStreamingTracker((2.0,), fs=FS)
    parts = [ref.push(t[i:i + BATCH], omega[i:i + BATCH]) for i in range(0, m, BATCH)]
    rt, ra = np.concatenate([p.t for p in parts]), np.concatenate([p.order(2.0) for p in parts])
    same = len(rt) == len(st) and np.allclose(rt, st, rtol=0, atol=1e-9)
    dev = np.abs(sa / ra - 1).max() * 100 if same else float('nan')
    print(f'  against the former implementation (test/streaming_reference.py) on the same '
          f'signal: {"the same " + str(len(st)) + " windows" if same else "DIFFERENT windows"}, '
          f'largest amplitude deviation {dev:.2e} % (bar 0.1 %)')
    print(f'  streaming throughput {m / w_stream / 1e6:.2f} M samples/s = '
          f'{m / w_stream / FS:.0f} x the 2 kHz tacho rate')
    tl, _, wl = signal(600.0)                          # 1.2 M samples
    n = len(tl)
    for method in ('angle', 'vold_kalman', 'streaming'):
        wall, _ = best(lambda m=method: track(tl, wl, orders=(2.0,), method=m), 1)
        print(f'offline {method:12s}: {n / wall / 1e6:6.2f} M samples/s = '
              f'{n / wall / FS:7.0f} x the tacho rate ({n} samples, {wall:.2f} s)')
    t61, th61, w61 = signal(61.0)
    tf = np.arange(int(60 * 20000)) / 20000.0
    thf = np.interp(tf, t61, th61)
    wf = np.interp(tf, t61, w61)
    edges, _ = edge_times(tf, thf, wf, WheelSpec(teeth=133, clock_hz=20e6))
    wall, _ = best(lambda: reconstruct_speed(edges, 133), 1)
    print(f'tacho 133 teeth: {len(edges) / wall / 1e6:6.2f} M edges/s '
          f'({60 / wall:.0f} x real time at 2000 rpm)')


if __name__ == '__main__':
    main()

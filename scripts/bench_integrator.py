#!/usr/bin/env python3
"""Benchmark (not a test): the 11-DOF + bifilar run-up (1000 -> 3500 rpm in 17 s).

Reports simulated seconds per wall second of the package's fixed-step Verlet integrator and of
a plain scipy ``solve_ivp`` RK45 integration of the *same* compiled right-hand side, in the same
run, and the error of both against a tight-tolerance DOP853 reference in the 2nd-order J10
amplitude (sliding 2-revolution windows of the primary-flywheel angle).
Usage: python scripts/bench_integrator.py [--config config/driving_bifilar.yaml] [--rtol 1e-6]
"""
import argparse
import math
import os
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros.config import load_config  # noqa: E402
from dmf_cpva_ros.model import kernel  # noqa: E402
from dmf_cpva_ros.model.analysis import order_track  # noqa: E402
from dmf_cpva_ros.model.chain import Model, profile_table  # noqa: E402


def make_model(cfg):
    model = Model(cfg)
    times, speeds, amp, hz, duration = profile_table(cfg, 'runup')
    model.set_profile(times, speeds, amp, hz)
    model.reset(speeds[0])
    return model, duration


def scipy_run(cfg, method, rtol, atol, t_eval):
    model, duration = make_model(cfg)
    P = model.params()
    n_aux = model.n_aux
    fun = lambda t, y: kernel.rhs_vector(t, y, P, n_aux)  # noqa: E731
    fun(0.0, model.state.copy())
    t0 = time.perf_counter()
    sol = solve_ivp(fun, (0.0, duration), model.state.copy(), method=method, rtol=rtol,
                    atol=atol, t_eval=t_eval)
    wall = time.perf_counter() - t0
    if not sol.success:
        raise SystemExit(f'solve_ivp {method} failed: {sol.message}')
    acc = np.array([fun(t, y)[model.n:2 * model.n] for t, y in zip(sol.t, sol.y.T)])
    return sol.y[:model.n].T, acc, wall, duration, sol.nfev


def track(q, a, eng, gbx):
    idx, amp = order_track(q[:, eng], a[:, gbx], 2.0, revs=2.0, step_revs=1.0)
    return idx, amp


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--config', default=os.path.join(os.path.dirname(__file__), '..', 'config',
                                                     'driving_bifilar.yaml'))
    ap.add_argument('--rtol', type=float, default=1e-6, help='RK45 baseline tolerance')
    ap.add_argument('--ref-rtol', type=float, default=1e-9, help='DOP853 reference tolerance')
    args = ap.parse_args()
    cfg = load_config(args.config)
    eng, gbx = cfg.role('engine'), cfg.role('gearbox')

    model, duration = make_model(cfg)
    model.run(0.05)                          # JIT warm-up (and cache load)
    walls = []
    for _ in range(5):                       # the machine is shared: best and median of 5
        model, duration = make_model(cfg)
        res = model.run(duration)
        walls.append(res.wall_time)
    ours = min(walls)
    print(f'verlet  : {duration:.1f} s simulated in {ours:.3f} s wall (best of 5; median '
          f'{np.median(walls):.3f} s) = {duration / ours:7.1f} x real time '
          f'(median {duration / np.median(walls):.0f} x; dt = {model.default_dt() * 1e6:.1f} us)',
          flush=True)

    print(f'reference: DOP853 rtol {args.ref_rtol:g} on the same right-hand side ...', flush=True)
    q_ref, a_ref, wall_ref, _, nfev_ref = scipy_run(cfg, 'DOP853', args.ref_rtol,
                                                    args.ref_rtol, res.t)
    print(f'           {wall_ref:.1f} s wall, {nfev_ref} evaluations', flush=True)
    print(f'baseline: scipy RK45 rtol {args.rtol:g} on the same right-hand side ...', flush=True)
    q45, a45, wall45, _, nfev45 = scipy_run(cfg, 'RK45', args.rtol, args.rtol * 1e-2, res.t)
    print(f'RK45    : {duration:.1f} s simulated in {wall45:.2f} s wall = '
          f'{duration / wall45:7.2f} x real time ({nfev45} evaluations)')

    i_ref, amp_ref = track(q_ref, a_ref, eng, gbx)
    rpm = res.w[i_ref, eng] * 30 / math.pi
    keep = rpm > cfg.profiles['runup']['start_rpm'] + 20
    errs = {}
    peak = amp_ref[keep].max()
    # judged where the order is present (>= 10 % of its run-up peak): near its zeros a
    # relative error means nothing
    strong = keep & (amp_ref >= 0.1 * peak)
    for label, q, a in (('verlet', res.q, res.a), ('RK45', q45, a45)):
        idx, amp = track(q, a, eng, gbx)
        n = min(len(amp), len(amp_ref))
        rel = np.abs(amp[:n] - amp_ref[:n]) / amp_ref[:n]
        errs[label] = np.max(rel[strong[:n]])
        errs[label + '_peak'] = np.max(np.abs(amp[:n] - amp_ref[:n])[keep[:n]]) / peak
    print(f'\n2nd-order J10 amplitude over the run-up: '
          f'{amp_ref[keep].min():.2f} .. {peak:.2f} rad/s^2')
    print(f'max error against the reference where >= 10 % of the peak: '
          f'verlet {100 * errs["verlet"]:.3f} %, RK45 {100 * errs["RK45"]:.3f} %')
    print(f'max error anywhere, relative to the peak: verlet {100 * errs["verlet_peak"]:.3f} %, '
          f'RK45 {100 * errs["RK45_peak"]:.3f} %')
    print(f'speed-up over RK45: {wall45 / ours:.0f} x;  real-time factor {duration / ours:.0f} x')
    ok = duration / ours >= 100 and wall45 / ours >= 50 and errs['verlet'] < 0.005
    print('bars (>= 100 x real time, >= 50 x RK45, < 0.5 %): ' + ('met' if ok else 'NOT met'))


if __name__ == '__main__':
    main()

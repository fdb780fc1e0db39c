#!/usr/bin/env python3
"""Benchmark (not a test): the package's integrators against an independent anchor and a tight
reference, all in one run.

- Anchor: a plain compiled (numba) RK4 on an 11-DOF linear chain (the driving chain's inertias
  and shafts, the DMF as a linear spring) excited by four cylinders, each a Fourier series of
  orders 0.5 .. 12 of its crank angle, at a 50 us step; written here, not using the package.
- Kernel: ``Model.run`` of the 18 s run-up (1000 -> 3500 rpm) with each scheme (--methods),
  integration wall time only, best of ``--repeat``; the ratio to the anchor's simulated seconds
  per wall second.
- CLI: ``dmf-cpva simulate CONFIG --profile runup`` as a process (wall, with start-up and the
  .npz), and ``dmf-cpva simulate CONFIG --duration 1`` (process CPU time, warm cache).
- Accuracy: J8 and J10 order amplitudes 1..12 (2-revolution windows of the engine angle,
  stepped by one revolution; the *same* sample windows for every run, taken from the reference,
  so a window edge moving by one sample is not counted as an error) against scipy's DOP853 at
  rtol = atol = 1e-9 on the same right-hand side.  Two measures per order: the largest error
  relative to the reference amplitude where it is at least 10 % of its run-up peak ("strict"),
  and the largest error relative to that peak ("peak").  The reference of a config is cached
  in ``--ref-dir`` under a key of the config, profile and tolerance (about 10 min to build).
Usage: python scripts/bench_integrator.py [--config C ...] [--profile runup|idle] [--quick]
"""
import argparse
import hashlib
import inspect
import json
import math
import os
import resource
import subprocess
import sys
import time

# one BLAS thread, as the package's own processes have (dmf_cpva_ros/__init__.py): set before
# numpy loads OpenBLAS, whose idle threads otherwise spin on the second core after each
# matrix product and slow the timed kernels here by up to 1.5 x
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
sys.path.insert(0, ROOT)
from dmf_cpva_ros.config import load_config, read_raw  # noqa: E402
from dmf_cpva_ros.model import kernel  # noqa: E402
from dmf_cpva_ros.model.analysis import order_amplitude  # noqa: E402
from dmf_cpva_ros.model.chain import Model, profile_table  # noqa: E402

ORDERS = tuple(range(1, 13))


# -- the anchor: independent plain RK4 ---------------------------------------------------------
@nb.njit(cache=True)
def anchor_rhs(y, dy, J, K, C, cyl, phase, amp, ordr, c_load):
    n = J.shape[0]
    for k in range(n):
        dy[k] = y[n + k]
        dy[n + k] = 0.0
    for k in range(n - 1):
        tq = K[k] * (y[k] - y[k + 1]) + C[k] * (y[n + k] - y[n + k + 1])
        dy[n + k] -= tq
        dy[n + k + 1] += tq
    for c in range(cyl.shape[0]):
        th = y[cyl[c]] - phase[c]
        tq = amp[0]
        for h in range(1, amp.shape[0]):
            tq += amp[h] * math.sin(ordr[h] * th)
        dy[n + cyl[c]] += tq
    dy[2 * n - 1] -= c_load * y[2 * n - 1]
    for k in range(n):
        dy[n + k] /= J[k]


@nb.njit(cache=True)
def anchor_rk4(y, dt, n_steps, J, K, C, cyl, phase, amp, ordr, c_load):
    ns = y.shape[0]
    k1 = np.empty(ns)
    k2 = np.empty(ns)
    k3 = np.empty(ns)
    k4 = np.empty(ns)
    yt = np.empty(ns)
    for _ in range(n_steps):
        anchor_rhs(y, k1, J, K, C, cyl, phase, amp, ordr, c_load)
        for q in range(ns):
            yt[q] = y[q] + 0.5 * dt * k1[q]
        anchor_rhs(yt, k2, J, K, C, cyl, phase, amp, ordr, c_load)
        for q in range(ns):
            yt[q] = y[q] + 0.5 * dt * k2[q]
        anchor_rhs(yt, k3, J, K, C, cyl, phase, amp, ordr, c_load)
        for q in range(ns):
            yt[q] = y[q] + dt * k3[q]
        anchor_rhs(yt, k4, J, K, C, cyl, phase, amp, ordr, c_load)
        for q in range(ns):
            y[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])


def anchor_once(sim=2.0):
    """Simulated seconds per wall second of the anchor (one run; the first call compiles)."""
    J = np.array([0.006, 0.001, 0.003, 0.003, 0.003, 0.003, 0.0015, 0.12, 0.06, 0.02, 1.0])
    K = np.array([1.5e5, 3e5, 3e5, 3e5, 3e5, 3e5, 8e5, 600.0, 8e3, 200.0])
    C = np.array([3.0, 6.0, 6.0, 6.0, 6.0, 6.0, 16.0, 0.5, 0.16, 2.0])
    cyl = np.array([2, 3, 4, 5])
    phase = np.array([0.0, math.pi, 3 * math.pi, 2 * math.pi])
    ordr = np.arange(0.0, 12.01, 0.5)
    amp = 40.0 / (1.0 + ordr)
    amp[0] = 20.0
    dt = 50e-6
    y = np.zeros(22)
    y[11:] = 200.0
    t0 = time.perf_counter()
    anchor_rk4(y, dt, int(round(sim / dt)), J, K, C, cyl, phase, amp, ordr, 0.4)
    wall = time.perf_counter() - t0
    if not np.all(np.isfinite(y)):
        raise SystemExit('anchor diverged')
    return sim / wall


# -- the package ---------------------------------------------------------------------------------
def make_model(cfg, profile):
    model = Model(cfg)
    times, speeds, amp, hz, duration = profile_table(cfg, profile)
    model.set_profile(times, speeds, amp, hz)
    model.reset(speeds[0])
    return model, duration


def kernel_rates(cfg, profile, methods, repeat):
    """Best of ``repeat`` of the anchor and of each method's run-up, interleaved (anchor,
    then each method, ``repeat`` times) so that a burst of load on this shared machine hits
    the baseline and the kernels alike.  Returns (anchor rate, {method: (rate, dt, result)})
    in simulated seconds per wall second."""
    anchor_once(0.01)
    for method in methods:
        make_model(cfg, profile)[0].run(0.05, method=method)      # kernel load / build
    best_anchor, best = 0.0, {m: (math.inf, None) for m in methods}
    for _ in range(repeat):
        best_anchor = max(best_anchor, anchor_once())
        for method in methods:
            model, duration = make_model(cfg, profile)
            res = model.run(duration, method=method)
            if res.wall_time < best[method][0]:
                best[method] = (res.wall_time, res)
    return best_anchor, {m: (duration / best[m][0], make_model(cfg, profile)[0].default_dt(m),
                             best[m][1]) for m in methods}


def ref_key(config_path, profile, rtol):
    """Cache key: the merged YAML of the config (its base chain resolved), the profile, the
    tolerance and the source of the right-hand side's functions (a changed right-hand side
    builds a new reference; a changed integrator or its step settings do not: of the solver
    section only the output rate, the reference's sample times, enters)."""
    raw = read_raw(config_path)
    solver = raw.pop('solver', None) or {}
    raw['output_rate'] = solver.get('output_rate')
    raw = json.dumps(raw, sort_keys=True, default=str)
    src = hashlib.sha1(''.join(
        inspect.getsource(getattr(kernel, name).py_func)
        for name in ('profile_ref', 'bouc_wen_rate', 'cyl_torque', 'rhs_a', 'rhs_vector')
    ).encode()).hexdigest()
    return hashlib.sha1(repr((raw, profile, rtol, src)).encode()).hexdigest()[:12]


def reference(cfg, config_path, profile, rtol, ref_dir):
    """DOP853 at rtol = atol on the package's right-hand side, sampled at the output times;
    cached in ``ref_dir`` under :func:`ref_key`."""
    model, duration = make_model(cfg, profile)
    rate = cfg.solver['output_rate']
    t_eval = np.arange(int(round(duration * rate))) / rate
    key = ref_key(config_path, profile, rtol)
    path = os.path.join(ref_dir, f'ref_{cfg.name}_{profile}_{key}.npz')
    if os.path.exists(path):
        data = np.load(path)
        return data['y'], data['a'], float(data['wall']), path
    from scipy.integrate import solve_ivp
    P = model.params()
    fun = lambda t, y: kernel.rhs_vector(t, y, P, model.n_aux)  # noqa: E731
    fun(0.0, model.state.copy())
    print(f'  building the DOP853 reference for {cfg.name} ({profile}) ...', flush=True)
    t0 = time.perf_counter()
    sol = solve_ivp(fun, (0.0, t_eval[-1]), model.state.copy(), method='DOP853', rtol=rtol,
                    atol=rtol, t_eval=t_eval)
    if not sol.success:
        raise SystemExit(f'DOP853 failed: {sol.message}')
    acc = np.array([fun(t, y)[model.n:2 * model.n] for t, y in zip(sol.t, sol.y.T)])
    wall = time.perf_counter() - t0
    os.makedirs(ref_dir, exist_ok=True)
    np.savez(path, y=sol.y.T, a=acc, wall=wall)
    return sol.y.T, acc, wall, path


class OrderErrors:
    """Order amplitudes on fixed sample windows of the reference's engine angle."""

    def __init__(self, cfg, profile, y_ref, a_ref):
        n = cfg.n
        self.eng, self.gbx = cfg.role('engine'), cfg.role('gearbox')
        th = y_ref[:, self.eng]
        starts = np.arange(th[0], th[-1] - 4 * math.pi, 2 * math.pi)
        self.wins = [(int(np.searchsorted(th, a)), int(np.searchsorted(th, a + 4 * math.pi)))
                     for a in starts]
        rpm = np.array([y_ref[(i0 + i1) // 2, n + self.eng] for i0, i1 in self.wins]) * 30 / \
            math.pi
        self.keep = rpm > rpm[0] + 20 if profile == 'runup' else np.ones(len(rpm), bool)
        self.ref = {(ch, k): self.amps(y_ref[:, :n], a_ref, ch, k)
                    for ch in (self.eng, self.gbx) for k in ORDERS}

    def amps(self, q, a, ch, k):
        return np.array([order_amplitude(q[i0:i1, self.eng], a[i0:i1, ch], float(k))
                         for i0, i1 in self.wins])

    def errors(self, res):
        """{(channel name, order): (strict, peak)} relative errors."""
        out = {}
        for ch, name in ((self.eng, 'J8'), (self.gbx, 'J10')):
            for k in ORDERS:
                ar = self.ref[ch, k]
                ae = self.amps(res.q, res.a, ch, k)
                peak = ar[self.keep].max()
                strong = self.keep & (ar >= 0.1 * peak)
                d = np.abs(ae - ar)
                out[name, k] = (float(np.max(d[strong] / ar[strong])),
                                float(np.max(d[self.keep]) / peak))
        return out


def cli_runs(config, method, repeat=3):
    """(wall of the run-up process [s], best of ``repeat``; process CPU of a 1 s simulation
    [s])."""
    exe = [sys.executable, '-m', 'dmf_cpva_ros.cli', 'simulate', config, '--method', method,
           '--out', os.path.join(ROOT, 'out', 'bench_integrator', 'cli.npz')]
    os.makedirs(os.path.join(ROOT, 'out', 'bench_integrator'), exist_ok=True)
    # as an installed command runs: with its modules' bytecode cached (a shell that sets
    # PYTHONDONTWRITEBYTECODE would have the package's modules compiled again in every
    # process, about 30 ms here)
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONDONTWRITEBYTECODE'}
    subprocess.run(exe + ['--duration', '0.1'], check=True, capture_output=True,
                   env=env)                                                   # warm caches
    wall = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(exe + ['--profile', 'runup'], check=True, capture_output=True, env=env)
        wall = min(wall, time.perf_counter() - t0)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(exe + ['--duration', '1'], check=True, capture_output=True, env=env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--config', action='append',
                    help='chain config (repeatable; default config/driving_bifilar.yaml)')
    ap.add_argument('--profile', default='runup', choices=('runup', 'idle'))
    ap.add_argument('--ref-rtol', type=float, default=1e-9, help='DOP853 reference tolerance')
    ap.add_argument('--ref-dir', default=os.path.join(ROOT, 'out', 'bench_integrator'))
    ap.add_argument('--methods', default='etd4,rk4')
    ap.add_argument('--repeat', type=int, default=5)
    ap.add_argument('--no-accuracy', action='store_true', help='timings only')
    args = ap.parse_args()
    configs = args.config or [os.path.join(ROOT, 'config', 'driving_bifilar.yaml')]
    methods = args.methods.split(',')
    print(f'load average at start: {" ".join(f"{x:.2f}" for x in os.getloadavg())} '
          f'({os.cpu_count()} cores)', flush=True)
    for path in configs:
        cfg = load_config(path)
        print(f'\n{cfg.name}, profile {args.profile}:', flush=True)
        anchor, rates = kernel_rates(cfg, args.profile, methods, args.repeat)
        print(f'  anchor (plain numba RK4, 11 DOF + 4 cylinders x 24 harmonics, 50 us): '
              f'{anchor:.2f} x real time (best of {args.repeat}, interleaved with the kernels)',
              flush=True)
        results = {}
        for method in methods:
            rate, dt, res = rates[method]
            results[method] = res
            print(f'  kernel {method:6s}: dt = {dt * 1e6:6.2f} us, {rate:7.1f} x real time = '
                  f'{rate / anchor:5.1f} x the anchor (bar 20 x)', flush=True)
        if args.profile == 'runup':
            for method in methods:
                wall, cpu = cli_runs(path, method, args.repeat)
                sim = profile_table(cfg, 'runup')[4]
                print(f'  CLI    {method:6s}: run-up process {wall:.2f} s wall = '
                      f'{sim / wall:.1f} x real time = {sim / wall / anchor:.1f} x the anchor '
                      f'(bar 8 x); 1 s simulation {cpu:.2f} s process CPU (bar 1.5 s)',
                      flush=True)
        if args.no_accuracy:
            continue
        y_ref, a_ref, wall_ref, ref_path = reference(cfg, path, args.profile, args.ref_rtol,
                                                     args.ref_dir)
        print(f'  reference: DOP853 rtol {args.ref_rtol:g} ({wall_ref:.0f} s to build, '
              f'{os.path.relpath(ref_path, ROOT)})', flush=True)
        oe = OrderErrors(cfg, args.profile, y_ref, a_ref)
        print('  order amplitude error [%] against the reference, orders ' +
              ' '.join(f'{k:5d}' for k in ORDERS))
        for method in methods:
            errs = oe.errors(results[method])
            for name in ('J8', 'J10'):
                for i, label in enumerate(('strict', 'peak')):
                    row = ' '.join(f'{100 * errs[name, k][i]:5.2f}' for k in ORDERS)
                    print(f'  {method:6s} {name:3s} {label:6s}                               '
                          f'         {row}')
            j2 = errs['J10', 2]
            print(f'  {method:6s} J10 2nd order: strict {100 * j2[0]:.3f} %, peak '
                  f'{100 * j2[1]:.3f} % (bar 0.5 %: {"met" if j2[0] <= 0.005 else "NOT met"})')
            worst = max(v[0] for v in errs.values())
            worst_p = max(v[1] for v in errs.values())
            print(f'  {method:6s} worst: strict {100 * worst:.3f} %, peak {100 * worst_p:.3f} % '
                  f'(bar 0.5 %: {"met" if worst <= 0.005 else "NOT met"})', flush=True)
    print(f'\nload average at end: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')


if __name__ == '__main__':
    main()

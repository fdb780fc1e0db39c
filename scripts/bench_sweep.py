#!/usr/bin/env python3
"""Benchmark (not a test): `dmf-cpva sweep` with 2 worker processes against 1, same spec, same
run (bar, issue 12: >= 1.7x on 2 cores), and optionally the Dask LocalCluster engine.

Each engine runs the whole command (`.venv/bin/dmf-cpva sweep SPEC --workers N`) as a process,
wall time, alternating 1 / 2 workers ``--repeat`` times and keeping each one's best; the CSVs
of all runs must be identical.  Needs two idle cores to show the speed-up: the load average
before and after is printed with the ratio.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
SPEC = """name: bench_sweep
config: {config}
rpm: 1500
set:
  absorbers[0].target_order: null
parameters:
  absorbers[0].order: {{range: [1.8, 2.2], points: {n_order}}}
  dmf.K1: [450.0, 550.0, 650.0, 750.0]
responses: [j10_order, attenuation]
"""


def cli():
    exe = os.path.join(os.path.dirname(sys.executable), 'dmf-cpva')
    return [exe] if os.path.exists(exe) else [sys.executable, '-m', 'dmf_cpva_ros.cli']


def run(spec, out, extra):
    t0 = time.perf_counter()
    proc = subprocess.run(cli() + ['sweep', spec, '--out', out, '--no-plots'] + extra,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        sys.exit(f'bench_sweep: {" ".join(extra)} failed:\n{proc.stderr}{proc.stdout}')
    with open(os.path.join(out, 'sweep.csv')) as fh:
        return wall, fh.read()


def load():
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--cases', type=int, default=256,
                    help='cases of the spec (a multiple of 4; 256: about 5 s of work on one core)')
    ap.add_argument('--repeat', type=int, default=2)
    ap.add_argument('--dask', action='store_true', help='also time the Dask LocalCluster')
    args = ap.parse_args()
    # the specs and every run's output: removed at the end, failed or not
    with tempfile.TemporaryDirectory(prefix='bench_sweep_') as tmp:
        spec = os.path.join(tmp, 'spec.yaml')
        with open(spec, 'w') as fh:
            fh.write(SPEC.format(config=os.path.join(ROOT, 'config', 'driving_bifilar.yaml'),
                                 n_order=max(1, args.cases // 4)))
        one = os.path.join(tmp, 'one.yaml')
        with open(one, 'w') as fh:
            fh.write(SPEC.format(config=os.path.join(ROOT, 'config', 'driving_bifilar.yaml'),
                                 n_order=1).replace('[450.0, 550.0, 650.0, 750.0]', '[600.0]')
                     .replace('range: [1.8, 2.2]', 'range: [2.0, 2.0]'))
        n_cases = 4 * max(1, args.cases // 4)
        print(f'machine: nproc {os.cpu_count()}, load average before {load()}; spec: '
              f'{n_cases} steady cases of 3 s at 1500 rpm (order x DMF stiffness grid)')
        start_up = min(run(one, os.path.join(tmp, f'one_{k}'), ['--workers', '1'])[0]
                       for k in range(2))
        print(f'  one case, 1 worker: {start_up:6.2f} s wall (process start, imports, kernel '
              'load: the serial part of every run)', flush=True)
        runs = {'1': [], '2': []}
        csvs = set()
        for k in range(args.repeat):
            for w in ('1', '2'):
                wall, text = run(spec, os.path.join(tmp, f'w{w}_{k}'), ['--workers', w])
                runs[w].append(wall)
                csvs.add(text)
                print(f'  --workers {w}: {wall:6.2f} s wall (load {load()})', flush=True)
        if args.dask:
            wall, text = run(spec, os.path.join(tmp, 'dask'), ['--dask', '--workers', '2'])
            csvs.add(text)
            print(f'  --dask --workers 2: {wall:6.2f} s wall (LocalCluster start included)')
        w1, w2 = min(runs['1']), min(runs['2'])
        print(f'speed-up 2 workers / 1 worker = {w1 / w2:.2f}x (bar >= 1.7x); best of '
              f'{args.repeat}: {w1:.2f} s vs {w2:.2f} s; load average after {load()}')
        if w2 > start_up:
            ratio = (w1 - start_up) / (w2 - start_up)
            print(f'  the cases alone (the one-case run subtracted): {ratio:.2f}x')
        print(f'CSV identical across all runs: {len(csvs) == 1}')
        if len(csvs) != 1:
            sys.exit(1)


if __name__ == '__main__':
    main()

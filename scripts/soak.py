#!/usr/bin/env python3
"""Soak (not a test): --hours of simulated run-ups, accelerated, through simulator, tracker and
recorder as three processes.  Samples each process's resident memory every few seconds and
reports its growth after warm-up (the first 20 % of the run), the tracker's dropped samples,
and whether the bag opens and reads message for message with rosbags.
Usage: .venv/bin/python scripts/soak.py [--hours 1] [--out DIR] [--domain N]
"""
import argparse
import contextlib
import os
import re
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros import domains, pipeline  # noqa: E402
from dmf_cpva_ros.errors import DmfCpvaError  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
RUNUP_S = 18.0          # one run-up profile: 1 s settle + 17 s ramp


def rss_mb(pid):
    with open(f'/proc/{pid}/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\nUsage:')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--hours', type=float, default=1.0)
    ap.add_argument('--out', default=None)
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: one leased, free of other runs)')
    args = ap.parse_args()
    import importlib.util
    if importlib.util.find_spec('rclpy') is None:
        raise SystemExit(f'soak: error: this Python ({sys.executable}) has no rclpy: run it '
                         f"with the venv's, .venv/bin/python scripts/soak.py")
    try:
        with domains.lease() if args.domain is None else \
                contextlib.nullcontext(args.domain) as held:
            soak(args, int(held))
    except DmfCpvaError as err:
        raise SystemExit(f'soak: error: {err}') from None


def soak(args, domain):
    out = args.out or tempfile.mkdtemp(prefix='dmf_soak_')
    bag = os.path.join(out, 'soak_bag')
    if os.path.exists(bag):
        shutil.rmtree(bag)
    logs = os.path.join(out, 'logs')
    os.makedirs(logs, exist_ok=True)
    env = pipeline.ros_env(domain, os.path.join(logs, 'ros'))
    repeats = max(1, int(round(args.hours * 3600.0 / RUNUP_S)))
    rec = pipeline.Proc('bag_recorder', pipeline.params(
        output=bag, topics=['/dmf/speeds', '/clock'], compression='zstd', exit_on_idle=3.0),
        env, logs)
    trk = pipeline.Proc('order_tracker', pipeline.params(report='none', exit_on_idle=3.0),
                        env, logs)
    sim = pipeline.Proc('powertrain_sim', pipeline.params(
        config=os.path.join(ROOT, 'config', 'driving_bifilar.yaml'), profile='runup',
        repeat=repeats, rate=0.0, wait_for=2), env, logs)
    procs = {'powertrain_sim': sim, 'order_tracker': trk, 'bag_recorder': rec}
    mem = {k: [] for k in procs}
    t0 = time.monotonic()
    print(f'soak: {repeats} run-up(s) of {RUNUP_S:g} s ({repeats * RUNUP_S / 3600:.3f} h '
          f'simulated; --hours {args.hours:g} in whole run-ups) ...', flush=True)
    while sim.popen.poll() is None:
        time.sleep(5.0)
        for name, p in procs.items():
            try:
                mem[name].append((time.monotonic() - t0, rss_mb(p.popen.pid)))
            except (FileNotFoundError, ProcessLookupError):
                pass
    for p in procs.values():
        pipeline.check(p, p.wait(120))
    wall = time.monotonic() - t0
    m = re.search(r'profile finished: (\d+) samples', sim.output())
    published = int(m.group(1)) if m else -1
    got = re.search(r'order_tracker: (\d+) samples, (\d+) dropped, (\d+) gaps', trk.output())
    print(f'{published / 2000 / 3600:.3f} h simulated in {wall / 60:.1f} min wall '
          f'({published / 2000 / wall:.0f} x real time)')
    print(f'tracker: {got.group(1)} of {published} samples, {got.group(2)} dropped, '
          f'{got.group(3)} gaps')
    for name, series in mem.items():
        series = [(t, v) for t, v in series if v == v]        # drop reads of exited processes
        if len(series) < 5:
            continue
        warm = series[len(series) // 5][1]
        end = series[-1][1]
        print(f'{name:15s} RSS after warm-up {warm:7.1f} MB, at the end {end:7.1f} MB: '
              f'{100 * (end / warm - 1):+.1f} %')
    from rosbags.rosbag2 import Reader
    with Reader(bag) as r:
        n = sum(1 for _ in r.messages())
        counts = {c.topic: c.msgcount for c in r.connections}
    print(f'bag {bag}: rosbags reads {n} messages ({counts}); '
          f'{os.path.getsize(os.path.join(bag, "soak_bag_0.mcap")) / 1e6:.0f} MB')
    print(open(rec.log).read().strip().splitlines()[-1])


if __name__ == '__main__':
    main()

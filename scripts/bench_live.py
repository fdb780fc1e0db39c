#!/usr/bin/env python3
"""Benchmark (not a test) of the ROS 2 node suite; issue 4's bars.

1. real time: powertrain_sim (rate 1, steady 2000 rpm) + order_tracker for --minutes;
   CPU of both processes (from /proc, user + system) as a fraction of one core; dropped samples.
2. accelerated: the 18 s run-up as fast as possible, simulator -> DDS -> tracker; factor and
   dropped samples.
3. recorder offline: BagWriter throughput with 100-byte messages.
4. replay timing: bag_player at rate 1 on bags/idle_dmf (20 s), its timing error.
Discovery stays on this machine; a private ROS_DOMAIN_ID is used.
"""
import argparse
import os
import re
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros import pipeline  # noqa: E402
from dmf_cpva_ros.bag.writer import BagWriter  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
CLK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid):
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


def tracker_counts(text):
    m = re.search(r'order_tracker: (\d+) samples, (\d+) dropped, (\d+) gaps', text)
    return (int(m.group(1)), int(m.group(2)), int(m.group(3))) if m else (0, -1, -1)


def realtime(minutes, domain, log_dir):
    env = pipeline.ros_env(domain, os.path.join(log_dir, 'ros'))
    trk = pipeline.Proc('order_tracker', pipeline.params(exit_on_idle=3.0, report='none'),
                        env, log_dir)
    sim = pipeline.Proc('powertrain_sim', pipeline.params(
        config=os.path.join(ROOT, 'config', 'driving_bifilar.yaml'), profile='steady',
        rpm=2000.0, rate=1.0, duration=minutes * 60.0, wait_for=1), env, log_dir)
    time.sleep(8.0)                                     # start-up and JIT warm-up
    c0 = cpu_seconds(sim.popen.pid) + cpu_seconds(trk.popen.pid)
    w0 = time.monotonic()
    last = (c0, w0)
    while sim.popen.poll() is None:
        time.sleep(1.0)
        try:
            last = (cpu_seconds(sim.popen.pid) + cpu_seconds(trk.popen.pid), time.monotonic())
        except FileNotFoundError:
            break
    pipeline.check(sim, sim.wait(60))
    pipeline.check(trk, trk.wait(60))
    samples, dropped, gaps = tracker_counts(trk.output())
    cores = (last[0] - c0) / (last[1] - w0)
    print(f'real time, {minutes:g} min at 2000 rpm: simulator + tracker {cores:.3f} of a core; '
          f'{samples} samples per channel received, {dropped} dropped, {gaps} gaps')
    return cores, dropped


def accelerated(domain, log_dir):
    env = pipeline.ros_env(domain, os.path.join(log_dir, 'ros_fast'))
    trk = pipeline.Proc('order_tracker', pipeline.params(exit_on_idle=2.0, report='none'),
                        env, log_dir)
    sim = pipeline.Proc('powertrain_sim', pipeline.params(
        config=os.path.join(ROOT, 'config', 'driving_bifilar.yaml'), profile='runup',
        rate=0.0, wait_for=1), env, log_dir)
    pipeline.check(sim, sim.wait(300))
    pipeline.check(trk, trk.wait(60))
    text = open(sim.log).read()
    m = re.search(r'profile finished: (\d+) samples', text)
    # wall time of the run from the simulator's log stamps (first batch .. finished)
    stamps = [float(x) for x in re.findall(r'\[(\d+\.\d+)\]', text)]
    samples, dropped, gaps = tracker_counts(trk.output())
    sim_s = int(m.group(1)) / 2000.0
    wall = stamps[-1] - stamps[0]
    print(f'accelerated run-up: {sim_s:.1f} s simulated in {wall:.2f} s wall = '
          f'{sim_s / wall:.1f} x real time (incl. waiting for the tracker); {samples} samples '
          f'received, {dropped} dropped, {gaps} gaps')
    return sim_s / wall, dropped


def recorder_offline(tmp):
    payload = b'\x00\x01\x00\x00' + bytes(96)
    n = 200000
    with BagWriter(os.path.join(tmp, 'bench_bag')) as bag:
        bag.add_topic('/bench', 'std_msgs/msg/Float64MultiArray')
        t0 = time.perf_counter()
        for k in range(n):
            bag.write('/bench', payload, 1_000_000_000 + k * 1000)
        wall = time.perf_counter() - t0
    print(f'recorder offline: {n / wall / 1000:.0f} k messages/s (100-byte messages)')
    return n / wall


def replay_timing(domain, log_dir):
    env = pipeline.ros_env(domain, os.path.join(log_dir, 'ros_play'))
    trk = pipeline.Proc('order_tracker', pipeline.params(exit_on_idle=2.0, report='none'),
                        env, log_dir)
    ply = pipeline.Proc('bag_player', pipeline.params(
        bag=os.path.join(ROOT, 'bags', 'idle_dmf'), rate=1.0, wait_for=1), env, log_dir)
    pipeline.check(ply, ply.wait(120))
    pipeline.check(trk, trk.wait(60))
    line = [ln for ln in ply.output().splitlines() if 'timing error' in ln][-1]
    print('replay at rate 1: ' + line.split(': ', 1)[1])
    return float(re.search(r'max ([\d.]+) ms', line).group(1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--domain', type=int, default=170)
    args = ap.parse_args()
    log_dir = tempfile.mkdtemp(prefix='dmf_bench_')
    cores, dropped_rt = realtime(args.minutes, args.domain, log_dir)
    factor, dropped_fast = accelerated(args.domain + 1, log_dir)
    rate = recorder_offline(log_dir)
    err = replay_timing(args.domain + 2, log_dir)
    print(f'\nbars: real time < 0.3 core with 0 dropped: '
          f'{"met" if cores < 0.3 and dropped_rt == 0 else "NOT met"}; '
          f'accelerated >= 20 x with 0 dropped: '
          f'{"met" if factor >= 20 and dropped_fast == 0 else "NOT met"}; '
          f'recorder >= 100 k msg/s: {"met" if rate >= 1e5 else "NOT met"}; '
          f'replay error < 1 ms: {"met" if err < 1.0 else "NOT met"}')
    print(f'logs in {log_dir}')


if __name__ == '__main__':
    main()

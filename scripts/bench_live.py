#!/usr/bin/env python3
"""Benchmark (not a test): what the live pipeline costs against its physics (issue 12).

Marginal CPU per simulated second, a long run minus a short one so that start-up (imports,
numba cache loads, DDS discovery) cancels, all measured in this one run on this machine:

- pair, rate 1: ``powertrain_sim`` (steady 2000 rpm, config/driving_bifilar.yaml, real time) +
  ``order_tracker``, as processes; CPU (user + system) of each from ``wait4`` at its exit
- pair, rate 0: the same, as fast as possible
- baseline: ``dmf-cpva simulate`` of the same profile (the integration alone, via the CLI)
- core: in this process, ``LiveSimulator`` producing batches against ``simulate`` (no ROS)

It prints the ratios against the bars (pair at rate 1 <= 4x simulate; rate 1 <= 1.5x rate 0;
core <= 1.5x simulate; 0 dropped samples in the tracker's summary line) and the load average.
Each ROS run leases its own ROS_DOMAIN_ID (dmf_cpva_ros.domains); discovery stays on this
machine.  ``--issue4`` also runs the older figures (accelerated run-up, recorder, replay).
"""
import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
from dmf_cpva_ros import domains, pipeline  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
CONFIG = os.path.join(ROOT, 'config', 'driving_bifilar.yaml')
RPM = 2000.0


def wait_cpu(popen, timeout):
    """Wait for the child's exit; (exit status, its user + system CPU seconds)."""
    end = time.monotonic() + timeout
    while True:
        pid, status, usage = os.wait4(popen.pid, os.WNOHANG)
        if pid:
            popen.returncode = os.waitstatus_to_exitcode(status)
            return popen.returncode, usage.ru_utime + usage.ru_stime
        if time.monotonic() > end:
            popen.kill()
            pid, status, usage = os.wait4(popen.pid, 0)
            popen.returncode = -9
            return -9, usage.ru_utime + usage.ru_stime
        time.sleep(0.05)


def exited(popen):
    """Whether the child has ended, without reaping it (its CPU is read by wait_cpu: a
    Popen.poll() here reaped a short warm-up run's simulator that ended before the tracker's
    first sample, and wait4 then had no child to wait for)."""
    if popen.returncode is not None:
        return True
    info = os.waitid(os.P_PID, popen.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    return info is not None


CLK = os.sysconf('SC_CLK_TCK')


def proc_cpu(pid):
    """User + system CPU seconds of a running process (from /proc)."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


def tracker_counts(text):
    m = re.search(r'order_tracker: (\d+) samples, (\d+) dropped, (\d+) gaps', text)
    return (int(m.group(1)), int(m.group(2)), int(m.group(3))) if m else (0, -1, -1)


def pair_run(rate, duration, log_dir, executor='events', batch=None):
    """powertrain_sim + order_tracker for ``duration`` simulated seconds (``batch``: the
    simulator's samples per message, default its own); (CPU of the two processes [s],
    samples, dropped, gaps)."""
    with domains.lease() as dom:
        sub = os.path.join(log_dir, f'rate{rate:g}_{duration:g}s_{executor}')
        os.makedirs(sub, exist_ok=True)
        env = pipeline.ros_env(int(dom), os.path.join(sub, 'ros'))
        env['DMF_CPVA_EXECUTOR'] = executor
        trk = pipeline.Proc('order_tracker', pipeline.params(
            report='none', exit_at_end=True, exit_on_idle=pipeline.IDLE_FALLBACK), env, sub)
        sim = pipeline.Proc('powertrain_sim', pipeline.params(
            config=CONFIG, profile='steady', rpm=RPM, rate=float(rate),
            duration=float(duration), wait_for=1, wait_timeout=300.0,
            **({} if batch is None else {'batch': int(batch)})), env, sub)
        # CPU is counted from the first sample the tracker receives: start-up (imports, cache
        # loads, discovery, waiting for each other) varies by seconds here and never cancels
        # exactly; what follows (the run, the drain, the report) does between the two runs
        end = time.monotonic() + 300.0
        while 'receiving: first sample' not in trk.output():
            if exited(sim.popen) or exited(trk.popen) or time.monotonic() > end:
                break
            time.sleep(0.02)
        try:
            start_s, start_t = proc_cpu(sim.popen.pid), proc_cpu(trk.popen.pid)
        except OSError:
            start_s = start_t = 0.0
        code_s, cpu_s = wait_cpu(sim.popen, 300.0 + 3 * duration)
        code_t, cpu_t = wait_cpu(trk.popen, 120.0)
        cpu_s, cpu_t = cpu_s - start_s, cpu_t - start_t
        for p, code in ((sim, code_s), (trk, code_t)):
            if code != 0:
                raise SystemExit(f'bench_live: {p.name} failed (exit {code}): {p.last_line()} '
                                 f'(log {p.log})')
        samples, dropped, gaps = tracker_counts(trk.output())
        m = re.search(r'the integration ([0-9.]+) CPU s', sim.output())
        integ = float(m.group(1)) if m else float('nan')
        return cpu_s + cpu_t, samples, dropped, gaps, cpu_s, cpu_t, integ


INTEGRATION = """
import sys, time
from dmf_cpva_ros.config import load_config
from dmf_cpva_ros.model.chain import simulate
cfg = load_config(sys.argv[1])
t0 = time.process_time()
simulate(cfg, 'steady', rpm=float(sys.argv[2]), duration=float(sys.argv[3]))
print(time.process_time() - t0)
"""


def simulate_cpu(duration, out_dir, cli=True):
    """CPU [s] of one ``dmf-cpva simulate`` process of the steady profile (``cli``: the
    command, which also writes the compressed .npz; else a process that only integrates:
    the same ``simulate`` call the command makes, timed inside that process: the model build,
    cache load and integration, without the interpreter's start-up)."""
    if cli:
        cmd = pipeline.executable('dmf-cpva') + [
            'simulate', CONFIG, '--profile', 'steady', '--rpm', str(RPM), '--duration',
            str(duration), '--out', os.path.join(out_dir, f'sim_{duration:g}.npz')]
    else:
        cmd = [sys.executable, '-c', INTEGRATION, CONFIG, str(RPM), str(duration)]
    if cli:
        popen = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        code, cpu = wait_cpu(popen, 600.0)
        if code != 0:
            raise SystemExit(f'bench_live: dmf-cpva simulate failed (exit {code})')
        return cpu
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600.0)
    if proc.returncode != 0:
        raise SystemExit(f'bench_live: simulate failed: {proc.stderr[-300:]}')
    return float(proc.stdout.split()[-1])


def core_ratio(duration, repeats=3):
    """In-process: CPU of LiveSimulator producing 100-sample batches over the profile against
    ``simulate`` of the same profile; the smallest of ``repeats`` each, alternated."""
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    from dmf_cpva_ros.model.chain import simulate

    cfg = load_config(CONFIG)

    def live():
        sim = LiveSimulator(cfg, 'steady', rpm=RPM, duration=duration)
        t0 = time.process_time()
        while sim.next_batch(100) is not None:
            pass
        return time.process_time() - t0

    def bare():
        t0 = time.process_time()
        simulate(cfg, 'steady', rpm=RPM, duration=duration)
        return time.process_time() - t0

    live(), bare()                                         # compile / load the kernels
    lv, bs = [], []
    for _ in range(repeats):
        bs.append(bare())
        lv.append(live())
    return min(lv), min(bs)


def marginal(short, long_, f):
    return (f(long_) - f(short)) / (long_ - short)


def issue4(log_dir):
    """The older figures: accelerated run-up, recorder offline, replay timing."""
    from dmf_cpva_ros.bag.writer import BagWriter
    with domains.lease() as dom:
        env = pipeline.ros_env(int(dom), os.path.join(log_dir, 'ros_fast'))
        trk = pipeline.Proc('order_tracker', pipeline.params(
            report='none', exit_at_end=True, exit_on_idle=pipeline.IDLE_FALLBACK), env, log_dir)
        sim = pipeline.Proc('powertrain_sim', pipeline.params(
            config=CONFIG, profile='runup', rate=0.0, wait_for=1), env, log_dir)
        pipeline.run_all([sim, trk], 600.0, 'accelerated run-up')
        text = open(sim.log).read()
        n = int(re.search(r'profile finished: (\d+) samples', text).group(1))
        stamps = [float(x) for x in re.findall(r'\[(\d+\.\d+)\]', text)]
        _, dropped, gaps = tracker_counts(trk.output())
        wall = stamps[-1] - stamps[0]
        print(f'accelerated run-up: {n / 2000.0:.1f} s simulated in {wall:.2f} s wall = '
              f'{n / 2000.0 / wall:.1f} x real time; {dropped} dropped, {gaps} gaps')
    payload = b'\x00\x01\x00\x00' + bytes(96)
    count = 200000
    with BagWriter(os.path.join(log_dir, 'bench_bag')) as bag:
        bag.add_topic('/bench', 'std_msgs/msg/Float64MultiArray')
        t0 = time.perf_counter()
        for k in range(count):
            bag.write('/bench', payload, 1_000_000_000 + k * 1000)
        wall = time.perf_counter() - t0
    print(f'recorder offline: {count / wall / 1000:.0f} k messages/s (100-byte messages)')
    with domains.lease() as dom:
        env = pipeline.ros_env(int(dom), os.path.join(log_dir, 'ros_play'))
        trk = pipeline.Proc('order_tracker', pipeline.params(
            report='none', exit_at_end=True, exit_on_idle=pipeline.IDLE_FALLBACK), env, log_dir)
        ply = pipeline.Proc('bag_player', pipeline.params(
            bag=os.path.join(ROOT, 'bags', 'idle_dmf'), rate=1.0, wait_for=1), env, log_dir)
        pipeline.run_all([ply, trk], 300.0, 'replay')
        line = [ln for ln in ply.output().splitlines() if 'timing error' in ln][-1]
        print('replay at rate 1: ' + line.split(': ', 1)[1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--short', type=float, default=4.0, help='short run [simulated s]')
    ap.add_argument('--long', type=float, default=34.0, help='long run [simulated s]')
    ap.add_argument('--repeat', type=int, default=5,
                    help='runs of the integration baseline (the median is taken)')
    ap.add_argument('--executor', choices=('events', 'single'), default='events',
                    help="the nodes' executor (DMF_CPVA_EXECUTOR): events (the default) or "
                         "single (rclpy's Python SingleThreadedExecutor, for a comparison)")
    ap.add_argument('--batch', type=int, default=None,
                    help="the simulator's samples per message (default: its own)")
    ap.add_argument('--issue4', action='store_true', help='also the older issue-4 figures')
    args = ap.parse_args()
    if not 0 < args.short < args.long:
        raise SystemExit('bench_live: need 0 < --short < --long')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    log_dir = tempfile.mkdtemp(prefix='dmf_bench_live_')
    load0 = os.getloadavg()
    cpu_count = os.cpu_count()
    print(f'machine: {cpu_count} CPUs, load average {load0[0]:.2f} {load0[1]:.2f} '
          f'{load0[2]:.2f} at the start; profile steady {RPM:g} rpm, '
          f'{os.path.basename(CONFIG)}; marginal = (run of {args.long:g} s - run of '
          f'{args.short:g} s) / {args.long - args.short:g} s')
    # warm the caches: the integrator's and, through one short pair run, the pickup, tacho
    # and tracker kernels, which a first run on a machine builds (tens of seconds of CPU in
    # whichever run comes first, so that the marginals would not cancel start-up)
    simulate_cpu(1.0, log_dir)
    pair_run(0.0, 1.0, log_dir, args.executor)
    base = sorted(marginal(args.short, args.long, lambda d: simulate_cpu(d, log_dir, False))
                  for _ in range(max(1, args.repeat)))
    baseline = base[len(base) // 2]                              # the median
    cli = marginal(args.short, args.long, lambda d: simulate_cpu(d, log_dir))
    print(f'dmf-cpva simulate, integration only (its simulate() call in a process): '
          f'{baseline:.4f} CPU s per simulated s (median of {len(base)}: '
          f'{", ".join(f"{b:.4f}" for b in base)}); the command with its compressed .npz: '
          f'{cli:.4f}')
    pairs = {}
    for rate in (0.0, 1.0):
        runs = {d: pair_run(rate, d, log_dir, args.executor, args.batch)
                for d in (args.short, args.long)}
        cost = (runs[args.long][0] - runs[args.short][0]) / (args.long - args.short)
        sim_m = (runs[args.long][4] - runs[args.short][4]) / (args.long - args.short)
        trk_m = (runs[args.long][5] - runs[args.short][5]) / (args.long - args.short)
        int_m = (runs[args.long][6] - runs[args.short][6]) / (args.long - args.short)
        dropped = max(r[2] for r in runs.values())
        gaps = max(r[3] for r in runs.values())
        samples = runs[args.long][1]
        pairs[rate] = (cost, dropped)
        print(f'pair at rate {rate:g} ({args.executor} executor): {cost:.4f} CPU s per '
              f'simulated s (powertrain_sim {sim_m:.4f}, of which its integration {int_m:.4f}; '
              f'order_tracker {trk_m:.4f}); long run '
              f'{samples} samples, {dropped} dropped, {gaps} gaps (worst of both runs)')
    core_live, core_bare = core_ratio(12.0)
    print(f'core (in-process, 12 s): LiveSimulator {core_live:.3f} CPU s, simulate '
          f'{core_bare:.3f} CPU s = {core_live / core_bare:.2f} x')
    load1 = os.getloadavg()
    r1 = pairs[1.0][0] / baseline
    r10 = pairs[1.0][0] / pairs[0.0][0]
    dropped = max(p[1] for p in pairs.values())
    core = core_live / core_bare

    valid = baseline > 0 and all(p[0] > 0 for p in pairs.values()) and core_bare > 0

    def mark(ok):
        if not valid:   # a non-positive marginal: the runs' start-up did not cancel
            return 'not judged: a marginal is not positive'
        return 'met' if ok else 'NOT met'
    print(f'\nratios (simulate = its integration): pair at rate 1 / simulate = {r1:.2f} '
          f'(bar <= 4: {mark(r1 <= 4.0)}); '
          f'rate 1 / rate 0 = {r10:.2f} (bar <= 1.5: {mark(r10 <= 1.5)}); '
          f'pair at rate 0 / simulate = {pairs[0.0][0] / baseline:.2f}; '
          f'pair at rate 1 / the command with its .npz = {pairs[1.0][0] / cli:.2f}; '
          f'core / simulate = {core:.2f} (bar <= 1.5: {mark(core <= 1.5)}); '
          f'dropped samples {dropped} (bar 0: {mark(dropped == 0)})')
    print(f'load average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} '
          f'({cpu_count} CPUs); logs in {log_dir}')
    if args.issue4:
        issue4(log_dir)


if __name__ == '__main__':
    main()

#!/usr/bin/env python3
"""Benchmark (not a test): what the same work costs when it runs paced instead of back to back.

The floor under `bench_live.py`'s rate 1 / rate 0 ratio (docs/live_performance.md):

- ``work``: order_tracker's per-batch work (read a serialized /dmf/speeds batch, the dual
  streaming tracker, serialize its estimates) in this process, no ROS: CPU per batch back to
  back, and with a gap between batches, slept (``sleep``) or busy-waited (``spin``).
- ``ros``: a minimal rclpy pair (EventsExecutor, raw 100-sample batches as powertrain_sim
  publishes them, a subscriber that only reads them) paced at 20 Hz and as fast as possible:
  CPU per message of each process; on a leased ROS_DOMAIN_ID, localhost discovery.

Rounds alternate the cases; the least CPU of each case is printed (and the median).
"""
import argparse
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
sys.path.insert(0, ROOT)


def batches(seconds=12.0):
    """Serialized /dmf/speeds batches of the steady 2000 rpm run (driving_bifilar.yaml)."""
    from dmf_cpva_ros import topics
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    sim = LiveSimulator(load_config(os.path.join(ROOT, 'config', 'driving_bifilar.yaml')),
                        'steady', rpm=2000.0, duration=seconds)
    out = []
    while (b := sim.next_batch(100)) is not None:
        out.append(bytes(topics.pack_speeds(b.t, b.omega[0], b.omega[1], b.flags[0],
                                            b.flags[1])))
    return out


def work(cases, rounds):
    from dmf_cpva_ros import topics
    from dmf_cpva_ros.tracking import DualTracker, warm_kernel
    from dmf_cpva_ros.units import RPM_TO_RAD_S
    warm_kernel()
    msgs = batches()

    def trial(gap, mode):
        trk = DualTracker((2.0,), min_speed=300.0 * RPM_TO_RAD_S)
        per = []
        for raw in msgs:
            c0 = time.thread_time()
            t, om, fl = topics.unpack_speeds(topics.rows_from_cdr(raw))
            for row in trk.push_array(t, om, fl):
                topics.pack_order_estimate(row)
            per.append(time.thread_time() - c0)
            if gap and mode == 'sleep':
                time.sleep(gap)
            elif gap:
                end = time.perf_counter() + gap
                while time.perf_counter() < end:
                    pass
        return statistics.mean(per[20:])            # past the trackers' first window

    res = {c: [] for c in cases}
    for _ in range(rounds):
        for gap, mode in cases:
            res[(gap, mode)].append(trial(gap, mode))
    print(f"order_tracker's work per batch ({len(msgs)} batches a case, CPU of this thread):")
    for (gap, mode), v in res.items():
        what = 'back to back' if not gap else f'{gap * 1e3:g} ms {mode} between'
        print(f'  {what:24s} least {min(v) * 1e6:6.0f} us, '
              f'median {statistics.median(v) * 1e6:6.0f} us')


def ros_child(role, n, rate):
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    import numpy as np
    import rclpy
    from rclpy.duration import Duration
    from rclpy.experimental.events_executor import EventsExecutor
    from std_msgs.msg import Float64MultiArray

    from dmf_cpva_ros import topics
    from dmf_cpva_ros.nodes.common import STREAM_QOS
    rclpy.init()
    node = rclpy.create_node(f'bench_wakeup_{role}')
    ex = EventsExecutor(context=node.context)
    ex.add_node(node)
    if role == 'pub':
        pub = node.create_publisher(Float64MultiArray, '/bench_wakeup', STREAM_QOS)
        while pub.get_subscription_count() < 1:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        x = np.arange(500.0)
        c0, w0 = time.process_time(), time.monotonic()
        for k in range(n):
            raw = topics.encode_stack(x[:100] + k, x[100:200], x[200:300], x[300:400], x[400:])
            if rate > 0:                          # powertrain_sim's pacing
                due = w0 + (k + 1) * 0.05 / rate
                while (wait := due - time.monotonic()) > 0:
                    ex.spin_once(timeout_sec=min(wait, 0.1))
            else:
                ex.spin_once(timeout_sec=0.0)
            pub.publish(raw)
        print((time.process_time() - c0) / n, flush=True)
        pub.wait_for_all_acked(Duration(seconds=5.0))
    else:
        got, cpu = [0], []

        def cb(raw):
            got[0] += 1
            np.frombuffer(raw, dtype='<f8', offset=52)
            if got[0] in (1, n):
                cpu.append(time.process_time())
        node.create_subscription(Float64MultiArray, '/bench_wakeup', cb, STREAM_QOS, raw=True)
        while got[0] < n:
            ex.spin_once(timeout_sec=1.0)
        print((cpu[1] - cpu[0]) / (n - 1), flush=True)
    os._exit(0)          # an EventsExecutor is not destroyed (see nodes/common.py)


def ros(rounds):
    from dmf_cpva_ros import domains, pipeline
    res = {0.0: [], 1.0: []}
    for _ in range(rounds):
        for rate, n in ((0.0, 2000), (1.0, 300)):
            with domains.lease() as dom:
                env = pipeline.ros_env(int(dom))
                me = [sys.executable, os.path.abspath(__file__), '--child']
                sub = subprocess.Popen(me + ['sub', str(n), '0'], env=env, text=True,
                                       stdout=subprocess.PIPE)
                pub = subprocess.Popen(me + ['pub', str(n), str(rate)], env=env, text=True,
                                       stdout=subprocess.PIPE)
                p = float(pub.communicate(timeout=120)[0].split()[-1])
                s = float(sub.communicate(timeout=60)[0].split()[-1])
                res[rate].append((p, s))
    print('minimal rclpy pair, CPU per message (publisher process, subscriber process):')
    for rate, v in res.items():
        best = min(v, key=sum)
        what = 'as fast as possible' if rate == 0 else '20 Hz (rate 1)'
        print(f'  {what:20s} least {best[0] * 1e6:4.0f} + {best[1] * 1e6:4.0f} us '
              f'= {sum(best) * 20:.4f} CPU s per simulated s; median sum '
              f'{statistics.median(sum(x) for x in v) * 1e6:4.0f} us')


def main():
    if sys.argv[1:2] == ['--child']:
        role, n, rate = sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
        return ros_child(role, n, rate)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--mode', choices=('work', 'ros', 'both'), default='both')
    ap.add_argument('--rounds', type=int, default=3)
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    load = os.getloadavg()
    print(f'{os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}')
    if args.mode in ('work', 'both'):
        work([(0.0, '-'), (0.0005, 'spin'), (0.0025, 'spin'), (0.01, 'spin'), (0.05, 'spin'),
              (0.01, 'sleep'), (0.05, 'sleep')], args.rounds)
    if args.mode in ('ros', 'both'):
        ros(args.rounds)
    load = os.getloadavg()
    print(f'load average at the end {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}')


if __name__ == '__main__':
    main()

#!/usr/bin/env python3
"""Benchmark (not a test): `dmf-cpva bag repair`'s memory, the streaming version against the
one that held every salvaged message in memory (commit 5728c85, taken with `git show`).

A bag of ``--mb`` MB (Float64MultiArray batches of 4 kB of noise and /clock, uncompressed) is
cut as a SIGKILLed recorder leaves it (no metadata.yaml, the file ending in the middle of a
chunk); each version repairs it in a child, rounds interleaved, and the growth of the peak
RSS during the repair (getrusage in a fork of the child: an exec'd process's maxrss carries
the peak of the process it replaced) and the wall time are reported, best of the rounds.  The
two outputs are then compared message by message (mcap reader: topic, channel id, schema,
log and publish times, data) and byte for byte.

Usage: python scripts/bench_repair.py [--mb 250] [--rounds 3] [--dir DIR] [--reuse]
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY = sys.executable
OLD_COMMIT = '5728c85'       # the last one-pass repair


def build(src, mb, split=False):
    from dmf_cpva_ros.bag.cdr import encode_f64_array
    from dmf_cpva_ros.bag.importer import encode_clock
    from dmf_cpva_ros.bag.writer import BagWriter
    rng = np.random.default_rng(1)
    n = int(mb * 1e6 / (4096 + 60))
    if os.path.exists(src):
        shutil.rmtree(src)
    with BagWriter(src) as bag:
        bag.add_topic('/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
        bag.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for k in range(n):
            ns = 10**9 + k * 50_000_000
            bag.write('/dmf/speeds', encode_f64_array(rng.standard_normal(500),
                                                      (('rows', 5, 500), ('cols', 100, 100))), ns)
            bag.write('/clock', encode_clock(ns * 1e-9), ns)
    f = os.path.join(src, os.path.basename(src) + '_0.mcap')
    size = os.path.getsize(f)
    # a killed recorder: no metadata.yaml, the file cut in the middle of a chunk
    os.remove(os.path.join(src, 'metadata.yaml'))
    with open(f, 'r+b') as fh:
        fh.truncate(int(size * 0.93))
    return os.path.getsize(f)


CHILD = r"""
import importlib.util, os, resource, sys, time
which, src, out = sys.argv[1:4]
import dmf_cpva_ros.bag.repair as new
if which == 'old':
    spec = importlib.util.spec_from_file_location('dmf_cpva_ros.bag._repair_old', sys.argv[4])
    mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)
else:
    mod = new
# measured in a fork: an exec'd process's maxrss carries the peak of the process it replaced
pid = os.fork()
if pid == 0:
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    rep = mod.salvage(src, out, overwrite=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(which, base, peak, f'{wall:.2f}', rep.messages, rep.truncated, flush=True)
    os._exit(0)
sys.exit(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))
"""


def run(which, src, out, old):
    res = subprocess.run([PY, '-c', CHILD, which, src, out, old], capture_output=True,
                         text=True, check=True)
    w, base, peak, wall, n, trunc = res.stdout.split()
    return int(base) / 1024, int(peak) / 1024, float(wall), int(n)


def messages(bag):
    from mcap.reader import make_reader
    f = os.path.join(bag, os.path.basename(bag) + '_0.mcap')
    with open(f, 'rb') as fh:
        for schema, channel, m in make_reader(fh).iter_messages(log_time_order=False):
            yield channel.topic, channel.id, schema.name, m.log_time, m.publish_time, m.data


def compare(a, b):
    from itertools import zip_longest
    n = 0
    for x, y in zip_longest(messages(a), messages(b)):
        assert x == y, (n, x and x[:5], y and y[:5])
        n += 1
    fa = os.path.join(a, os.path.basename(a) + '_0.mcap')
    fb = os.path.join(b, os.path.basename(b) + '_0.mcap')
    same_bytes = open(fa, 'rb').read() == open(fb, 'rb').read()
    meta = [open(os.path.join(d, 'metadata.yaml')).read() for d in (a, b)]
    return n, same_bytes, meta[0] == meta[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--mb', type=float, default=250.0)
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--dir', help='work directory (default: a temporary one, removed)')
    ap.add_argument('--reuse', action='store_true', help='keep the damaged bag of --dir')
    args = ap.parse_args()
    work = args.dir or tempfile.mkdtemp(prefix='bench_repair_')
    old = os.path.join(work, 'repair_old.py')
    with open(old, 'w') as fh:
        fh.write(subprocess.run(['git', '-C', ROOT, 'show',
                                 f'{OLD_COMMIT}:dmf_cpva_ros/bag/repair.py'],
                                capture_output=True, text=True, check=True).stdout)
    src = os.path.join(work, 'big')
    f = os.path.join(src, 'big_0.mcap')
    size = os.path.getsize(f) if args.reuse and os.path.exists(f) else build(src, args.mb)
    print(f'source: {size / 1e6:.1f} MB truncated .mcap; load {os.getloadavg()}')
    best = {}
    for r in range(args.rounds):
        for which in (('old', 'new') if r % 2 == 0 else ('new', 'old')):
            os.makedirs(os.path.join(work, which), exist_ok=True)
            base, peak, wall, n = run(which, src, os.path.join(work, which, 'repaired'), old)
            print(f'  round {r} {which}: rss after imports {base:.0f} MiB, peak {peak:.0f} MiB '
                  f'(+{peak - base:.0f}), {wall:.1f} s, {n} messages', flush=True)
            b = best.get(which)
            if b is None or peak - base < b[1] - b[0]:
                best[which] = (base, peak, wall, n)
            bw = best[which]
            best[which] = (bw[0], bw[1], min(bw[2], wall), n)
    for which, (base, peak, wall, _n) in best.items():
        print(f'best {which}: peak {peak:.0f} MiB, +{peak - base:.0f} MiB over the imports, '
              f'{wall:.1f} s (best wall)')
    n, same_bytes, same_meta = compare(os.path.join(work, 'old', 'repaired'),
                                       os.path.join(work, 'new', 'repaired'))
    print(f'compared {n} messages: identical; .mcap byte for byte {same_bytes}, metadata.yaml '
          f'{same_meta}')
    print(f'load after {os.getloadavg()}')
    if not args.dir:
        shutil.rmtree(work)


if __name__ == '__main__':
    main()

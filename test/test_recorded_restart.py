"""A simulator started again into one recording on sim time (session 20's start/stop audit):
the recorder followed /clock back, the two runs interleaved in log-time order, `replay` lost
half of the batches as reordered and `track` said "message 80 holds a copy of message 0".
Now a new run's log times continue after the last run's: replay tracks both runs whole, and
track names the runs it cannot take together."""
import re
import signal
import subprocess

import numpy as np

from dmf_cpva_ros import pipeline, topics
from dmf_cpva_ros.bag.reader import BagReader

import procs


def test_two_runs_recorded_on_sim_time_follow_each_other(ros_env, tmp_path):
    bag = str(tmp_path / 'two_runs')
    rec = procs.Node('bag_recorder', ['--ros-args', '-p', f'output:={bag}',
                                      '-p', 'use_sim_time:=true'], ros_env)
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'report:=none'], ros_env)
    try:
        for _ in range(2):
            sim = procs.Node('powertrain_sim', [
                '--ros-args', '-p', 'config:=calibrated/idle_dmf.yaml', '-p', 'profile:=idle',
                '-p', 'duration:=3.0', '-p', 'rate:=4.0', '-p', 'wait_for:=2'], ros_env)
            code, text = sim.finish(timeout=300)
            assert code == 0, text
        trk.signal(signal.SIGINT)
        code, live = trk.finish()
        rec.signal(signal.SIGINT)
        code, text = rec.finish()
    finally:
        trk.signal(signal.SIGKILL)
        rec.signal(signal.SIGKILL)
    assert code == 0, text
    assert 'a new run of its source (run 2)' in text and '2 runs of the time source' in text
    made = int(re.search(r'(\d+) estimates', live).group(1))
    with BagReader(bag) as b:
        for topic in ('/dmf/speeds', '/clock', '/dmf/orders'):
            ns = [n for _, _, _, n, _ in b.messages([topic])]
            assert ns and np.all(np.diff(ns) >= 0), topic
        t0 = [float(topics.rows_from_cdr(bytes(raw))[0][0])
              for _, _, raw, _, _ in b.messages(['/dmf/speeds'])]
    assert sum(1 for a, b in zip(t0, t0[1:]) if b < a - 0.5) == 1       # one restart
    res = subprocess.run(pipeline.executable('dmf-cpva') + ['replay', bag], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    m = re.search(r'order_tracker: \d+ samples, 0 dropped, 0 gaps, (\d+) estimates .*2 runs of '
                  r'the source', res.stdout)
    assert m and int(m.group(1)) == made, (made, res.stdout)
    res = subprocess.run(pipeline.executable('dmf-cpva') + [
        'track', bag, '--out', str(tmp_path / 'o.csv')], capture_output=True, text=True,
        timeout=300)
    assert res.returncode == 2 and 'Traceback' not in res.stderr, res.stderr
    assert '/dmf/speeds holds 2 runs of its source: at message 60' in res.stderr, res.stderr
    assert 'dmf-cpva replay tracks each' in res.stderr

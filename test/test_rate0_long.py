"""A bag longer than the players' and subscribers' histories (1000 messages) played at rate 0
reaches the tracker and the recorder whole (session 20's interop audit: a 300 s recording
imported and replayed lost 55 % of its samples in the tracker, reported as dropped, and the
recorder wrote 1652 of its 6000 batches; both exited 0).  The player waits for its reliable
subscribers' acknowledgements every 250 messages at rate 0, and the suite's subscriptions keep
all (docs/ros_integration.md)."""
import math
import os
import re
import signal
import subprocess

import numpy as np
import pytest

from dmf_cpva_ros import pipeline, topics
from dmf_cpva_ros.bag.reader import BagReader

import procs

BATCHES = 6000                        # 300 s of 2 kHz samples in batches of 100
W = 1500.0 * math.pi / 30.0           # 1500 rpm [rad/s]
A = (1000.0, 250.0)                   # 2nd-order angular acceleration, J8 / J10 [rad/s^2]


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory):
    """A 300 s steady run at 1500 rpm written by rosbags (an independent writer): omega =
    W + A / (2 W) cos(2 W t), whose 2nd order has the amplitude A exactly."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    path = tmp_path_factory.mktemp('rate0') / 'long_dmf'
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection(topics.SPEEDS, topics.FLOAT_ARRAY, typestore=ts)
        zeros = np.zeros(100)
        for k in range(BATCHES):
            t = (k * 100 + np.arange(100)) / 2000.0
            w.write(c, int(round(t[-1] * 1e9)), topics.pack_speeds(
                t, W + A[0] / (2 * W) * np.cos(2 * W * t),
                W + A[1] / (2 * W) * np.cos(2 * W * t), zeros, zeros))
    return str(path)


def test_replay_at_rate_0_of_a_long_bag_loses_nothing(long_bag):
    res = subprocess.run(pipeline.executable('dmf-cpva') + ['replay', long_bag],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and 'Traceback' not in res.stderr, res.stdout + res.stderr
    m = re.search(r'order_tracker: (\d+) samples, (\d+) dropped, (\d+) gaps', res.stdout)
    assert m and m.groups() == (str(BATCHES * 100), '0', '0'), res.stdout
    # and the estimates are right: the table's 2nd order of J8 and J10 against A
    row = re.search(r'^\s*2nd order\s+([\d.]+)\s+([\d.]+)', res.stdout, re.M)
    assert row, res.stdout
    np.testing.assert_allclose([float(row.group(1)), float(row.group(2))], A, rtol=1e-3)


def test_recorder_gets_every_message_of_a_long_bag_played_at_rate_0(long_bag, ros_env,
                                                                     tmp_path):
    out = str(tmp_path / 'recorded')
    rec = procs.Node('bag_recorder', ['--ros-args', '-p', f'output:={out}',
                                      '-p', 'topics:=[/dmf/speeds]', '-p', 'exit_at_end:=true'],
                     ros_env)
    try:
        ply = subprocess.run(pipeline.executable('bag_player') + [
            '--ros-args', '-p', f'bag:={long_bag}', '-p', 'rate:=0.0', '-p', 'wait_for:=1',
            '-p', 'topics:=[/dmf/speeds]'], env=ros_env, capture_output=True, text=True,
            timeout=600)
        assert ply.returncode == 0, ply.stdout + ply.stderr
        assert f'{BATCHES} messages replayed' in ply.stdout, ply.stdout
        code, text = rec.finish(timeout=300)
    finally:
        rec.signal(signal.SIGINT)
    assert code == 0, text
    assert f'wrote {BATCHES} messages' in text, text
    with BagReader(out) as bag:
        t = np.concatenate([topics.unpack_speeds(topics.rows_from_cdr(bytes(raw)))[0]
                            for _, _, raw, _, _ in bag.messages([topics.SPEEDS])])
    np.testing.assert_array_equal(t, np.arange(BATCHES * 100) / 2000.0)
    assert os.path.isdir(out)

"""Integration of the live nodes with independent ROS code: parameters changed at run time from
another process, a source restarted under a running tracker, signals at start-up.  The input
comes from test/ros7_feeder.py (plain rclpy, message objects, none of the package's code), so
the expected estimates follow from closed forms: a speed w0 + A sin(2 w0 t) has a 2nd-order
acceleration of amplitude 2 w0 A.  Every wait is a condition with a deadline."""
import json
import math
import os
import signal
import subprocess
import sys

import numpy as np

from dmf_cpva_ros.topics import StreamCounts

from conftest import ROOT, config_path
import procs

FEEDER = os.path.join(ROOT, 'test', 'ros7_feeder.py')
BELOW_MIN = 8                      # flag bit 3 (README: below minimum speed)


def feed(plan, env, timeout=300):
    """Run the feeder's plan to its end; its output lines."""
    proc = subprocess.run([sys.executable, FEEDER, json.dumps(plan)], env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:]
    return proc.stdout.splitlines()


def estimates(path):
    return np.genfromtxt(path, delimiter=',', names=True)


def order2(rpm, amp):
    """The 2nd-order amplitude [rad/s^2] of the feeder's speed signal."""
    return 2.0 * rpm * 2.0 * math.pi / 60.0 * amp


def test_hop_and_min_rpm_changed_at_run_time_take_effect(ros_env, tmp_path):
    """hop and min_rpm are settable while running (not read-only): a change is applied from
    the next batch on, not only accepted.  1500 rpm throughout; after the change the estimates
    come every 10 ms instead of 20 ms and, min_rpm now 2000 rpm, carry the below-minimum
    flag; before it they are clean, 20 ms apart, and the 2nd order matches 2 w0 A."""
    csv = tmp_path / 'orders.csv'
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'exit_at_end:=true',
                                       '-p', 'report:=none', '-p', f'report_csv:={csv}'],
                     ros_env)
    try:
        lines = feed([{'matched': True},
                      {'run': 1500.0, 't0': 0.0, 'seconds': 2.0, 'order2': 0.5},
                      {'orders_until': 1.9},
                      {'set': {'hop': 0.01, 'min_rpm': 2000.0}},
                      {'run': 1500.0, 't0': 2.0, 'seconds': 2.0, 'order2': 0.5},
                      {'orders_until': 3.9}], ros_env)
        code, out = trk.finish()
    finally:
        trk.signal(signal.SIGINT)
    assert "set hop 0.01 True" in '\n'.join(lines) and "set min_rpm 2000.0 True" in \
        '\n'.join(lines), lines
    assert code == 0, out
    est = estimates(csv)
    t, flags = est['t_s'], est['flags'].astype(int)
    before, after = t < 1.9, t > 2.1
    assert before.sum() > 50 and after.sum() > 100
    np.testing.assert_allclose(np.diff(t[before]), 0.02, atol=1e-3)
    np.testing.assert_allclose(np.diff(t[after]), 0.01, atol=1e-3)
    assert np.all(flags[before] == 0)
    assert np.all(flags[after] & BELOW_MIN), flags[after]
    np.testing.assert_allclose(est['o2_J8_rad_s2'][before], order2(1500.0, 0.5), rtol=5e-3)


def test_an_integer_for_a_double_parameter_is_accepted_at_run_time(ros_env):
    """`ros2 param set /powertrain_sim rpm 3000` sends an integer: taken as 3000.0 rpm, as
    `-p rpm:=3000` is at start-up, not refused for its type; the same for the tracker."""
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=command', '-p', 'rpm:=1000.0', '-p', 'duration:=60.0',
        '-p', f'config:={config_path("driving_dmf.yaml")}'], ros_env)
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'report:=none'], ros_env)
    try:
        lines = '\n'.join(feed([{'matched': True},
                                {'set': {'rpm': 3000, 'rate': 2}, 'node': '/powertrain_sim'},
                                {'set': {'min_rpm': 1000, 'exit_on_idle': 600}}], ros_env))
        for name in ('rpm 3000', 'rate 2', 'min_rpm 1000', 'exit_on_idle 600'):
            assert f'set {name} True' in lines, lines
        sim.wait_line('commanded 3000 rpm')
    finally:
        for node in (sim, trk):
            node.signal(signal.SIGINT)
        (code_s, out_s), (code_t, out_t) = sim.finish(), trk.finish()
    assert code_s == 0 and code_t == 0, out_s + out_t

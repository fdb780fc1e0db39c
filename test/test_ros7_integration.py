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
    assert 'set hop 0.01 True' in '\n'.join(lines) and 'set min_rpm 2000.0 True' in \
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
        '--ros-args', '-p', 'profile:=command', '-p', 'rpm:=1000.0', '-p', 'duration:=900.0',
        '-p', f'config:={config_path("driving_dmf.yaml")}'], ros_env)
    # raced: 60 s of simulated time (30 s of wall once rate 2 is set) from the simulator's
    # start against the feeder's start and match on a loaded machine: a profile over before
    # the feeder's requests left no parameter service.  It runs until SIGINT now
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


def test_a_report_a_tracker_cannot_give_is_refused_at_run_time(ros_env):
    """A tracker started with report:=none (and no report_csv) keeps no estimates; ``ros2
    param set /order_tracker report auto`` was accepted and no report ever came.  It is
    refused now, with the reason; report none stays settable."""
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'report:=none'], ros_env)
    try:
        lines = '\n'.join(feed([{'matched': True}, {'set': {'report': 'none'}},
                                {'set': {'report': 'auto'}}], ros_env))
    finally:
        trk.signal(signal.SIGINT)
        code, out = trk.finish()
    assert "set report 'none' True" in lines, lines
    assert "set report 'auto' False report auto: this tracker keeps no estimates" in lines, \
        lines
    assert code == 0, out


def test_report_csv_is_written_also_without_an_estimate(ros_env, tmp_path):
    """A tracker stopped before any data (SIGTERM: nothing published its input) wrote no
    report_csv at all, so a script reading it failed on a missing file; it writes the header
    (the columns of its orders) and no row, under a temporary name renamed when complete."""
    csv = tmp_path / 'orders.csv'
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'orders:=[2.0, 4.0]',
                                       '-p', f'report_csv:={csv}'], ros_env)
    trk.wait_line('tracking orders')
    trk.signal(signal.SIGTERM)
    code, out = trk.finish()
    assert code == 0 and 'order_tracker: 0 samples' in out, out
    from dmf_cpva_ros.topics import order_fields
    assert csv.read_text() == ','.join(order_fields((2.0, 4.0))) + '\n'
    assert [p.name for p in tmp_path.iterdir() if p.name != 'ros_log'] == ['orders.csv']


def test_a_restarted_source_is_tracked_as_a_new_run(ros_env, tmp_path):
    """A simulator restarted under a running tracker (or a bag played again) starts its time
    at 0 again: the tracker takes it as a new run, with clean estimates two revolutions into
    it, instead of dropping every sample until the new time passes the old run's end.  Run 1:
    1500 rpm for 2 s; run 2: 2500 rpm from t = 0."""
    csv = tmp_path / 'orders.csv'
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'exit_at_end:=true',
                                       '-p', 'report:=none', '-p', f'report_csv:={csv}'],
                     ros_env)
    try:
        feed([{'matched': True},
              {'run': 1500.0, 't0': 0.0, 'seconds': 2.0, 'order2': 0.5},
              {'orders_until': 1.9},
              {'run': 2500.0, 't0': 0.0, 'seconds': 1.0, 'order2': 0.5},
              {'orders_until': 0.9, 'rpm_above': 2000.0}], ros_env)
        code, out = trk.finish()
    finally:
        trk.signal(signal.SIGINT)
        trk.finish()
    assert code == 0, out
    assert 'a new run of the source' in out and '2 runs of the source' in out, out
    est = estimates(csv)
    second = est[est['rpm'] > 2000.0]
    assert len(second) >= 40
    np.testing.assert_allclose(second['rpm'], 2500.0, rtol=1e-3)
    assert np.all(second['flags'] == 0)
    # the first estimate of the new run: its window (two revolutions) ends two revolutions
    # after the run's first sample, so its centre lies one revolution (+ one hop) after it
    assert second['t_s'][0] <= 60.0 / 2500.0 + 0.02 + 0.005
    np.testing.assert_allclose(second['o2_J8_rad_s2'], order2(2500.0, 0.5), rtol=5e-3)


def test_a_batch_going_back_is_counted_as_reordered_not_as_a_gap():
    """Continuity counts (what /diagnostics reports): a batch from the past is counted as
    reordered once; the next batch in order is contiguous, not 'dropped samples'."""
    fs = 2000.0
    counts = StreamCounts(fs)
    for start in (1.0, 0.8, 1.05):              # [s]: in order, 0.2 s back, in order again
        counts.add(start + np.arange(100) / fs)
    assert (counts.bad, counts.dropped, counts.gaps) == (1, 0, 0)
    counts.add(1.15 + np.arange(100) / fs)      # 0.05 s missing: 100 samples, one gap
    assert (counts.dropped, counts.gaps) == (100, 1)


EARLY_SIGNAL = r"""
import os, signal, sys, time
import rclpy
from dmf_cpva_ros.nodes import common
real_check = common.check_ros_args

def check_then_signal(argv):        # the signal lands between the argument check and rclpy.init
    real_check(argv)
    os.kill(os.getpid(), getattr(signal, sys.argv[1]))

common.check_ros_args = check_then_signal

class Probe(common.ParamNode):
    label = 'probe'
    def __init__(self):
        super().__init__('probe')
        self.declare_all()
        print('probe: started', flush=True)
    def spin(self):
        end = time.monotonic() + 10.0
        while rclpy.ok() and time.monotonic() < end:
            self.spin_once(timeout_sec=0.1)
        print('probe: ran on' if rclpy.ok() else 'probe: stopped', flush=True)
    def close(self):
        pass

sys.exit(common.run_node(Probe, ['--ros-args']))
"""


def test_a_signal_before_rclpy_init_is_not_lost(ros_env):
    """SIGINT or SIGTERM while a node checks its arguments, before rclpy has installed its
    handlers: the node does not start (exit 0, quietly), instead of swallowing the signal and
    running on (a steady simulator forever)."""
    for sig in ('SIGINT', 'SIGTERM'):
        proc = subprocess.run([sys.executable, '-c', EARLY_SIGNAL, sig], env=ros_env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert 'probe: started' not in proc.stdout, (sig, proc.stdout)
        assert 'Traceback' not in proc.stderr, proc.stderr


SIGNAL_DURING_START = r"""
import os, signal, sys, time
import rclpy
node_name, sig = sys.argv[1], getattr(signal, sys.argv[2])

def signalled(step):                 # the signal lands during the long step of the start-up
    def run(*args, **kw):
        if not getattr(run, 'done', False):
            run.done = True
            os.kill(os.getpid(), sig)
            end = time.monotonic() + 30.0
            while rclpy.ok() and time.monotonic() < end:    # rclpy shuts the context down
                time.sleep(0.01)
        return step(*args, **kw)
    return run

if node_name == 'powertrain_sim':
    from dmf_cpva_ros import live
    from dmf_cpva_ros.nodes.powertrain_sim import main
    live.LiveSimulator.next_batch = signalled(live.LiveSimulator.next_batch)
else:
    from dmf_cpva_ros import tracking
    from dmf_cpva_ros.nodes.order_tracker import main
    tracking.warm_kernel = signalled(tracking.warm_kernel)
sys.argv = [node_name] + sys.argv[3:]
main()
"""


def test_a_signal_during_start_up_stops_the_node_quietly(ros_env):
    """SIGINT / SIGTERM while the simulator builds its model or the tracker loads its kernel:
    exit 0 and nothing else printed, not an rcl error per log line written into the dead
    context ("Failed to publish log message to rosout: publisher's context is invalid")."""
    args = {'powertrain_sim': ['--ros-args', '-p', 'profile:=steady',
                               '-p', f'config:={config_path("driving_dmf.yaml")}'],
            'order_tracker': ['--ros-args']}
    for name in args:
        for sig in ('SIGINT', 'SIGTERM'):
            proc = subprocess.run([sys.executable, '-c', SIGNAL_DURING_START, name, sig]
                                  + args[name], env=ros_env, capture_output=True, text=True,
                                  timeout=300)
            out = proc.stdout + proc.stderr
            assert proc.returncode == 0, (name, sig, out)
            assert 'rosout' not in out and 'Traceback' not in out and 'ready' not in out, \
                (name, sig, out)


def test_true_accel_batches_carry_the_samples_of_their_speed_batches():
    """The topic contract: /dmf/true_accel comes 'as above', batches of N = 100 like
    /dmf/speeds.  Each batch's true accelerations are on exactly its speed samples' times;
    the first one held 117 samples, from t = 0, before the tacho's first sample."""
    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    sim = LiveSimulator(load_config(config_path('driving_dmf.yaml')), 'runup', duration=1.0)
    n = 0
    while (b := sim.next_batch(100)) is not None:
        np.testing.assert_allclose(b.accel_t, b.t, rtol=0, atol=1e-9)
        assert b.accel.shape == (2, len(b.t))
        n += 1
    assert n >= 19


STALLED = r"""
import os, signal, sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('stalled_listener')
got = [0]
def on_msg(msg):
    got[0] += 1
    if got[0] == 5:
        print('listener: 5 batches', flush=True)
        os.kill(os.getpid(), signal.SIGSTOP)       # stalled, every thread, DDS's own too
node.create_subscription(Float64MultiArray, '/dmf/speeds', on_msg,
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
while rclpy.ok():
    rclpy.spin_once(node, timeout_sec=0.1)
"""


def test_a_subscriber_that_never_acknowledges_the_end_is_reported(ros_env):
    """The simulator waits (5 s) for every reliable subscriber to acknowledge the last batches
    before it exits; one that never does (stalled: SIGSTOP here) is named in a warning, not
    passed over in silence.  The listener stops itself at its 5th batch, the simulator's
    6 s of stream still running."""
    listener = subprocess.Popen([sys.executable, '-c', STALLED], env=ros_env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'duration:=6.0',
        '-p', 'wait_for:=1', '-p', f'config:={config_path("driving_dmf.yaml")}'], ros_env)
    try:
        # raced: the test sent SIGSTOP once it had read the 5th batch's line; a test process
        # slow to read it (a loaded machine) let the listener's DDS threads acknowledge the
        # whole stream first, and the simulator rightly warned of nobody
        procs.wait_ready(listener, 'the stalled listener', timeout=300.0,
                         word='listener: 5 batches', prefix=True)
        code, out = sim.finish(timeout=120)
    finally:
        listener.send_signal(signal.SIGCONT)
        listener.kill()
        listener.wait(20)
        sim.signal(signal.SIGINT)
    assert code == 0, out
    assert 'not all acknowledged the last batches' in out, out


def test_the_ends_of_every_declared_range_pass_the_nodes_own_checks():
    """`ros2 param describe` shows each range (FloatingPointRange / IntegerRange, both ends
    included): a value at either end must not then be refused by the node's own check
    (min_rpm 3000, missing_probability 0.5, spacing_error_rms 0.01 were).  `orders` is a list
    whose descriptor cannot say (0, 24]; its check is tested elsewhere."""
    from dmf_cpva_ros.nodes import order_tracker, powertrain_sim
    for module in (powertrain_sim, order_tracker):
        for name, spec in module.PARAMETERS.items():
            default, _, limits = (tuple(spec) + (None,))[:3]
            if limits is None or name not in module.CHECKS or isinstance(default, list):
                continue
            ok, expect = module.CHECKS[name]
            for end in limits:
                value = type(default)(end)
                assert ok(value), f'{module.__name__}: {name} = {value!r} is in the ' \
                                  f'declared range {limits} but refused: expected {expect}'

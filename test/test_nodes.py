"""Launch-free process tests: the nodes run as separate processes from their console scripts,
with localhost discovery and a unique ROS_DOMAIN_ID per test (conftest.ros_env)."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dmf_cpva_ros import pipeline
from dmf_cpva_ros.bag.reader import BagReader, read_rows
from dmf_cpva_ros.bag.repair import salvage
from dmf_cpva_ros.topics import unpack_speeds
from dmf_cpva_ros.tracking import track

from conftest import config_path
import procs

FS = 2000.0


def domain_of(env):
    return int(env['ROS_DOMAIN_ID'])


@pytest.fixture(scope='module')
def live_run(tmp_path_factory):
    """One idle run (DMF + bifilar, 4 s) through sim -> tracker + recorder processes."""
    tmp = tmp_path_factory.mktemp('live')
    bag = str(tmp / 'idle_bifilar')
    text, logs = pipeline.run_vehicle_test(config_path('idle_bifilar.yaml'), 'idle', 'bifilar',
                                           bag, duration=4.0, log_dir=str(tmp / 'logs'))
    return bag, text, logs, tmp


def speeds_of(bag):
    _, batches, labels = read_rows(bag, '/dmf/speeds')
    return unpack_speeds(np.concatenate(batches, axis=1)), batches


def test_speeds_arrive_without_gaps(live_run):
    bag, text, logs, _ = live_run
    (t, omega, flags), batches = speeds_of(bag)
    assert all(b.shape == (5, 100) for b in batches[:-1])
    assert batches[-1].shape[0] == 5 and 0 < batches[-1].shape[1] <= 100
    np.testing.assert_allclose(np.diff(t), 1.0 / FS, rtol=0, atol=1e-9)
    assert t[-1] == pytest.approx(4.0 - 1.0 / FS, abs=1e-9)   # the run's whole 4 s
    assert not flags.any()
    sim_log = open(logs['powertrain_sim']).read()
    published = int(sim_log.split('profile finished: ')[1].split()[0])
    assert len(t) == published
    assert f'order_tracker: {published} samples, 0 dropped, 0 gaps' in text
    assert 700 < omega[0].mean() * 30 / np.pi < 800


def test_every_recorded_topic_starts_with_the_first_batch(live_run):
    """/dmf/true_accel and /clock carry one message per speeds batch from the very first:
    a recorder that subscribed to them only on discovering their publisher, after the
    simulator had already found it on /dmf/speeds, lost their first batches (396 of 400)."""
    bag, _, _, _ = live_run
    _, speeds, _ = read_rows(bag, '/dmf/speeds')
    _, accel, _ = read_rows(bag, '/dmf/true_accel')
    assert len(accel) == len(speeds)
    assert accel[0][0, 0] == speeds[0][0, 0]
    with BagReader(bag) as reader:
        clocks = [raw for tp, _, raw, _, _ in reader.messages(['/clock'])]
    assert len(clocks) == len(speeds)


def test_live_tracker_agrees_with_the_offline_tracker(live_run):
    """The node's estimates (2-rev streaming windows on the J8 angle) against the offline
    order sections of the same recorded samples, interpolated to the same times: within 1 %
    once the start-up transient of the simulation (amplitude falling fourfold in 0.5 s, which
    interpolation between sections cannot follow) is over."""
    bag, _, logs, _ = live_run
    (t, omega, _), _ = speeds_of(bag)
    live = np.genfromtxt(os.path.join(os.path.dirname(logs['order_tracker']), 'orders.csv'),
                         delimiter=',', names=True)
    ok = live['flags'] == 0
    for ch, col in ((0, 'o2_J8_rad_s2'), (1, 'o2_J10_rad_s2')):
        off = track(t, omega[ch], method='angle', omega_ref=omega[0], hop_revs=0.05)
        sel = ok & (live['t_s'] > 1.0) & (live['t_s'] < off.t[-1])
        ref = np.interp(live['t_s'][sel], off.t, off.order(2))
        err = np.abs(live[col][sel] / ref - 1)
        assert sel.sum() > 100
        assert np.median(err) < 0.002 and err.max() < 0.01, f'{col}: {100 * err.max():.2f} %'


def test_bag_opens_with_independent_readers(live_run):
    bag, _, _, _ = live_run
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ours = [(tp, raw) for tp, _, raw, _, _ in BagReader(bag).messages()]
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as r:
        theirs = [(c.topic, raw) for c, _, raw in r.messages()]
        for c, _, raw in r.messages():
            store.deserialize_cdr(raw, c.msgtype)
    assert sorted(theirs) == sorted(ours)
    mcap_file = [f for f in os.listdir(bag) if f.endswith('.mcap')][0]
    with open(os.path.join(bag, mcap_file), 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = [(ch.topic, msg.data) for _, ch, msg, _ in reader.iter_decoded_messages()]
    assert sorted(decoded) == sorted(ours)


def test_record_replay_track_reproduces_the_table(live_run):
    bag, text, _, tmp = live_run
    again = str(tmp / 'replayed')
    text2, _ = pipeline.replay(bag, 'bifilar', profile='idle',
                               rate=10.0, record=again, log_dir=str(tmp / 'replay_logs'))
    table = [ln for ln in text.splitlines() if 'order' in ln or 'overall' in ln]
    table2 = [ln for ln in text2.splitlines() if 'order' in ln or 'overall' in ln]
    assert table == table2 and len(table) >= 2
    orig = [raw for tp, _, raw, _, _ in BagReader(bag).messages(['/dmf/speeds'])]
    rec = [raw for tp, _, raw, _, _ in BagReader(again).messages(['/dmf/speeds'])]
    assert rec == orig


def run_node(name, env, *args, timeout=300):
    # a deadline for a cold start that refuses its parameters, not a duration under test: a
    # node's start took 10-30 s on a loaded machine, too close to the 60 s this was
    return subprocess.run(pipeline.executable(name) + list(args), env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize('name,args,match', [
    ('powertrain_sim', ['-p', 'rate:=-1.0'], 'parameter rate = -1.0: expected a real-time'),
    ('powertrain_sim', ['-p', 'profile:=sprint'], "parameter profile = 'sprint': expected one"),
    ('powertrain_sim', ['-p', 'config:=/nonexistent.yaml'], 'config file not found'),
    ('powertrain_sim', ['-p', 'wait_for_edges:=1'],
     'parameter wait_for_edges 1: the edge topics are published only with publish_edges'),
    ('order_tracker', ['-p', 'hop:=0.5'], 'parameter hop = 0.5: expected seconds'),
    ('bag_player', ['-p', 'bag:=/nonexistent'], 'not a bag directory'),
    ('bag_recorder', [], 'parameter output: expected the bag directory'),
])
def test_bad_parameters_fail_clearly(ros_env, name, args, match):
    proc = run_node(name, ros_env, '--ros-args', *args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert match in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_runtime_parameter_changes_are_validated(ros_env):
    """A live simulator accepts a valid speed command, refuses an out-of-range one and a
    change that would need a restart, with the reason.  The probe starts once the simulator
    runs (its start-up line) and waits for its service with a deadline for a loaded machine."""
    code = r"""
import os, sys, time, rclpy
from rclpy.parameter import Parameter
from rcl_interfaces.srv import SetParameters
rclpy.init()
node = rclpy.create_node('probe')
cli = node.create_client(SetParameters, '/powertrain_sim/set_parameters')
assert cli.wait_for_service(timeout_sec=120.0), 'no service'
def set_(name, value):
    req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    fut = cli.call_async(req)
    rclpy.spin_until_future_complete(node, fut, timeout_sec=120.0)
    assert fut.done(), f'no answer to setting {name} within 120 s'
    r = fut.result().results[0]
    print(name, value, r.successful, r.reason, flush=True)
set_('rpm', 1500.0)
set_('rpm', 9000.0)
set_('teeth_primary', 90)
set_('rate', 2.0)
set_('rmp', 1500.0)
from dmf_cpva_ros.nodes.exit_watchdog import arm
arm(0)      # a teardown hung in rcl / Fast DDS ends at a deadline
rclpy.shutdown()
"""
    # raced: the probe's 20 s wait for the service and the simulator's 30 s of simulated time
    # (real time) both ran from the two processes' concurrent starts: a simulator slow to
    # start left the probe without a service, a probe slow to start found the profile over.
    # Now the probe starts once the simulator runs, and the simulator runs until SIGINT (its
    # duration only a bound should the test never send it)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=command', '-p', 'rpm:=1000.0', '-p', 'duration:=900.0',
        '-p', f'config:={config_path("driving_bifilar.yaml")}'], ros_env)
    try:
        sim.wait_line('x real time', timeout=300)
        probe = subprocess.run([sys.executable, '-c', code], env=ros_env, capture_output=True,
                               text=True, timeout=600)
    finally:
        sim.signal(signal.SIGINT)
        code_sim, out = sim.finish(timeout=120)
    lines = probe.stdout.splitlines()
    assert probe.returncode == 0, probe.stderr
    assert lines[0].startswith('rpm 1500.0 True')
    # the declared range and read_only flag (ros2 param describe shows them) refuse these
    assert lines[1].startswith('rpm 9000.0 False') and 'out of range' in lines[1]
    assert '7000' in lines[1]
    assert lines[2].startswith('teeth_primary 90 False') and 'read-only' in lines[2]
    assert lines[3].startswith('rate 2.0 True')
    # a misspelt name: named with the nearest (it was rclpy's "('Invalid access to undeclared
    # parameter(s)', ['rmp'])")
    assert lines[4] == ("rmp 1500.0 False powertrain_sim has no parameter 'rmp' (did you mean "
                        "rpm?); its parameters: ros2 param list /powertrain_sim"), lines[4]
    assert 'commanded 1500 rpm' in out
    assert 'rate 2 x real time from the next batch on' in out, out     # said, as rpm is
    assert code_sim == 0, out


@pytest.mark.flaky(reruns=1)    # one retry: the 1 s bound on what a kill loses is the property,
# and a recorder starved of CPU just before the kill holds more than a chunk not yet written
def test_sigint_leaves_a_complete_bag_and_sigkill_a_repairable_one(ros_env, tmp_path):
    """Recorder stopped by SIGINT: a complete, readable bag.  Killed by SIGKILL: no
    metadata.yaml, but ``bag repair`` recovers a contiguous prefix of the speeds that ends at
    most one chunk (here 64 KiB, about half a second of streams) before the kill.  The
    simulator starts once both recorders and a counter are matched; the recorders are stopped
    once the counter has seen 80 batches (4 s of streams), and the SIGINT bag holds 3 s at
    least."""
    bags = {how: str(tmp_path / how) for how in ('int', 'kill')}
    recs = {how: procs.Node('bag_recorder', [
        '--ros-args', '-p', f'output:={bags[how]}', '-p', 'chunk_size:=65536',
        '-p', 'topics:=["/dmf/speeds","/dmf/true_accel","/clock"]'], ros_env)
        for how in bags}
    # raced: the recorders were stopped once the counter had 60 batches and the SIGINT bag
    # had to hold 60: a recorder a few batches behind the counter (both receive the same
    # stream, each at its own pace when the machine is loaded; a SIGINT drops what is not
    # yet taken) failed it.  The counter waits for 80 now: a second for the recorder's lag
    counter = procs.count_messages('/dmf/speeds', 80, ros_env)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'rate:=1.0',
        '-p', 'wait_for:=3', '-p', f'config:={config_path("driving_bifilar.yaml")}'], ros_env)
    try:
        assert counter.wait(300) == 0, counter.stdout.read()
        recs['kill'].signal(signal.SIGKILL)
        t_kill = time.time_ns()
        recs['int'].signal(signal.SIGINT)
        code, out = recs['int'].finish()
        recs['kill'].finish()
    finally:
        sim.signal(signal.SIGINT)
        sim.finish()
    assert code == 0, out
    assert 'bag_recorder: wrote' in out
    (t, _, _), _ = speeds_of(bags['int'])
    assert len(t) >= 60 * 100
    assert not os.path.exists(os.path.join(bags['kill'], 'metadata.yaml'))
    with pytest.raises(Exception, match='metadata.yaml is missing'):
        BagReader(bags['kill'])
    report = salvage(bags['kill'])
    (t2, _, _), _ = speeds_of(report.output)
    np.testing.assert_allclose(np.diff(t2), 1.0 / FS, atol=1e-9)
    log_ns, _, _ = read_rows(report.output, '/dmf/speeds')
    assert (t_kill - log_ns[-1]) * 1e-9 < 1.0


def test_restarted_tracker_recovers_within_two_revolutions(ros_env, tmp_path):
    """A tracker killed mid-stream and started again: its first estimates come within two
    revolutions (+ one hop) of its first sample, and are clean.  Every step waits on a
    condition: the first tracker receiving, the second one receiving and 60 of its estimates
    counted on /dmf/orders."""
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1200.0', '-p', 'rate:=1.0',
        '-p', 'wait_for:=1', '-p', f'config:={config_path("driving_bifilar.yaml")}'], ros_env)
    csv_path = tmp_path / 'second.csv'
    try:
        first = procs.Node('order_tracker', ['--ros-args'], ros_env)
        first.wait_line('first sample at t = ', timeout=300)
        first.signal(signal.SIGKILL)
        first.finish()
        counter = procs.count_messages('/dmf/orders', 60, ros_env)
        second = procs.Node('order_tracker', [
            '--ros-args', '-p', f'report_csv:={csv_path}', '-p', 'report:=none'], ros_env)
        assert counter.wait(300) == 0, counter.stdout.read()
        second.signal(signal.SIGINT)
        code, out = second.finish()
    finally:
        sim.signal(signal.SIGINT)
        sim.finish()
    assert code == 0, out
    est = np.genfromtxt(csv_path, delimiter=',', names=True)
    assert len(est) >= 60
    assert np.all(est['flags'] == 0)
    # written as %.17g (each double as it was), not %.18e: the flags read as integers
    assert {row.split(',')[2] for row in csv_path.read_text().splitlines()[1:]} == {'0'}
    t_rev = 60.0 / 1200.0
    # an estimate carries its window's centre time: the first full 2-revolution window ends
    # two revolutions after the first sample, so its centre lies one revolution after it
    t_first = float(out.split('first sample at t = ')[1].split()[0])
    assert est['t_s'][0] - t_first <= t_rev + 0.02 + 0.005


def test_incompatible_qos_is_detected_and_reported(ros_env):
    """A best-effort publisher cannot feed the reliable tracker subscription: the tracker says
    so (log and /diagnostics) instead of waiting silently."""
    code = r"""
import time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('best_effort_source')
pub = node.create_publisher(Float64MultiArray, '/dmf/speeds',
                            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
end = time.monotonic() + 120.0
while time.monotonic() < end:
    pub.publish(Float64MultiArray())
    rclpy.spin_once(node, timeout_sec=0.1)
from dmf_cpva_ros.nodes.exit_watchdog import arm
arm(0)      # a teardown hung in rcl / Fast DDS ends at a deadline
rclpy.shutdown()
"""
    trk = procs.Node('order_tracker', ['--ros-args'], ros_env)
    trk.wait_line('tracking orders')
    src = subprocess.Popen([sys.executable, '-c', code], env=ros_env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        trk.wait_line('incompatible QoS with a publisher of /dmf/speeds')
    finally:
        src.terminate()
        src.wait(20)
        trk.signal(signal.SIGINT)
        _, out = trk.finish()
    assert 'incompatible QoS with a publisher of /dmf/speeds' in out
    assert 'order_tracker: 0 samples' in out
    # the policy by name, and how to take such a source (it was 'policy
    # rmw_qos_policy_kind_t.RMW_QOS_POLICY_RELIABILITY')
    assert 'policy RELIABILITY (a best-effort publisher' in out, out
    assert 'qos_overrides./dmf/speeds.subscription.reliability:=best_effort' in out, out


WRONG_TYPE_SOURCE = r"""
import time, rclpy
from std_msgs.msg import Float32MultiArray
from diagnostic_msgs.msg import DiagnosticArray
rclpy.init()
node = rclpy.create_node('float32_source')
pub = node.create_publisher(Float32MultiArray, '/dmf/speeds', 10)
seen = []
node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: seen.extend(
    {k.key: k.value for k in s.values}.get('incompatible_type') for s in m.status), 10)
end = time.monotonic() + 120.0
while time.monotonic() < end and '1' not in seen:
    pub.publish(Float32MultiArray(data=[0.0] * 10))
    rclpy.spin_once(node, timeout_sec=0.1)
print('DIAG incompatible_type', '1' in seen, flush=True)
from dmf_cpva_ros.nodes.exit_watchdog import arm
arm(0)      # a teardown hung in rcl / Fast DDS ends at a deadline
rclpy.shutdown()
"""


def test_a_publisher_of_another_type_is_named(ros_env):
    """A Float32MultiArray publisher of /dmf/speeds never matches the tracker (no DDS event
    says so: Fast DDS raises no incompatible-type status): the tracker waited silently,
    'waiting for data'.  It names the publisher, its type and the one it takes, once, and
    counts it on /diagnostics (incompatible_type)."""
    trk = procs.Node('order_tracker', ['--ros-args'], ros_env)
    trk.wait_line('tracking orders')
    src = subprocess.run([sys.executable, '-c', WRONG_TYPE_SOURCE], env=ros_env,
                         capture_output=True, text=True, timeout=180)
    trk.signal(signal.SIGINT)
    code, out = trk.finish()
    assert code == 0 and 'DIAG incompatible_type True' in src.stdout, (src.stdout, out)
    assert out.count('publishes std_msgs/msg/Float32MultiArray') == 1, out
    assert 'a publisher of /dmf/speeds (node /float32_source) publishes std_msgs/msg/' \
        'Float32MultiArray; this tracker takes std_msgs/msg/Float64MultiArray' in out, out


_LISTENER = r"""
import time, rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile
from std_msgs.msg import Float32MultiArray, Float64MultiArray
rclpy.init()
node = rclpy.create_node('{name}')
node.create_subscription({kind}, '/dmf/speeds', lambda m: None, {qos})
print('READY', flush=True)
end = time.monotonic() + 120.0
try:
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
except Exception:
    pass
"""
# a subscriber of another type; a transient-local one (a late joiner asking for the last
# messages), which the volatile streams never match
WRONG_TYPE_LISTENER = _LISTENER.format(name='float32_listener', kind='Float32MultiArray',
                                       qos='10')
TRANSIENT_LOCAL_LISTENER = _LISTENER.format(
    name='late_joiner', kind='Float64MultiArray',
    qos='QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)')


@pytest.mark.parametrize('listener,what,named', [
    (WRONG_TYPE_LISTENER, 'the Float32MultiArray listener',
     '0 matched (/float32_listener subscribes with std_msgs/msg/Float32MultiArray; '
     'the topic is std_msgs/msg/Float64MultiArray)'),
    (TRANSIENT_LOCAL_LISTENER, 'the transient-local listener',
     '0 matched (/late_joiner requests transient_local durability; the topic offers '
     'volatile)')], ids=['another-type', 'transient-local'])
def test_a_wait_for_a_subscriber_that_never_matches_names_it(ros_env, listener, what, named):
    """The simulator's wait_for time-out said '0 matched' of a subscriber that can never match:
    one the graph shows with another type, or a transient-local one (a late joiner asking for
    the last messages) of the volatile streams (rclpy's incompatible-QoS warning, lines above,
    names no node).  The line names it and its type, or what it asks."""
    lst = subprocess.Popen([sys.executable, '-c', listener], env=ros_env,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        procs.wait_ready(lst, what)
        sim = procs.Node('powertrain_sim', ['--ros-args', '-p', 'wait_for:=1',
                                            '-p', 'wait_timeout:=10.0'], ros_env)
        code, out = sim.finish(timeout=300)
    finally:
        lst.kill()
        lst.wait()
    errors = [ln for ln in out.splitlines() if 'error' in ln]
    assert code == 2 and len(errors) == 1, out
    assert named in errors[0], out


def test_serialized_messages_match_rclpys_own_serialization():
    """The nodes publish pre-serialized bytes (a cached CDR prefix + the samples' bytes) and
    the tracker reads raw batches: every encoding has the length of rclpy's serialize_message
    of the same message and deserializes (rclpy) to it, and the reader takes rclpy's bytes of
    any layout (or refuses them with a line).  (Bytes are not compared: rclpy leaves its
    alignment padding uninitialised.)"""
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from dmf_cpva_ros import topics
    from dmf_cpva_ros.errors import SignalError

    def message(rows, labels=('row', 'sample')):
        msg = Float64MultiArray()
        r, n = rows.shape
        msg.layout.dim = [MultiArrayDimension(label=labels[0], size=r, stride=r * n),
                          MultiArrayDimension(label=labels[1], size=n, stride=n)]
        msg.data = rows.ravel()
        return msg

    def same(ours, msg):
        back = deserialize_message(ours, type(msg))
        assert len(ours) == len(serialize_message(msg))
        assert back == msg

    rng = np.random.default_rng(5)
    for n in (1, 3, 100, 257):
        rows = rng.normal(size=(5, n))
        raw = topics.pack_speeds(*rows)
        same(raw, message(rows))
        same(topics.pack_accel(*rows[:3]), message(rows[:3]))
        same(topics.encode_stack(rows[0]), message(rows[:1]))
        np.testing.assert_array_equal(topics.rows_from_cdr(raw), rows)
        other = serialize_message(message(rows, ('channel', 'time')))   # the general parser
        np.testing.assert_array_equal(topics.rows_from_cdr(other), rows)
        single = Float64MultiArray()
        single.layout.dim = [MultiArrayDimension(label='field', size=n, stride=n)]
        single.data = rows[0]
        same(topics.pack_order_estimate(rows[0]), single)
    for t in (0.0, 1.5, 17.999999999, 1234.000000001):
        clock = Clock()
        ns = int(round(t * 1e9))
        clock.clock.sec, clock.clock.nanosec = ns // 10 ** 9, ns % 10 ** 9
        same(topics.clock_cdr(t), clock)
    bad = message(rng.normal(size=(5, 4)))
    bad.layout.dim[1].size = 5                         # layout and data disagree
    for raw in (serialize_message(bad), serialize_message(Float64MultiArray()), b'\x00\x01',
                topics.pack_speeds(*rng.normal(size=(5, 10)))[:-3]):
        with pytest.raises(SignalError, match='/dmf/speeds'):
            topics.unpack_speeds(topics.rows_from_cdr(raw))


def test_edge_times_honour_a_foreign_data_offset():
    """/dmf/*/edges from another writer with values before the array (``layout.data_offset``,
    the MultiArrayLayout convention): the tracker's input takes the edges after the offset,
    as the bag reader does; an offset beyond the data is refused naming the topic."""
    from std_msgs.msg import Float64MultiArray

    from dmf_cpva_ros import topics
    from dmf_cpva_ros.errors import SignalError
    edges = np.cumsum(np.full(7, 1e-3))
    msg = Float64MultiArray()
    msg.data = edges
    np.testing.assert_array_equal(topics.edge_times(msg), edges)
    msg.layout.data_offset = 2
    msg.data = np.concatenate([[99.0, -1.0], edges])
    np.testing.assert_array_equal(topics.edge_times(msg), edges)
    assert len(topics.edge_times(Float64MultiArray())) == 0
    msg.layout.data_offset = 10
    with pytest.raises(SignalError, match=r'/dmf/gearbox/edges: layout.data_offset 10 is '
                                          r'beyond its 9 values'):
        topics.edge_times(msg, '/dmf/gearbox/edges')


def test_profile_hook_writes_a_readable_profile(ros_env, tmp_path):
    """DMF_CPVA_PROFILE=DIR: the node's loop is profiled (cProfile) and the profile written at
    exit; the simulator's closing line says what its integration cost."""
    import glob
    import pstats
    env = dict(ros_env, DMF_CPVA_PROFILE=str(tmp_path))
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'duration:=0.3', '-p', 'rate:=0.0',
        '-p', f'config:={config_path("idle_dmf.yaml")}'], env)
    code, out = sim.finish(timeout=300)
    assert code == 0, out
    assert 'profile finished: ' in out and 'the integration ' in out, out
    files = glob.glob(str(tmp_path / 'powertrain_sim.*.prof'))
    assert len(files) == 1, files
    names = {key[2] for key in pstats.Stats(files[0]).stats}
    assert 'spin' in names and '_publish' in names


def test_dual_tracker_divides_out_the_wheels_response():
    """DualTracker(teeth=...): the order amplitudes of the same speeds divided by
    order_gain(k, z) of each wheel, the attenuation formed from them, an order above a quarter
    of the teeth NaN; the overall levels as they are."""
    from dmf_cpva_ros.measure.tacho import order_gain
    from dmf_cpva_ros.tracking.streaming import DualTracker
    fs = 2000.0
    t = np.arange(int(3.0 * fs)) / fs
    w0 = 157.0 * (1.0 + 0.002 * np.sin(2.0 * 157.0 * t) + 0.001 * np.sin(4.0 * 157.0 * t))
    omega = np.vstack([w0, 0.9 * w0])
    flags = np.zeros((2, len(t)), dtype=np.int64)
    orders = (2.0, 4.0, 16.0)
    plain = DualTracker(orders, fs=fs).push_array(t, omega, flags)
    wheel = DualTracker(orders, fs=fs, teeth=(133, 60)).push_array(t, omega, flags)
    assert len(plain) > 100 and plain.shape == wheel.shape
    np.testing.assert_array_equal(wheel[:, :5], plain[:, :5])    # t, rpm, flags, overall
    for j, k in enumerate(orders):
        a8, a10 = 5 + 3 * j, 6 + 3 * j
        np.testing.assert_allclose(wheel[:, a8], plain[:, a8] / order_gain(k, 133), rtol=1e-12)
        if k <= 15.0:
            np.testing.assert_allclose(wheel[:, a10], plain[:, a10] / order_gain(k, 60),
                                       rtol=1e-12)
            np.testing.assert_allclose(wheel[:, a8 + 2],
                                       100.0 * (1.0 - wheel[:, a10] / wheel[:, a8]), rtol=1e-12)
        else:                                   # above 60 / 4: no value
            assert np.isnan(wheel[:, a10]).all() and np.isnan(wheel[:, a8 + 2]).all()


def test_edges_input_divides_out_the_wheels_response(ros_env, tmp_path):
    """order_tracker input:=edges (the simulator's publish_edges) rebuilds the speeds from the
    tooth edges of wheels it knows (teeth_primary / teeth_gearbox) and divides their response
    out of each order, as `track` of edges does.  Against a second tracker on the simulator's
    /dmf/speeds of the same run (the same chain, the wheels unknown), estimate for estimate:
    the same except for 1 / order_gain(k, z) of each order and wheel.  The simulator waits
    for both (wait_for, wait_for_edges): without wait_for_edges the edges tracker's
    subscriptions could be discovered after the first chunk of edges went out (a clean
    clone's run: a chunk late, its windows half a hop off the other's; by hand under load
    3.2 s late)."""
    from dmf_cpva_ros.measure.tacho import order_gain
    orders = '[2.0, 4.0]'
    common = ['-p', f'orders:={orders}', '-p', 'report:=none', '-p', 'exit_at_end:=true']
    edges = procs.Node('order_tracker', [
        '--ros-args', '-r', '__node:=edge_tracker', '-p', 'input:=edges',
        '-p', f'report_csv:={tmp_path / "edges.csv"}', *common], ros_env)
    speeds = procs.Node('order_tracker', [
        '--ros-args', '-p', f'report_csv:={tmp_path / "speeds.csv"}', *common], ros_env)
    # (a failure half-way: conftest ends the nodes still running)
    edges.wait_line('tracker ready', timeout=300)
    speeds.wait_line('tracker ready', timeout=300)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'duration:=3.0',
        '-p', 'publish_edges:=true', '-p', 'wait_for:=1', '-p', 'wait_for_edges:=1',
        '-p', f'config:={config_path("driving_bifilar.yaml")}'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0, out
    outs = []
    for node in (edges, speeds):
        code, out = node.finish(timeout=120)
        assert code == 0, out
        outs.append(out)
    a = np.genfromtxt(tmp_path / 'edges.csv', delimiter=',', names=True)
    b = np.genfromtxt(tmp_path / 'speeds.csv', delimiter=',', names=True)
    _, ia, ib = np.intersect1d(np.round(a['t_s'], 6), np.round(b['t_s'], 6),
                               return_indices=True)
    ok = (a['flags'][ia] == 0) & (b['flags'][ib] == 0)
    assert ok.sum() > 100, (len(a), len(b), ok.sum(), [o[-1500:] for o in outs])
    ia, ib = ia[ok], ib[ok]
    for k in (2, 4):
        for col, z in ((f'o{k}_J8_rad_s2', 133), (f'o{k}_J10_rad_s2', 60)):
            ratio = a[col][ia] / b[col][ib]
            np.testing.assert_allclose(ratio, 1.0 / float(order_gain(k, z)), rtol=1e-6,
                                       err_msg=col)


def test_repeated_runs_flag_the_estimates_across_their_seam(ros_env, tmp_path):
    """powertrain_sim repeat:=2 runs the profile twice on one time line: the second run
    starts from the profile's start (the model's start transient again), so the speeds
    jump at the seam.  The first sample of the new run is flagged bad input: the tracker's
    estimates whose windows hold it are flagged (bit 4), those clear of it are not (they
    were all clean, windows of two runs' speeds among them)."""
    from dmf_cpva_ros.measure.tacho import FLAG_BAD_INPUT
    trk = procs.Node('order_tracker', [
        '--ros-args', '-p', f'report_csv:={tmp_path / "o.csv"}', '-p', 'report:=none',
        '-p', 'exit_at_end:=true'], ros_env)
    trk.wait_line('tracker ready', timeout=300)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'duration:=0.6',
        '-p', 'repeat:=2', '-p', 'rate:=0.0', '-p', 'wait_for:=1',
        '-p', f'config:={config_path("idle_dmf.yaml")}'], ros_env)
    code, out = sim.finish(timeout=300)
    assert code == 0, out
    code, out = trk.finish(timeout=120)
    assert code == 0, out
    est = np.genfromtxt(tmp_path / 'o.csv', delimiter=',', names=True)
    bad = (est['flags'].astype(int) & FLAG_BAD_INPUT) != 0
    t = est['t_s']
    assert t[0] < 0.3 and t[-1] > 0.9, (t[0], t[-1])          # both runs tracked
    seam = 0.6                                                 # the second run's first sample
    near = np.abs(t - seam) < 0.2                  # a window is 2 revolutions, 80 ms here
    assert bad.any() and bad[~near].sum() == 0, (t[bad], out[-1500:])
    assert (~bad[near]).sum() > 0 and (~bad[~near]).sum() > 20


@pytest.mark.parametrize('subscribers', [0, 2])
def test_the_tracker_publishes_its_estimates_only_to_subscribers(subscribers):
    """/dmf/orders is volatile: with nobody subscribed no one could receive an estimate, so
    the tracker does not publish it (as the simulator skips its unsubscribed topics) but
    keeps it (the last BACKLOG) for the first subscriber, which then gets them, oldest
    first, before anything new; with a subscriber every estimate goes out at once, packed
    from its row, and the report keeps them all either way."""
    from types import SimpleNamespace

    from dmf_cpva_ros.nodes.common import FirstSubscriberBacklog
    from dmf_cpva_ros.nodes.order_tracker import OrderTracker
    from dmf_cpva_ros.topics import StreamCounts, pack_order_estimate
    from dmf_cpva_ros.tracking.streaming import DualTracker

    sent, count = [], [subscribers]
    pub = SimpleNamespace(get_subscription_count=lambda: count[0], publish=sent.append)
    node = SimpleNamespace(
        tracker=DualTracker((2.0,), fs=FS), stream=StreamCounts(FS), rows=[], n_estimates=0,
        flagged=0, below_min=0, last_rpm=float('nan'), last_wall=None,
        NEW_RUN_BACK=OrderTracker.NEW_RUN_BACK, pub_orders=pub,
        orders_out=FirstSubscriberBacklog(pub, 30, pack_order_estimate),
        get_logger=lambda: SimpleNamespace(info=lambda m: None, warn=lambda *a, **k: None))
    t = np.arange(6000) / FS
    w = 2000.0 * np.pi / 30.0
    omega = np.vstack([w + 5.0 * np.sin(2.0 * w * t), w + 1.0 * np.sin(2.0 * w * t)])

    def feed(i0, i1):
        for i in range(i0, i1, 100):
            OrderTracker._ingest(node, t[i:i + 100], omega[:, i:i + 100],
                                 np.zeros((2, len(t[i:i + 100])), dtype=np.uint8))
    feed(0, 4000)
    assert node.n_estimates > 60 and len(node.rows) == node.n_estimates
    if subscribers:
        assert sent == [pack_order_estimate(r) for r in node.rows]
        assert node.orders_out.kept is None
        return
    assert sent == [] and len(node.orders_out.kept) == 30
    made = len(node.rows)
    count[0] = 1                                         # the first subscriber comes
    feed(4000, 6000)
    assert sent == [pack_order_estimate(r) for r in node.rows[made - 30:]]
    assert node.orders_out.kept is None

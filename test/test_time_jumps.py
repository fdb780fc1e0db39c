"""Time that does not go as the suite's own runs make it (session 27's audit of the nodes in a
stack with a foreign /clock).  Two publishers of /clock (a simulator left at clock:=true beside
a time source at the epoch, 1.7e9 s) made the recorder on sim time take every switch back for
a new run of its source and add 1.7e9 s to its log times each time: after 11 switches, within
a second, a log time past 2^64 ns ended it with "internal error: error: argument out of range",
its bag without metadata.yaml and its MCAP file damaged.  The writer also let such a time
through to the MCAP library, which left the file unfinishable.  The recorder's methods are
driven by hand, as in test_recorder_first_clock (which source comes when is not something a
process test can choose).  And a /clock before 0 from another publisher ended every node on
use_sim_time with an internal error, inside rclpy's time source."""
import math
import os
import re
import subprocess
import sys
import types

import numpy as np
import pytest

from dmf_cpva_ros import domains, topics
from dmf_cpva_ros.bag.reader import BagReader
from dmf_cpva_ros.bag.writer import BagWriter
from dmf_cpva_ros.errors import BagError
from dmf_cpva_ros.nodes.bag_recorder import BagRecorder

from conftest import config_path
import procs

EPOCH = 1_700_000_000.0


def recorder():
    node = BagRecorder.__new__(BagRecorder)       # the methods, without a ROS context
    written, said = [], []
    node.__dict__.update(
        done=False, sim_time=True, sim_ns=None, clock_offset=0, clock_runs=1, _held=[],
        _held_since=None, held_to_clock=0, last_msg=0.0,
        bag=types.SimpleNamespace(write=lambda t, raw, recv, send: written.append(recv)))
    logger = types.SimpleNamespace(warning=lambda m, **k: said.append(m),
                                   info=lambda *a, **k: None)
    node.get_logger = lambda: logger
    return node, written, said


def test_two_clocks_alternating_are_followed_not_taken_for_new_runs():
    """The simulator's /clock (0.05 s a batch) and a foreign one at the epoch, alternating:
    log times follow the last /clock, as ros2 bag record --use-sim-time does, and stay
    within the two time lines; it is said once, naming the two."""
    node, written, said = recorder()
    for k in range(40):
        node._on_clock(topics.clock_cdr(0.05 * (k + 1)))
        node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
        node._on_clock(topics.clock_cdr(EPOCH + 0.01 * k))
        node._on_msg('/clock', b'raw', {'source_timestamp': 1})
    assert max(written) < EPOCH * 1e9 + 10e9, max(written) * 1e-9   # not 40 x 1.7e9 s
    assert written[-2:] == [2_000_000_000, int(round((EPOCH + 0.39) * 1e9))]
    assert node.clock_runs == 1
    two = [m for m in said if 'two sources' in m]
    assert len(two) == 1, said
    assert '/clock comes from two sources' in two[0] and '1.7e+09 s' in two[0], two[0]
    assert 'clock:=false' in two[0]


def test_a_source_started_again_is_still_a_new_run():
    """A simulator run again from 0, longer than the first run (so that its clock passes the
    first run's end), stays a new run: its log times continue after the first run's."""
    node, written, said = recorder()
    for k in range(80):                                   # run 1: 0.05 .. 4.0 s
        node._on_clock(topics.clock_cdr(0.05 * (k + 1)))
        node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    for k in range(200):                                  # run 2: 0.05 .. 10.0 s
        node._on_clock(topics.clock_cdr(0.05 * (k + 1)))
        node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    assert node.clock_runs == 2
    assert all(b > a for a, b in zip(written, written[1:]))
    assert not [m for m in said if 'two sources' in m]


def test_a_player_looping_at_a_high_rate_is_a_new_run_each_pass():
    """bag_player clock:=true at rate:=100 steps its /clock by 1 s; looped, every pass is a
    new run, also where its last 1 s step lands on the previous pass's end."""
    node, written, said = recorder()
    for _ in range(3):
        for k in range(19):                               # 0.058 .. 18.058 s in 1 s steps
            node._on_clock(topics.clock_cdr(0.058 + k))
            node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    assert node.clock_runs == 3
    assert all(b > a for a, b in zip(written, written[1:]))


def test_a_negative_clock_is_passed_over_and_counted():
    """A /clock before 0 (int32 seconds allow it) cannot be a log time: passed over (rclpy's
    guarded time source says so), counted; the log times go on at the last valid one."""
    node, written, said = recorder()
    node._on_clock(topics.clock_cdr(2.0))
    for _ in range(3):
        node._on_clock(topics.clock_cdr(-5.0))
        node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    assert written == [2_000_000_000] * 3
    assert node.negative_clocks == 3 and not said


@pytest.mark.parametrize('bad', [2 ** 64, -1])
def test_the_writer_refuses_a_time_it_cannot_store_and_the_bag_stays_whole(tmp_path, bad):
    """A log time outside MCAP's unsigned 64-bit nanoseconds is a BagError naming the topic
    and the time, before the MCAP library sees it: the bag closes whole and reads."""
    raw = topics.clock_cdr(1.0)
    w = BagWriter(str(tmp_path / 'b')).open()
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    w.write('/clock', raw, 1_000_000_000)
    with pytest.raises(BagError) as err:
        w.write('/clock', raw, bad)
    text = str(err.value)
    assert '\n' not in text and '/clock' in text and 'log time' in text, text
    with pytest.raises(BagError):
        w.write('/clock', raw, 5, send_ns=bad)
    w.write('/clock', raw, 2_000_000_000)
    w.close()
    with BagReader(str(tmp_path / 'b')) as b:
        assert [n for _, _, _, n, _ in b.messages(['/clock'])] == [1_000_000_000, 2_000_000_000]


def test_rclpy_time_source_passes_a_negative_clock_over():
    """The nodes' guard of rclpy's time source: a /clock before 0 leaves ROS time as it was
    (rclpy raised "Seconds value must not be negative" in the executor), a later valid one
    is taken."""
    from builtin_interfaces.msg import Time as TimeMsg
    from rclpy.time_source import TimeSource
    from rosgraph_msgs.msg import Clock

    from dmf_cpva_ros.nodes import common
    common.guard_clock_source()
    ts = TimeSource()
    ts.clock_callback(Clock(clock=TimeMsg(sec=-5)))
    assert ts._last_time_set.nanoseconds == 0                 # as it was
    ts.clock_callback(Clock(clock=TimeMsg(sec=3, nanosec=5)))
    assert ts._last_time_set.nanoseconds == 3_000_000_005


NEGATIVE_CLOCK = r"""
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
rclpy.init()
node = rclpy.create_node('negative_clock')
pub = node.create_publisher(Clock, '/clock',
                            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
print('up', flush=True)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    c = Clock()
    c.clock.sec = -5
    pub.publish(c)
    rclpy.spin_once(node, timeout_sec=0.05)
"""


@pytest.fixture
def domain_env(tmp_path):
    """A domain from ROS_DOMAIN_ID on when that is set (a developer's range on a shared
    machine), else any free one."""
    start = os.environ.get('ROS_DOMAIN_ID')
    held = domains.lease(int(start) if start and domains.FIRST <= int(start) <= domains.LAST
                         else None)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(held.domain), ROS_LOG_DIR=str(tmp_path / 'ros_log'),
               PYTHONUNBUFFERED='1')
    yield env
    held.release()


def test_a_negative_clock_from_another_publisher_ends_no_node(domain_env):
    """A tracker and a simulator on use_sim_time beside a publisher of /clock at -5 s: both
    run to their end (status 0) and each says once that it passed the clock over (both ended
    with an internal error on its first message)."""
    peer = subprocess.Popen([sys.executable, '-c', NEGATIVE_CLOCK, '120'], env=domain_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert peer.stdout.readline().strip() == 'up'
        trk = procs.Node('order_tracker', ['--ros-args', '-p', 'use_sim_time:=true',
                                           '-p', 'exit_at_end:=true', '-p', 'report:=none'],
                         domain_env)
        trk.wait_line('passed over', timeout=120)   # it has the clock before the data
        sim = procs.Node('powertrain_sim', [
            '--ros-args', '-p', f'config:={config_path("idle_dmf.yaml")}', '-p', 'profile:=idle',
            '-p', 'duration:=3.0', '-p', 'rate:=1.0', '-p', 'wait_for:=1', '-p', 'clock:=false',
            '-p', 'use_sim_time:=true'], domain_env)
        # the simulator meets the peer's /clock (20 Hz, best effort) only once discovery is
        # done: at rate 4 over 1 s it ran 0.25 s, which a loaded machine's discovery outlasted
        sim.wait_line('passed over', timeout=120)
        code, text = sim.finish(timeout=300)
        assert code == 0, text
        assert text.count('(before 0) passed over') == 1, text
        code, text = trk.finish(timeout=120)
    finally:
        peer.kill()
        peer.wait()
    assert code == 0, text
    assert 'internal error' not in text and 'Traceback' not in text, text
    assert text.count('use_sim_time: /clock at -5 s (before 0) passed over') == 1, text
    assert re.search(r'order_tracker: \d+ samples, 0 dropped, 0 gaps, [1-9]\d* estimates',
                     text), text


# -- the data's own time (t_s) jumping ahead ---------------------------------------------------
FS = 2000.0


def steady(t):
    w = 2000.0 * math.pi / 30.0
    return np.vstack([w + 5.0 * np.sin(2.0 * w * t), w + 1.0 * np.sin(2.0 * w * t)])


def test_a_tracker_input_jumping_ahead_is_a_new_run_not_a_flood_of_estimates():
    """/dmf/speeds whose t_s jumps 1000 s ahead (a source switched to epoch stamps, a DAQ
    bridge stopped and started): the tracker node takes it as a new run, as it takes time
    going back, instead of tracking through the hole (50 000 flagged estimates here; a jump
    of 1e6 s made 5e7, 19 s of CPU and gigabytes); a hole of 2 s is tracked through, its
    estimates flagged, as before."""
    from types import SimpleNamespace

    from dmf_cpva_ros.nodes.common import FirstSubscriberBacklog
    from dmf_cpva_ros.nodes.order_tracker import OrderTracker
    from dmf_cpva_ros.topics import StreamCounts, pack_order_estimate
    from dmf_cpva_ros.tracking.streaming import DualTracker

    said = []
    pub = SimpleNamespace(get_subscription_count=lambda: 0, publish=lambda m: None)
    node = SimpleNamespace(
        stream=StreamCounts(FS), rows=[], n_estimates=0, runs=1, flagged=0, below_min=0,
        last_rpm=float('nan'), last_wall=None, NEW_RUN_BACK=OrderTracker.NEW_RUN_BACK,
        pub_orders=pub, orders_out=FirstSubscriberBacklog(pub, 30, pack_order_estimate),
        get_logger=lambda: SimpleNamespace(info=lambda m: None,
                                           warn=lambda m, **k: said.append(m)))
    node._make_trackers = lambda: setattr(node, 'tracker', DualTracker((2.0,), fs=FS))
    node._new_run = lambda *a: OrderTracker._new_run(node, *a)
    node._make_trackers()

    def feed(t0, seconds):
        t = t0 + np.arange(int(seconds * FS)) / FS
        omega = steady(t)
        for i in range(0, len(t), 100):
            OrderTracker._ingest(node, t[i:i + 100], omega[:, i:i + 100],
                                 np.zeros((2, len(t[i:i + 100])), dtype=np.uint8))
    feed(0.0, 2.0)
    before = node.n_estimates
    feed(1002.0, 2.0)
    assert node.runs == 2 and node.n_estimates < 2 * before + 10, (node.runs, node.n_estimates)
    assert len(said) == 1 and 'jumped ahead from 1.9995 s to 1002.0000 s' in said[0], said
    assert 'new run of the source (run 2)' in said[0]
    made = node.n_estimates
    feed(1006.0, 1.0)                        # a hole of 2 s: the same run, tracked through
    assert node.runs == 2 and node.n_estimates - made > 100
    assert node.stream.gaps == 1


def test_the_live_page_takes_time_jumping_ahead_as_a_new_run():
    """The live page's runs (and with them its order map's tracker) follow the same rule as
    the tracker node: 1000 s ahead is a new run, 2 s ahead the same one."""
    from dmf_cpva_ros.dashboard.state import State
    st = State()
    t = np.arange(200) / FS
    for t0 in (0.0, 2.0):
        st.add_speeds(t0 + t, steady(t0 + t))
    assert len(st.runs) == 1
    st.add_speeds(1000.0 + t, steady(1000.0 + t))
    assert len(st.runs) == 2
    st.add_speeds(1002.0 + t, steady(1002.0 + t))
    assert len(st.runs) == 2


def test_the_live_page_keeps_one_run_across_a_tracker_restarted_for_long():
    """A tracker down for 15 s mid-run (stopped, a parameter changed, started again) while the
    speeds ran on: its estimates' time jumped ahead past 10 s, which the page took for a new
    run, and it split the run-up in two (docs/dashboard.md: a tracker restarted mid-run
    continues the same run).  The speeds went on through the hole, so it is the same run;
    the speeds themselves jumping ahead still is a new one."""
    from dmf_cpva_ros.dashboard.state import State
    st = State()
    fields = len(st.current.fields)
    t = np.arange(100) / FS
    for k in range(600):                     # 30 s of speeds, the estimates missing 5 - 20 s
        t0 = 0.05 * k
        st.add_speeds(t0 + t, steady(t0 + t))
        if t0 < 5.0 or t0 >= 20.0:
            st.add_estimate([t0, 1900.0, 0.0] + [1.0] * (fields - 3))
    assert len(st.runs) == 1 and len(st.current.est) == 300
    st.add_speeds(1000.0 + t, steady(1000.0 + t))
    assert len(st.runs) == 2
    st.add_estimate([1000.0, 1900.0, 0.0] + [1.0] * (fields - 3))
    assert len(st.runs) == 2

"""Time and interoperability as an independent tool sees it: bags written by rosbags' Writer
(mcap and sqlite3, with and without /clock, stamps at the epoch) replayed by ``bag_player``
into the tracker, and what a subscriber of one's own gets.  Process tests wait on
conditions with deadlines (test/procs.py), never on fixed sleeps."""
import itertools
import os
import pathlib
import subprocess

import pytest

from dmf_cpva_ros import domains, pipeline

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED = os.path.join(HERE, '..', 'bags', 'runup_dmf')
F64 = 'std_msgs/msg/Float64MultiArray'


@pytest.fixture(scope='module')
def domain():
    """A domain of this module's own, from ROS_DOMAIN_ID on when that is set (a developer's
    range on a shared machine), else any free one."""
    start = os.environ.get('ROS_DOMAIN_ID')
    held = domains.lease(int(start) if start and domains.FIRST <= int(start) <= domains.LAST
                         else None)
    yield held.domain
    held.release()


def replay(bag, domain):
    res = subprocess.run(pipeline.executable('dmf-cpva') + [
        'replay', str(bag), '--damper', 'dmf', '--domain', str(domain)],
        capture_output=True, text=True, timeout=300,
        env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert 'Traceback' not in res.stdout + res.stderr, res.stderr
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


@pytest.fixture(scope='module')
def shipped_table(domain):
    out = replay(SHIPPED, domain)
    assert '0 dropped, 0 gaps' in out, out
    return out[out.index('Table 9 analog'):]


def rewrite_ties_swapped(src, out, storage):
    """``src``'s /dmf/speeds written again by rosbags' Writer, the batches that share one log
    time stored the other way round (equal log times have no order in rosbag2); returns
    the number of such groups."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    swapped = 0
    with AnyReader([pathlib.Path(src)], default_typestore=ts) as r, \
            Writer(out, version=9, storage_plugin=plugin) as w:
        cs = [c for c in r.connections if c.topic == '/dmf/speeds']
        conn = w.add_connection('/dmf/speeds', F64, typestore=ts)
        msgs = [(t, bytes(raw)) for _, t, raw in r.messages(connections=cs)]
        for _, grp in itertools.groupby(msgs, key=lambda m: m[0]):
            grp = list(grp)
            swapped += len(grp) > 1
            for t, raw in reversed(grp):
                w.write(conn, t, raw)
    return swapped


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_replay_of_batches_of_one_log_time_stored_the_other_way_round(tmp_path, domain,
                                                                       shipped_table, storage):
    """The shipped run-up holds 16 pairs of /dmf/speeds batches logged at one time; stored
    the other way round (rosbags' Writer, as given), ``track`` and ``view`` read them in
    sample order, but ``bag_player`` published them in file order and the tracker dropped
    each pair as reordered: 1700 samples dropped, 16 gaps, 98 of 894 estimates flagged."""
    bag = tmp_path / f'swapped_{storage}'
    assert rewrite_ties_swapped(SHIPPED, str(bag), storage) >= 5
    out = replay(bag, domain)
    assert 'order_tracker: 35983 samples, 0 dropped, 0 gaps, 894 estimates (0 flagged)' \
        in out, out
    assert out[out.index('Table 9 analog'):] == shipped_table


def test_ties_in_sample_order_keeps_the_other_topics_places():
    """The pure reordering: only the messages of the named topics at one log time change
    places among themselves; a message that is no Float64MultiArray sorts last."""
    import numpy as np

    from dmf_cpva_ros.bag.cdr import encode_rows
    from dmf_cpva_ros.bag.reader import ties_in_sample_order

    def batch(t0):
        return encode_rows(np.vstack([t0 + np.arange(3) * 5e-4, np.ones((4, 3))]))
    msgs = [('/clock', 'c', b'c1', 10, None), ('/s', F64, batch(0.2), 10, None),
            ('/a', F64, batch(0.2), 10, None), ('/s', F64, batch(0.1), 10, None),
            ('/a', F64, batch(0.1), 10, None), ('/s', F64, batch(0.3), 20, None),
            ('/s', F64, b'junk', 30, None), ('/s', F64, batch(0.4), 30, None)]
    out = list(ties_in_sample_order(iter(msgs), ['/s']))
    assert [m[0] for m in out] == [m[0] for m in msgs]
    assert [m[2] for m in out] == [b'c1', batch(0.1), batch(0.2), batch(0.2), batch(0.1),
                                   batch(0.3), batch(0.4), b'junk']


@pytest.mark.parametrize('profile', ['runup', 'idle'])
def test_true_accel_carries_exactly_the_times_of_its_speeds(profile):
    """docs/ros_integration.md: "/dmf/true_accel batches carry exactly the times of the
    /dmf/speeds batch they belong to".  A subscriber joining the two on t_s (as the shipped
    bags' readers would) found 1468 of the run-up's 35983 stamps one bit off (16.514499999999998
    against 16.5145): the accelerations were stamped with the solver's times, the speeds with
    the 2 kHz grid's.  Computed as powertrain_sim does (no node, no DDS)."""
    import numpy as np

    from dmf_cpva_ros.config import load_config
    from dmf_cpva_ros.live import LiveSimulator
    from dmf_cpva_ros.nodes.common import default_config
    sim = LiveSimulator(load_config(default_config()), profile, duration=6.0)
    n = 0
    while True:
        batches = sim.next_batches(100)
        if not batches:
            break
        for b in batches:
            assert b.accel_t.tobytes() == b.t.tobytes(), (b.t[0], np.abs(b.accel_t - b.t).max())
            n += len(b.t)
    assert n > 11000

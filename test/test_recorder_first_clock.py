"""A recorder on sim time started while a simulation runs: the messages that come before its
first /clock (discovery gives the topics in no fixed order) were logged at sim time 0 (24
/dmf/orders estimates of t = 3.0 - 3.5 s at 0.000 s; session 20's audit).  They are held
until that first /clock and logged at its time; with no /clock at all they are written at 0
after a short hold (a kill never loses more than that).  The node's methods, driven by hand:
which topic is discovered first is not something a process test can choose."""
import types

from dmf_cpva_ros import topics
from dmf_cpva_ros.nodes.bag_recorder import BagRecorder


def recorder():
    node = BagRecorder.__new__(BagRecorder)       # the methods, without a ROS context
    written = []
    node.__dict__.update(
        done=False, sim_time=True, sim_ns=None, clock_offset=0, clock_runs=1, _held=[],
        _held_since=None, held_to_clock=0, last_msg=0.0,
        bag=types.SimpleNamespace(write=lambda t, raw, recv, send: written.append((t, recv))))
    logger = types.SimpleNamespace(warning=lambda *a, **k: None, info=lambda *a, **k: None)
    clock = types.SimpleNamespace(now=lambda: types.SimpleNamespace(nanoseconds=0))
    node.get_logger = lambda: logger
    node.get_clock = lambda: clock
    return node, written


def test_messages_before_the_first_clock_are_logged_at_its_time():
    node, written = recorder()
    for _ in range(3):
        node._on_msg('/dmf/orders', b'raw', {'source_timestamp': 1})
    assert written == []                                  # held
    node._on_clock(topics.clock_cdr(3.5))
    node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    assert written == [('/dmf/orders', 3_500_000_000)] * 3 + [('/dmf/speeds', 3_500_000_000)]
    assert node.held_to_clock == 3 and not getattr(node, 'before_clock', 0)


def test_without_a_clock_they_are_written_at_0_after_the_hold():
    node, written = recorder()
    node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    node._held_since -= node.HOLD_S                       # the hold is over
    node._on_msg('/dmf/speeds', b'raw', {'source_timestamp': 1})
    assert written == [('/dmf/speeds', 0)] * 2
    assert node.before_clock == 2 and node.held_to_clock == 0

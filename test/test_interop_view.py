"""``dmf-cpva view`` of bags written by another tool (rosbags' Writer, as ``ros2 bag record
-a`` leaves them): a topic recorded without messages is as good as absent.  No ROS here: the
page runs in-process."""
import os
import subprocess
import sys

import pytest
from rosbags_copy import F64, SHIPPED, rosbags_copy

from dmf_cpva_ros.bag.reader import BagReader
from dmf_cpva_ros.dashboard.view import view_topics
from dmf_cpva_ros.errors import DmfCpvaError

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _rewrite(path, topics=('/dmf/speeds',), empty=()):
    """The shipped run-up's first 60 batches of ``topics``, rewritten by rosbags, plus the
    ``empty`` topics with a connection and no message."""
    return rosbags_copy(path, topics, empty, limit=60)


def test_an_empty_orders_topic_beside_the_speeds_is_tracked_not_shown_as_recorded(tmp_path):
    """A recording of a tracker that advertised /dmf/orders and never estimated (or one
    stopped before its first estimate): the page showed 0 estimates 'recorded in the bag'
    and never tracked the 60 batches of speeds the bag holds."""
    bag = _rewrite(tmp_path / 'b', empty=('/dmf/orders',))
    with BagReader(bag) as r:
        assert view_topics(r) == ('/dmf/speeds', None)


def test_an_empty_speeds_topic_is_refused_in_one_line_as_track_refuses_it(tmp_path):
    """It served an empty page ('0 samples ... serving until Ctrl-C'), where ``track`` says
    'topic /dmf/speeds has no messages' with status 2."""
    bag = _rewrite(tmp_path / 'b', topics=(), empty=('/dmf/speeds',))
    with pytest.raises(DmfCpvaError, match=r'topic /dmf/speeds has no messages$'):
        with BagReader(bag) as r:
            view_topics(r)
    p = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'view', bag, '--all',
                        '--port', '0'], capture_output=True, text=True, timeout=30,
                       env={**os.environ, 'PYTHONPATH': ROOT})
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stderr.strip().splitlines() == [
        f'dmf-cpva: error: {bag}: topic /dmf/speeds has no messages'], p.stderr
    assert 'Traceback' not in p.stderr and 'http://' not in p.stdout


def test_an_empty_orders_topic_alone_is_refused_naming_it(tmp_path):
    bag = _rewrite(tmp_path / 'b', topics=(), empty=('/dmf/orders',))
    with pytest.raises(DmfCpvaError, match=r'topic /dmf/orders has no messages \(and the bag '
                                           r'has no /dmf/speeds to track\)'):
        with BagReader(bag) as r:
            view_topics(r)


def test_speeds_beside_other_topics_are_tracked(tmp_path):
    bag = _rewrite(tmp_path / 'b', topics=('/dmf/speeds', '/clock'))
    with BagReader(bag) as r:
        assert view_topics(r) == ('/dmf/speeds', None)


def _float32_speeds(path, also_orders=False):
    """40 batches of /dmf/speeds as Float32MultiArray (another tool's bridge); with
    ``also_orders`` those go to /dmf/orders instead, beside the shipped Float64 speeds."""
    import numpy as np
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    f32 = 'std_msgs/msg/Float32MultiArray'
    w = Writer(str(path), version=9)
    w.open()
    out = w.add_connection('/dmf/orders' if also_orders else '/dmf/speeds', f32, typestore=ts)
    keep = w.add_connection('/dmf/speeds', F64, typestore=ts) if also_orders else None
    with Reader(SHIPPED) as r:
        speeds = [c for c in r.connections if c.topic == '/dmf/speeds']
        for k, (c, t, raw) in enumerate(r.messages(speeds)):
            if k == 40:
                break
            m = ts.deserialize_cdr(raw, c.msgtype)
            w.write(out, t, ts.serialize_cdr(ts.types[f32](
                layout=m.layout, data=m.data.astype(np.float32)), f32))
            if keep is not None:
                w.write(keep, t, raw)
    w.close()
    return str(path)


def test_speeds_of_another_type_are_named_with_the_bag_and_topic(tmp_path):
    """'dmf-cpva: error: truncated Float64MultiArray' (no bag, no topic, and not the cause);
    track says the line below."""
    bag = _float32_speeds(tmp_path / 'b')
    with pytest.raises(DmfCpvaError) as err:
        with BagReader(bag) as r:
            view_topics(r)
    assert str(err.value) == (f'{bag}: /dmf/speeds is std_msgs/msg/Float32MultiArray, '
                              f'expected std_msgs/msg/Float64MultiArray')


def test_orders_of_another_type_beside_the_speeds_leave_the_speeds_tracked(tmp_path):
    bag = _float32_speeds(tmp_path / 'b', also_orders=True)
    with BagReader(bag) as r:
        assert view_topics(r) == ('/dmf/speeds', None)


def test_replay_of_an_empty_speeds_topic_starts_no_process_and_says_why(tmp_path):
    """'dmf-cpva: error: replay of BAG: order_tracker received no speeds on /dmf/speeds (see
    /tmp/dmf_replay_.../order_tracker.log)', after starting the player and the tracker; now
    track's line, before any process (so no ROS domain is needed here)."""
    bag = _rewrite(tmp_path / 'b', topics=('/clock',), empty=('/dmf/speeds',))
    p = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'replay', bag],
                       capture_output=True, text=True, timeout=60,
                       env={**os.environ, 'PYTHONPATH': ROOT})
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stderr.strip() == f'dmf-cpva: error: {bag}: topic /dmf/speeds has no messages'
    assert 'bag_player' not in p.stdout, p.stdout


def test_batches_of_one_log_time_stored_the_other_way_round_are_not_dropped(tmp_path):
    """The shipped run-up holds 16 pairs of /dmf/speeds batches logged at one time (its
    recorder's clock a batch ahead); the python mcap writer stores them as it is given them,
    here each pair the other way round (what a tool that rewrote the bag may do: equal log
    times have no order).  The page dropped those batches as reordered (700 samples, 7 gaps,
    43 estimates flagged), where track reads them in sample order."""
    from mcap_ros2.writer import Writer as McapRos2Writer
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from dmf_cpva_ros.bag.msgdefs import definition
    from dmf_cpva_ros.dashboard.feed import Feeder
    from dmf_cpva_ros.dashboard.state import State
    from dmf_cpva_ros.dashboard.view import replay_into
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(SHIPPED) as r:
        batches = [(t, ts.deserialize_cdr(raw, c.msgtype)) for c, t, raw in
                   r.messages([c for c in r.connections if c.topic == '/dmf/speeds'])]
    ties = {t for (t, _), (u, _) in zip(batches, batches[1:]) if t == u}
    assert len(ties) >= 5
    swapped = []
    for t, m in batches:
        if t in ties and swapped and swapped[-1][0] == t:
            swapped.insert(len(swapped) - 1, (t, m))
        else:
            swapped.append((t, m))
    assert [m.data[0] for _, m in swapped] != [m.data[0] for _, m in batches]
    bag = str(tmp_path / 'swapped.mcap')
    with open(bag, 'wb') as fh:
        w = McapRos2Writer(fh)
        schema = w.register_msgdef(F64, definition(F64))
        for t, m in swapped:
            w.write_message('/dmf/speeds', schema, {
                'layout': {'dim': [{'label': d.label, 'size': d.size, 'stride': d.stride}
                                   for d in m.layout.dim], 'data_offset': 0},
                'data': m.data.tolist()}, log_time=t, publish_time=t)
        w.finish()
    state = State(orders=(2.0,))
    c = replay_into(state, Feeder(state, threaded=False), bag, rate=0.0)
    assert (c.samples, c.dropped, c.gaps, c.bad, c.flagged) == (35983, 0, 0, 0, 0)

"""``dmf-cpva view`` of bags written by another tool (rosbags' Writer, as ``ros2 bag record
-a`` leaves them): a topic recorded without messages is as good as absent.  No ROS here: the
page runs in-process."""
import os
import subprocess
import sys

import pytest

from dmf_cpva_ros.bag.reader import BagReader
from dmf_cpva_ros.dashboard.view import view_topics
from dmf_cpva_ros.errors import DmfCpvaError

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SHIPPED = os.path.join(ROOT, 'bags', 'runup_dmf')
F64 = 'std_msgs/msg/Float64MultiArray'


def _rewrite(path, topics=('/dmf/speeds',), empty=(), limit=60):
    """The first ``limit`` batches of the shipped run-up's ``topics`` rewritten by rosbags'
    Writer, plus the ``empty`` topics (of Float64MultiArray) with a connection and no
    message."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    w = Writer(str(path), version=9)
    w.open()
    conns, n = {}, {}
    with Reader(SHIPPED) as r:
        wanted = [c for c in r.connections if c.topic in topics]
        for c, t, raw in r.messages(wanted) if wanted else ():
            if n.get(c.topic, 0) >= limit:
                continue
            if c.topic not in conns:
                conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=ts)
            w.write(conns[c.topic], t, raw)
            n[c.topic] = n.get(c.topic, 0) + 1
    for topic in empty:
        w.add_connection(topic, F64, typestore=ts)
    w.close()
    return str(path)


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

"""The shipped run-up bag as another tool writes it: rewritten by rosbags' Writer (the
interop tests edit, empty or swap what it wrote)."""
import os

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED = os.path.join(os.path.dirname(HERE), 'bags', 'runup_dmf')
F64 = 'std_msgs/msg/Float64MultiArray'


def rosbags_copy(path, topics=None, empty=(), limit=40, storage='mcap'):
    """The first ``limit`` messages of each of the shipped run-up's ``topics`` (all: None),
    plus the ``empty`` topics (of Float64MultiArray) with a connection and no message, as a
    bag at ``path`` of rosbag2 version 9 in ``storage`` (mcap / sqlite3); its path."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    w = Writer(str(path), version=9, storage_plugin=plugin)
    w.open()
    conns, n = {}, {}
    with Reader(SHIPPED) as r:
        wanted = [c for c in r.connections if topics is None or c.topic in topics]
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

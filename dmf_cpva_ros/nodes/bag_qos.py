"""rosbag2 QoS dictionaries (dmf_cpva_ros.bag.qos) as rclpy QoS profiles, for the bag nodes."""
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from ..bag.qos import finite

# History does not decide compatibility.  A publisher keeps the last DEPTH messages (the
# player waits for acknowledgements every PLAYER_WINDOW of them at rate 0, so none it still
# holds for a peer is overwritten); the recorder's subscriptions keep all, so that a burst
# faster than it writes is held until written, not overwritten in its reader's history.
DEPTH = 1000
_REL = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT}
_DUR = {'volatile': DurabilityPolicy.VOLATILE,
        'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}
_LIV = {'automatic': LivelinessPolicy.AUTOMATIC,
        'manual_by_topic': LivelinessPolicy.MANUAL_BY_TOPIC}


def profile(policies, depth=DEPTH, keep_all=False):
    """A keep-last QoSProfile (``keep_all``: keep-all) from a dict of rosbag2 policies (None:
    reliable, volatile)."""
    policies = policies or {}
    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
                     depth=depth,
                     reliability=_REL.get(policies.get('reliability'),
                                          ReliabilityPolicy.RELIABLE),
                     durability=_DUR.get(policies.get('durability'), DurabilityPolicy.VOLATILE))
    if policies.get('liveliness') in _LIV:
        qos.liveliness = _LIV[policies['liveliness']]
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        ns = finite(policies.get(key))
        if ns is not None:
            setattr(qos, key, Duration(nanoseconds=ns))
    return qos


def describe(qos):
    return f'{qos.reliability.name.lower()}, {qos.durability.name.lower()}'

"""An independent subscriber with QoS other than the project's (plain rclpy, its own process).

    python audit8_bags_qos_listener.py SPEC_JSON OUT_JSON

SPEC: {"subs": {label: {"topic", "type", "reliability": reliable|best_effort,
"durability": volatile|transient_local, "history": keep_last|keep_all, "depth": N,
"expect": N}}, "timeout": s}.  A subscription with ``expect`` 0 is one that should not match:
the listener waits for its requested-incompatible-QoS event instead of messages.  Prints READY
once the subscriptions exist; writes {label: {"count": n, "incompatible": [policy names]}} to
OUT when every subscription has its messages (or its event), or at the timeout; with "hold"
it then stays (its subscriptions with it, so that the publisher sees them too) until stdin
closes; then leaves through ``os._exit`` (see bag_listener.py).
"""
import json
import os
import sys
import time

os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

from bag_listener import message_class  # noqa: E402
import rclpy  # noqa: E402
from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    QoSPolicyKind,
    QoSProfile,
    ReliabilityPolicy,
)


def main():
    spec = json.loads(sys.argv[1])
    out = sys.argv[2]
    rclpy.init()
    node = rclpy.create_node('audit8_qos_listener')
    got = {k: {'count': 0, 'incompatible': []} for k in spec['subs']}
    subs = []
    for label, s in spec['subs'].items():
        keep_all = s.get('history') == 'keep_all'
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
            depth=int(s.get('depth', 10)),
            reliability=ReliabilityPolicy.BEST_EFFORT if s.get('reliability') == 'best_effort'
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if s.get('durability') ==
            'transient_local' else DurabilityPolicy.VOLATILE)

        def on_msg(_raw, k=label):
            got[k]['count'] += 1

        def on_incompatible(event, k=label):
            got[k]['incompatible'].append(QoSPolicyKind(event.last_policy_kind).name)

        subs.append(node.create_subscription(
            message_class(s['type']), s['topic'], on_msg, qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=on_incompatible)))
    print('READY', flush=True)

    def done():
        return all(got[k]['count'] >= s['expect'] if s['expect'] else got[k]['incompatible']
                   for k, s in spec['subs'].items())

    deadline = time.monotonic() + spec.get('timeout', 120.0)
    while time.monotonic() < deadline and not done():
        rclpy.spin_once(node, timeout_sec=0.1)
    tmp = out + '.part'
    with open(tmp, 'w') as fh:
        json.dump(got, fh)
    os.replace(tmp, out)
    sys.stdout.flush()
    if spec.get('hold'):
        sys.stdin.read()
    os._exit(0)


if __name__ == '__main__':
    main()

"""An independent subscriber for the bag tests (a separate process with plain rclpy).

    python bag_listener.py SPEC_JSON OUT_JSON

SPEC: {"topics": {name: {"type": "pkg/msg/T", "reliability": ..., "durability": ...,
"expect": N}}, "timeout": s}.  Subscribes raw, prints READY once its subscriptions exist,
and writes {name: [sha256 of each message's bytes, in arrival order]} to OUT when every topic
has its N messages or the timeout passes.  It then leaves through ``os._exit``: the result is
on disk, and a DDS teardown that stalls on a loaded machine must not keep the process (and the
test waiting on it) alive.  A watchdog thread writes what has arrived and exits 3 if the spin
loop itself is stuck past the timeout.
"""
import hashlib
import importlib
import json
import os
import sys
import threading
import time

os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

import rclpy  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402


def message_class(type_name):
    pkg, kind, name = type_name.split('/')
    module = importlib.import_module(f'{pkg}.{kind}')
    if kind == 'srv' and name.endswith('_Event'):
        return getattr(module, name[:-len('_Event')]).Event
    return getattr(module, name)


def main():
    spec = json.loads(sys.argv[1])
    out = sys.argv[2]
    rclpy.init()
    node = rclpy.create_node('bag_listener')
    got = {t: [] for t in spec['topics']}
    subs = []
    for topic, s in spec['topics'].items():
        qos = QoSProfile(
            depth=1000,
            reliability=ReliabilityPolicy.BEST_EFFORT if s.get('reliability') == 'best_effort'
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if s.get('durability') ==
            'transient_local' else DurabilityPolicy.VOLATILE)
        subs.append(node.create_subscription(
            message_class(s['type']), topic,
            lambda raw, t=topic: got[t].append(hashlib.sha256(raw).hexdigest()), qos, raw=True))
    timeout = spec.get('timeout', 60.0)
    lock = threading.Lock()

    def finish(code):
        with lock:                       # one writer: the loop or the watchdog, not both
            tmp = out + '.part'
            with open(tmp, 'w') as fh:
                json.dump({t: list(v) for t, v in got.items()}, fh)
            os.replace(tmp, out)
            sys.stdout.flush()
            os._exit(code)

    watchdog = threading.Timer(timeout + 10.0, finish, args=(3,))
    watchdog.daemon = True
    watchdog.start()
    print('READY', flush=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(len(got[t]) >= s['expect'] for t, s in spec['topics'].items()):
            break
        rclpy.spin_once(node, timeout_sec=0.1)
    finish(0)


if __name__ == '__main__':
    main()

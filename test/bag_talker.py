"""A publisher for the recorder tests (a separate process with plain rclpy).

    python bag_talker.py SPEC_JSON

SPEC: {"topic", "n", "reliability", "durability", "wait_subs" (0: publish at once),
"clock_start_s" (publish /clock = that + k * 0.01 s before message k; omitted: no /clock),
"burst" (true: all n at once, no pause), "clock_back_at" (from message k on, the clock starts
over at clock_start_s: a new run)}.
Publishes std_msgs/String "msg k" for k < n every 5 ms (or in one burst), prints DONE, then
stays alive (its transient_local history with it) until stdin closes.
"""
import json
import os
import sys
import threading
import time

os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

import rclpy  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from dmf_cpva_ros.nodes.exit_watchdog import arm  # noqa: E402


def main():
    spec = json.loads(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node('bag_talker')
    qos = QoSProfile(
        depth=max(1000, spec['n']),
        reliability=ReliabilityPolicy.BEST_EFFORT if spec['reliability'] == 'best_effort'
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec['durability'] == 'transient_local'
        else DurabilityPolicy.VOLATILE)
    pub = node.create_publisher(String, spec['topic'], qos)
    clock = node.create_publisher(Clock, '/clock', 10) if 'clock_start_s' in spec else None
    # raced: after 60 s without its subscribers (a recorder's cold start on a loaded machine)
    # the talker published all the same, to nobody, and the test failed on missing messages;
    # now it waits longer and says so, without DONE, when they never came
    deadline = time.monotonic() + 240.0
    n_subs = spec.get('wait_subs', 0)

    def ready():
        return pub.get_subscription_count() >= n_subs and \
            (clock is None or clock.get_subscription_count() >= n_subs)

    while n_subs and not ready() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if n_subs and not ready():
        print(f'talker: fewer than {n_subs} subscribers within 240 s', flush=True)
        arm(1)
        sys.exit(1)
    if clock is not None:                    # the clock runs before the first message
        c = Clock()
        c.clock.sec = int(spec['clock_start_s'])
        clock.publish(c)
        rclpy.spin_once(node, timeout_sec=0.05)
    for k in range(spec['n']):
        if clock is not None:
            c = Clock()
            ns = int(spec['clock_start_s'] * 1e9) + \
                (k % spec.get('clock_back_at', spec['n'] + 1)) * 10_000_000
            c.clock.sec, c.clock.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
            clock.publish(c)
        pub.publish(String(data=f'msg {k}'))
        if not spec.get('burst'):
            rclpy.spin_once(node, timeout_sec=0.005)
    print('DONE', flush=True)
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    while not stop.is_set():
        rclpy.spin_once(node, timeout_sec=0.1)
    arm(0)              # a teardown hung in rcl / Fast DDS ends at a deadline
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()

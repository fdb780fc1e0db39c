"""``order_dashboard``: the live order-tracking page in the browser.

Subscribes to ``/dmf/orders`` (the tracker's estimates), ``/dmf/speeds`` and ``/diagnostics``
and serves a live page at http://HOST:PORT/ (default http://127.0.0.1:8080/; nothing listens
on another address unless ``host`` says so): order cuts against rpm for every tracked order,
J8 and J10 apart, with the paper's points when ``damper`` is named; the attenuation; an order
map of the current run (computed here from the speeds over ``map_orders``); speed and overall
levels against time; the diagnostics.  A stream's time going back, or the page's button,
starts a new run; the last run stays for comparison.
"""
import sys

from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64MultiArray

from .. import topics
from ..dashboard.feed import Feeder, diagnostics_from_msg
from ..dashboard.server import DashboardServer
from ..dashboard.state import State
from .common import STATUS_QOS, STREAM_SUB_QOS, ParamNode, run_node

# name: (default, description, range, read_only): --help, descriptors, config/params.
PARAMETERS = {
    'port': (8080, 'HTTP port of the page, 0 for any free one (the URL is logged)', (0, 65535),
             True),
    'host': ('127.0.0.1', 'address to listen on; 127.0.0.1 keeps the page on this machine',
             None, True),
    'orders': ([2.0], "orders in /dmf/orders, as the tracker's orders parameter", (0.0, 24.0),
               True),
    'damper': ('', "dmf | bifilar: mark the paper's vehicle-test points; empty for none",
               None, True),
    'map_orders': ([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5,
                    8.0], 'orders of the order map, computed here from /dmf/speeds',
                   (0.0, 24.0), True),
    'map_hop': (0.1, 'time between order-map estimates [s]', (0.01, 2.0), True),
    'map_rpm_bin': (50.0, 'rpm bin width of the order map [rpm]', (1.0, 1000.0), True),
    'update_hz': (25.0, 'page updates per second at most while data arrives', (5.0, 100.0),
                  True),
    'stale_after': (1.0, 'a stream silent this long is shown as "no data" [s]', (0.1, 60.0),
                    True),
    'max_points': (100000, 'estimates per run; a longer run continues in a new one',
                   (1000, 1000000), True),
}
DEFAULTS = {name: spec[0] for name, spec in PARAMETERS.items()}
CHECKS = {
    'port': (lambda v: 0 <= v <= 65535, 'a port in [0, 65535] (0: any free port)'),
    'host': (lambda v: len(v) > 0, 'an address (127.0.0.1, ::1, 0.0.0.0, a host name)'),
    'orders': (lambda v: len(v) > 0 and len(set(v)) == len(v) and all(0 < k <= 24 for k in v),
               'a list of distinct orders in (0, 24]'),
    'damper': (lambda v: v in ('', 'none', 'dmf', 'bifilar'), "'', dmf or bifilar"),
    'map_orders': (lambda v: 0 < len(v) <= 64 and all(0 < k <= 24 for k in v),
                   'a list of 1 to 64 orders in (0, 24]'),
    'map_hop': (lambda v: 0.01 <= v <= 2.0, 'seconds in [0.01, 2]'),
    'map_rpm_bin': (lambda v: 1.0 <= v <= 1000.0, 'a bin width in [1, 1000] rpm'),
    'update_hz': (lambda v: 5.0 <= v <= 100.0, 'a rate in [5, 100] per second'),
    'stale_after': (lambda v: 0.1 <= v <= 60.0, 'seconds in [0.1, 60]'),
    'max_points': (lambda v: 1000 <= v <= 1000000, 'an integer in [1000, 1000000]'),
}


class OrderDashboard(ParamNode):
    label = 'order_dashboard'
    EVENTS_EXECUTOR = True
    PARAMETERS = PARAMETERS

    def __init__(self):
        super().__init__('order_dashboard')
        self.declare_all(CHECKS)
        p = {name: self.param(name) for name in DEFAULTS}
        if p['damper'] == 'none':
            p['damper'] = ''
        self.state = State(orders=p['orders'], damper=p['damper'], map_orders=p['map_orders'],
                           rpm_bin=p['map_rpm_bin'], max_points=p['max_points'],
                           stale_after=p['stale_after'], source='live ROS 2 topics')
        self.feeder = Feeder(self.state, map_hop=p['map_hop'])
        self.server = DashboardServer(self.state, host=p['host'], port=p['port'],
                                      update_hz=p['update_hz'])
        # raw subscriptions: the wire bytes go through the package's own CDR decoder, the
        # same path as a bag replayed by dmf-cpva view
        self.create_stream_subscription(Float64MultiArray, topics.ORDERS,
                                        self.guarded(self._on_orders), STREAM_SUB_QOS,
                                        raw=True)
        self.create_stream_subscription(Float64MultiArray, topics.SPEEDS,
                                        self.guarded(self._on_speeds), STREAM_SUB_QOS,
                                        raw=True)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                 self.guarded(self._on_diagnostics), STATUS_QOS)
        self.server.start()
        self.get_logger().info(f'serving {self.server.url} (orders '
                               f'{", ".join(f"{k:g}" for k in p["orders"])}'
                               f'{", damper " + p["damper"] if p["damper"] else ""})')
        print(f'order_dashboard: serving {self.server.url}', flush=True)

    def _on_orders(self, raw):
        self.feeder.orders_raw(raw)

    def _on_speeds(self, raw):
        self.feeder.speeds_raw(raw)

    def _on_diagnostics(self, msg):
        # /diagnostics is shared by every namespace: a dashboard in /car1 shows /car1's
        # statuses (named 'car1/order_tracker: ...'), one in the root namespace all of them
        ns = self.get_namespace().strip('/')
        found = diagnostics_from_msg(msg)
        if ns:
            found = [d for d in found if d['name'].startswith(ns + '/')]
        if found:
            self.state.add_diagnostics(found)

    def spin(self):
        import rclpy
        while rclpy.ok():
            self.spin_once(timeout_sec=0.1)

    def close(self):
        self.server.stop()
        self.feeder.close()
        c = self.state.counts
        print(f'order_dashboard: {c["estimates"]} estimates, {c["speed_batches"]} speed '
              f'batches, {c["runs"]} run(s), {c["malformed"]} malformed', flush=True)


def main(args=None):
    sys.exit(run_node(OrderDashboard, args, __doc__))


if __name__ == '__main__':
    main()

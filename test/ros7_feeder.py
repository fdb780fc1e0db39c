"""An independent /dmf/speeds source for process tests of order_tracker (plain rclpy, message
objects, none of the package's code): runs a plan of steps given as JSON in argv[1], prints one
line per step, and exits 0 once every step is done (1 and the reason on a deadline).

Steps:
  {"matched": true}   wait for a subscriber of /dmf/speeds and a publisher of /dmf/orders;
  {"run": RPM, "t0": S, "seconds": S, "order2": A}   batches of 100 samples at 2 kHz of a speed
      w(t) = w0 + A sin(2 w0 t) [rad/s] (the acceleration's 2nd order is 2 w0 A rad/s^2),
      time stamps from t0, published as fast as the subscriber acknowledges them;
  {"orders_until": S, "rpm_above": R}   wait until an estimate with t_s >= S (and rpm > R)
      came on /dmf/orders;
  {"set": {NAME: VALUE}, "node": "/order_tracker"}   set parameters through the node's
      set_parameters service, one by one; prints "set NAME VALUE successful reason".
"""
import json
import math
import sys
import time

from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from dmf_cpva_ros.nodes.exit_watchdog import arm

FS, N = 2000.0, 100
DEADLINE = 120.0
plan = json.loads(sys.argv[1])
rclpy.init()
node = rclpy.create_node('ros7_feeder')
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
pub = node.create_publisher(Float64MultiArray, '/dmf/speeds', qos)
seen = []


def on_orders(msg):
    seen.append((msg.data[0], msg.data[1]))


node.create_subscription(Float64MultiArray, '/dmf/orders', on_orders, qos)


def wait(cond, what):
    end = time.monotonic() + DEADLINE
    while not cond():
        if time.monotonic() > end:
            print(f'feeder: no {what} within {DEADLINE:g} s', flush=True)
            sys.exit(1)
        rclpy.spin_once(node, timeout_sec=0.05)


for step in plan:
    if 'matched' in step:
        wait(lambda: pub.get_subscription_count() >= 1, 'subscriber on /dmf/speeds')
        wait(lambda: node.count_publishers('/dmf/orders') >= 1, 'publisher of /dmf/orders')
        print('feeder: matched', flush=True)
    elif 'run' in step:
        w0 = step['run'] * 2.0 * math.pi / 60.0
        amp, t0 = step.get('order2', 1.0), step['t0']
        n_total = int(round(step['seconds'] * FS))
        for k0 in range(0, n_total, N):
            t = [t0 + (k0 + j) / FS for j in range(min(N, n_total - k0))]
            w = [w0 + amp * math.sin(2.0 * w0 * x) for x in t]
            msg = Float64MultiArray()
            msg.layout.dim = [MultiArrayDimension(label='row', size=5, stride=5 * len(t)),
                              MultiArrayDimension(label='sample', size=len(t), stride=len(t))]
            msg.data = t + w + w + [0.0] * (2 * len(t))
            pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.0)
        assert pub.wait_for_all_acked(Duration(seconds=30.0)), 'not acknowledged'
        print(f'feeder: ran {step["run"]:g} rpm from t = {t0:g} s for {step["seconds"]:g} s',
              flush=True)
    elif 'orders_until' in step:
        s_t, s_rpm = step['orders_until'], step.get('rpm_above', -1.0)
        wait(lambda s_t=s_t, s_rpm=s_rpm: any(t >= s_t and rpm > s_rpm for t, rpm in seen),
             f'estimate at t >= {s_t} s above {s_rpm:g} rpm')
        print(f'feeder: estimates reached t = {s_t:g} s', flush=True)
    elif 'set' in step:
        cli = node.create_client(SetParameters, f'{step.get("node", "/order_tracker")}'
                                                '/set_parameters')
        assert cli.wait_for_service(timeout_sec=DEADLINE), 'no parameter service'
        for name, value in step['set'].items():
            req = SetParameters.Request(
                parameters=[Parameter(name, value=value).to_parameter_msg()])
            fut = cli.call_async(req)
            rclpy.spin_until_future_complete(node, fut, timeout_sec=DEADLINE)
            res = fut.result().results[0]
            print(f'set {name} {value!r} {res.successful} {res.reason}', flush=True)
arm(0)              # a teardown hung in rcl / Fast DDS ends at a deadline
node.destroy_node()
rclpy.shutdown()
print('feeder: done', flush=True)

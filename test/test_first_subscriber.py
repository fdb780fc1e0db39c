"""A subscriber that comes after the first data still gets them (README, the topic contract):
a recorder started with the pipeline can discover the tracker's /dmf/orders or the
simulator's /dmf/true_accel a discovery round after /dmf/speeds (the endpoints' discovery
data come in no fixed order), and at rate 0 seconds of data go out in that time.  Both
topics keep what was made before their first subscriber and send it to that one."""
import re
import signal
import subprocess
import sys

from conftest import config_path
import procs

LATE = r"""
import sys, time
import rclpy
from std_msgs.msg import Float64MultiArray
from dmf_cpva_ros.nodes.common import STREAM_QOS
from dmf_cpva_ros.nodes.exit_watchdog import arm
rclpy.init()
node = rclpy.create_node('late_subscriber')
got = {'/dmf/orders': [], '/dmf/true_accel': []}
for topic in got:
    node.create_subscription(Float64MultiArray, topic,
                             lambda m, t=topic: got[t].append(m.data[0]), STREAM_QOS)
print('late subscriber up', flush=True)
end = time.monotonic() + float(sys.argv[1])
count, quiet = 0, None
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
    n = sum(len(v) for v in got.values())
    if n != count:
        count, quiet = n, time.monotonic()
    if got['/dmf/orders'] and got['/dmf/true_accel'] and time.monotonic() - quiet > 3.0:
        break
for topic, times in got.items():
    print(f'{topic} {len(times)} first {times[0] if times else float("nan"):.4f} '
          f'ordered {all(b > a for a, b in zip(times, times[1:]))}', flush=True)
arm(0)
sys.exit(0)
"""


def test_first_subscriber_after_the_data_gets_them_all(ros_env):
    tracker = procs.Node('order_tracker', ['--ros-args', '-p', 'report:=none'], ros_env,
                         preexec_fn=procs.ctrl_c_default)
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=2000.0', '-p', 'duration:=2.0',
        '-p', 'rate:=0.0', '-p', 'wait_for:=1', '-p', 'exit_at_end:=false',
        '-p', f'config:={config_path("driving_bifilar.yaml")}'], ros_env,
        preexec_fn=procs.ctrl_c_default)
    late = None
    try:
        sim.wait_line('profile finished', timeout=300)
        batches = int(re.search(r'samples in (\d+) batches', sim.text).group(1))
        # every estimate of the run made (the tracker has the last batch), no subscriber
        # on either topic yet
        tracker.wait_line('first sample at t = ', timeout=120)
        late = subprocess.Popen([sys.executable, '-c', LATE, '120'], env=ros_env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        out = late.communicate(timeout=180)[0]
        assert late.returncode == 0, out
    finally:
        sim.signal(signal.SIGINT)
        sim.finish()
        tracker.signal(signal.SIGINT)
        code, text = tracker.finish()
        if late is not None and late.poll() is None:
            late.kill()
    made = int(re.search(r'(\d+) estimates', text).group(1))
    got = {m.group(1): (int(m.group(2)), float(m.group(3)), m.group(4) == 'True')
           for m in re.finditer(r'^(/dmf/\S+) (\d+) first (\S+) ordered (\w+)', out, re.M)}
    n, first, ordered = got['/dmf/orders']
    assert made > 50 and n == made, (made, got, out)
    assert first < 0.1 and ordered, got                # from the run's first estimate on
    n, first, ordered = got['/dmf/true_accel']
    assert n == batches and first < 0.05 and ordered, (batches, got)   # the first batch on

"""A subscriber that comes after the first data still gets them (README, the topic contract):
a recorder started with the pipeline can discover the tracker's /dmf/orders or the
simulator's /dmf/true_accel a discovery round after /dmf/speeds (the endpoints' discovery
data come in no fixed order), and at rate 0 seconds of data go out in that time.  Both
topics keep what was made before their first subscriber and send it to that one."""
import re
import signal
import subprocess
import sys

from dmf_cpva_ros import topics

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
labels = set()
def take(m, t):
    got[t].append(m.data[0])
    if t == '/dmf/orders':
        labels.add('|'.join(d.label for d in m.layout.dim))
for topic in got:
    node.create_subscription(Float64MultiArray, topic, lambda m, t=topic: take(m, t),
                             STREAM_QOS)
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
print('labels', ' '.join(sorted(labels)), flush=True)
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
    # every estimate says which orders its values are of (layout.dim[0].label), backlog too
    labels = re.search(r'^labels (.*)$', out, re.M).group(1).split()
    assert labels == [topics.order_label((2.0,))] and topics.orders_of_label(labels[0]) == (
        2.0,), labels
    n, first, ordered = got['/dmf/true_accel']
    assert n == batches and first < 0.05 and ordered, (batches, got)   # the first batch on


def test_player_says_when_it_replayed_to_nobody(ros_env, tmp_path):
    """`bag_player` without `wait_for` can publish before a subscriber is discovered: what
    went out while none was matched is counted and said, instead of a bare "N messages
    replayed" (session 19's audit: 0 of 360 batches reached a subscriber in one of two
    plays at rate 0)."""
    import os
    import shutil
    bag = str(tmp_path / 'idle_dmf')
    shutil.copytree(os.path.join(os.path.dirname(__file__), '..', 'bags', 'idle_dmf'), bag)
    ply = procs.Node('bag_player', ['--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=0.0',
                                    '-p', 'topics:=[/dmf/speeds]'], ros_env,
                     preexec_fn=procs.ctrl_c_default)
    code, text = ply.finish(300)
    assert code == 0, text
    sent = int(re.search(r'bag_player: (\d+) messages replayed', text).group(1))
    warn = re.search(r'bag_player: warning: (\d+) of (\d+) on /dmf/speeds went out while no '
                     r'subscriber was matched', text)
    assert warn and int(warn.group(1)) == int(warn.group(2)) == sent > 0, text

"""The simulator and the time source (session 20's start/stop audit): with another /clock
publisher in the domain it published a second, competing /clock without a word (a recorder on
sim time logged 9 of 100 batches at the other clock's time); `clock:=false` leaves the time to
the other node.  And its end-of-run wait for acknowledgements, deaf to Ctrl-C for 5 s per
topic, dropped its warning about a stalled subscriber when a signal came meanwhile."""
import re
import signal
import subprocess
import sys

from conftest import config_path
import procs

PEER = r"""
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray
from dmf_cpva_ros.nodes.exit_watchdog import arm
rclpy.init()
node = rclpy.create_node('ext_clock')
own = sys.argv[1] == 'own'
best = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
pub = node.create_publisher(Clock, '/clock', best) if own else None
n = {'clock': 0, 'speeds': 0}
def on_clock(m):
    n['clock'] += 1
node.create_subscription(Clock, '/clock', on_clock, best)
def on_speeds(m):
    n['speeds'] += 1
node.create_subscription(Float64MultiArray, '/dmf/speeds', on_speeds,
                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
print('peer up', flush=True)
end, last = time.monotonic() + float(sys.argv[2]), None
while time.monotonic() < end:
    if pub is not None:
        c = Clock()
        c.clock.sec = 1000
        pub.publish(c)
    rclpy.spin_once(node, timeout_sec=0.05)
    if n['speeds'] and last is None:
        print('first speeds', flush=True)
        last = time.monotonic()
    if last is not None and n['speeds'] >= int(sys.argv[3]):
        break
print(f"clock {n['clock']} speeds {n['speeds']}", flush=True)
arm(0)
sys.exit(0)
"""


def sim(env, *params):
    return procs.Node('powertrain_sim', [
        '--ros-args', '-p', f'config:={config_path("idle_dmf.yaml")}', '-p', 'profile:=steady',
        '-p', 'rpm:=800.0', '-p', 'duration:=1.0', '-p', 'rate:=1.0', '-p', 'wait_for:=1',
        *params], env, preexec_fn=procs.ctrl_c_default)


def peer(env, own, want=20):
    return subprocess.Popen([sys.executable, '-c', PEER, own, '120', str(want)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def run_with_peer(env, own, *params):
    """A simulator run beside a peer (own: the peer publishes a /clock of its own); returns
    (the simulator's status, its output, the peer's output)."""
    other = peer(env, own)
    s = sim(env, *params)
    try:
        code, text = s.finish(timeout=300)
    finally:
        s.signal(signal.SIGINT)
        out = other.communicate(timeout=180)[0]
    return code, text, out


def test_another_clock_is_named_and_clock_false_leaves_the_time_to_it(ros_env):
    code, text, out = run_with_peer(ros_env, 'own')
    assert code == 0, text
    assert 'speeds 20' in out, out
    # named once discovery has told the publisher's node (under load it may not have yet)
    assert ('/clock is also published by /ext_clock: two time sources' in text or
            '/clock is also published by a node (its name not discovered yet): two time '
            'sources' in text), text
    assert 'clock:=false on this simulator' in text
    # clock:=false: no /clock from the simulator (the peer publishes none now), data still
    code, text, out = run_with_peer(ros_env, 'none', '-p', 'clock:=false')
    assert code == 0, text
    assert 'clock 0 speeds 20' in out, out
    assert 'also published by' not in text


def test_ctrl_c_during_the_end_wait_ends_it_and_says_what_was_not_acknowledged(ros_env):
    stalled = peer(ros_env, 'none', want=10 ** 6)
    s = sim(ros_env, '-p', 'duration:=2.0')
    try:
        assert stalled.stdout.readline().strip() == 'peer up'
        assert stalled.stdout.readline().strip() == 'first speeds'
        stalled.send_signal(signal.SIGSTOP)          # acknowledges nothing from now on
        s.wait_line('profile finished', timeout=300)
        s.signal(signal.SIGINT)                      # while it waits for the acknowledgements
        code, text = s.finish(timeout=120)
    finally:
        s.signal(signal.SIGKILL)
        stalled.send_signal(signal.SIGCONT)
        stalled.kill()
        stalled.wait()
    assert code == 0, text
    assert 'Traceback' not in text
    assert re.search(r'/dmf/speeds: (1 subscriber\(s\) matched, )?not all acknowledged the '
                     r'last batches', text), text

"""Process-test helpers: start nodes with their output collected as it comes, and wait on
conditions (a line in the output, N messages on a topic) with deadlines, never on sleeps."""
import subprocess
import sys
import threading
import time

from dmf_cpva_ros import pipeline

STARTED = []      # every Node started, for conftest's clean-up of a failed test's leftovers


def stop_leftovers(since):
    """End the Node processes started after ``STARTED[since]`` that still run (a test that
    failed half-way left its other nodes running, in a domain the next test may lease):
    SIGINT, then SIGKILL after 10 s."""
    import signal
    left = [n for n in STARTED[since:] if n.popen.poll() is None]
    for n in left:
        n.popen.send_signal(signal.SIGINT)
    for n in left:
        try:
            n.popen.wait(10)
        except subprocess.TimeoutExpired:
            n.popen.kill()
            n.popen.wait()
    del STARTED[since:]


class Node:
    """A node process whose stdout + stderr lines are collected by a thread."""

    def __init__(self, name, args, env, preexec_fn=None):
        self.name = name
        self.popen = subprocess.Popen(pipeline.executable(name) + list(args), env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, text=True,
                                      preexec_fn=preexec_fn)
        STARTED.append(self)
        self.lines = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.popen.stdout:
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def text(self):
        with self._cond:
            return ''.join(self.lines)

    def wait_line(self, needle, timeout=120.0):
        """Block until a line containing ``needle`` was printed; fail on the deadline or if
        the process ended without printing it."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                if any(needle in ln for ln in self.lines):
                    return
                if not self._reader.is_alive():
                    raise AssertionError(f'{self.name} ended without printing {needle!r}:\n'
                                         + ''.join(self.lines)[-3000:])
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f'{self.name}: no {needle!r} within {timeout:.0f} s:\n'
                                         + ''.join(self.lines)[-3000:])
                self._cond.wait(min(left, 0.5))

    def signal(self, sig):
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def finish(self, timeout=120.0):
        """Wait for the exit; returns (exit status, whole output).  The default deadline is
        for a loaded machine: a node's teardown (a bag's metadata, a tracker's report, rcl's
        clean-up up to the exit watchdog's 10 s) took tens of seconds there."""
        try:
            code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f'{self.name} did not exit within {timeout:.0f} s:\n'
                                 + self.text[-3000:]) from None
        self._reader.join(10)
        return code, self.text


COUNTER = r"""
import sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import Float64MultiArray
from dmf_cpva_ros.nodes.common import STREAM_QOS
from dmf_cpva_ros.nodes.exit_watchdog import arm
topic, want, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
rclpy.init()
node = rclpy.create_node('message_counter')
got = [0]
def on_msg(msg):
    got[0] += 1
node.create_subscription(Float64MultiArray, topic, on_msg, STREAM_QOS)
print('counter subscribed', flush=True)
end = time.monotonic() + timeout
try:
    while got[0] < want and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
except ExternalShutdownException:
    pass
print(f'counted {got[0]}', flush=True)
code = 0 if got[0] >= want else 1
arm(code)        # a teardown hung in rcl / Fast DDS ends at a deadline
sys.exit(code)
"""


def count_messages(topic, want, env, timeout=120.0):
    """Start a subscriber process that exits once ``want`` messages came on ``topic``."""
    return subprocess.Popen([sys.executable, '-c', COUNTER, topic, str(want), str(timeout)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def ctrl_c_default():
    """``preexec_fn`` for a child that a test interrupts with SIGINT as Ctrl-C would: Python
    honours an inherited SIG_IGN (a suite started in the background by a shell without job
    control has SIGINT ignored), so the child gets the default disposition back and with it
    Python's KeyboardInterrupt.  SIGHUP likewise (a suite started under nohup has it
    ignored, and the package keeps an ignored SIGHUP ignored, as nohup asks)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)



def wait_ready(proc, what, stderr_path=None, timeout=300.0, word='READY', prefix=False):
    """Wait for ``word`` on its own line of ``proc``'s stdout (a text pipe; with ``prefix``, a
    line that starts with it), within ``timeout``, and return that line; the lines before it
    are skipped (Fast DDS writes its log to stdout, e.g. a shared-memory port it could not
    lock while another suite runs, before the word).  The reading thread stops at the word:
    the pipe is the caller's again (``communicate``).  On a timeout or an exit before it,
    the process is killed and the test fails with what it printed."""
    import pytest
    seen, found, hit = [], threading.Event(), []

    def read():
        for line in proc.stdout:
            if (line.startswith(word) if prefix else line.strip() == word):
                hit.append(line)
                found.set()
                return
            seen.append(line)
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    end = time.monotonic() + timeout
    while not found.is_set() and reader.is_alive() and time.monotonic() < end:
        found.wait(0.05)
    if found.is_set():
        return hit[0]
    timed_out = reader.is_alive()
    proc.kill()
    proc.wait()
    reader.join(10)
    err = ''
    if stderr_path:
        with open(stderr_path) as fh:
            err = fh.read()[-2000:]
    why = f'gave no {word} in {timeout:.0f} s' if timed_out else f'ended before {word}'
    pytest.fail(f'{what} {why}; its stdout: {"".join(seen)[-1000:]!r}; stderr: {err}')

"""The deadline on a node's teardown (nodes/exit_watchdog.py): a teardown stuck in compiled
code that holds the GIL (as rclpy's destroy_node was seen to be, once in ~1500 starts) ends at
the deadline with the status the node was going to exit with, its outputs already complete.

The stall used here is a regular expression with catastrophic backtracking: CPython's
matcher runs it in one C call without releasing the GIL, for far longer than any test (2^40
steps), so a Python timer thread could not end it; only the native timer can."""
import subprocess
import sys
import textwrap

STALL = "re.match(r'(a*)*b', 'a' * 40)"


def run(script, env=None, timeout=120):
    return subprocess.run([sys.executable, '-c', textwrap.dedent(script)], env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_native_deadline_ends_a_gil_holding_stall_with_the_given_status():
    out = run(f"""
        import re
        from dmf_cpva_ros.nodes import exit_watchdog
        print(exit_watchdog.arm(3, 0.5), flush=True)
        {STALL}
        print('the stall ended by itself')
        """)
    assert out.stdout.split() == ['native'], out.stdout + out.stderr
    assert out.returncode == 3, out.stderr


def test_armed_deadline_leaves_a_quick_exit_alone():
    """A process that ends before the deadline ends with its own status; what it printed
    before arming is flushed, not lost to the cut."""
    out = run("""
        import sys
        from dmf_cpva_ros.nodes import exit_watchdog
        sys.stdout.write('buffered before arming')
        exit_watchdog.arm(5, 30.0)
        sys.exit(0)
        """)
    assert out.returncode == 0 and out.stdout == 'buffered before arming', out


NODE = """
    import re, sys
    from dmf_cpva_ros.errors import DmfCpvaError
    from dmf_cpva_ros.nodes import common, exit_watchdog
    exit_watchdog.TEARDOWN_LIMIT = 1.0

    class Stuck(common.ParamNode):
        label = 'stuck'

        def __init__(self):
            super().__init__('stuck_node')
            self.declare_all()

        def spin(self):
            if FAIL:
                raise DmfCpvaError('a refused input')

        def close(self):
            print('outputs complete')

        def destroy_node(self):
            {stall}

    sys.exit(common.run_node(Stuck, []))
    """


def test_run_node_teardown_stuck_in_destroy_node_exits_with_the_nodes_status(ros_env):
    """run_node arms the deadline after close(): a destroy_node that never returns (and
    holds the GIL) ends with status 0 after a clean run, 2 after a refused input, and the
    node's last lines printed."""
    for fail, status in ((False, 0), (True, 2)):
        out = run(f'FAIL = {fail}\n' + textwrap.dedent(NODE).format(stall=STALL), env=ros_env)
        assert out.returncode == status, out.stdout + out.stderr
        assert 'outputs complete' in out.stdout, out.stdout
        assert ('stuck: error: a refused input' in out.stderr) == fail, out.stderr
        assert 'Traceback' not in out.stderr, out.stderr

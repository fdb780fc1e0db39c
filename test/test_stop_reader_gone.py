"""A node whose output has nobody to read it any more ends as cleanly as any other: the
terminal window closed (SIGHUP, and every write to the tty gives EIO) or the reader of its
pipe ended (`order_tracker | head`, then Ctrl-C: EPIPE).  Before, the first closing line
raised in the middle of close(): status 1, "internal error while closing: OSError", and the
tracker's report_csv, written after its summary line, was never written."""
import os
import pty
import select
import signal
import subprocess
import time

import pytest

from dmf_cpva_ros import pipeline

import procs  # noqa: E402 - the suite's process helpers (test/procs.py)


def _read_until(fd, needle, timeout=120.0):
    """What ``fd`` gave until ``needle`` came; fails on the deadline or at its end."""
    buf = b''
    end = time.monotonic() + timeout
    while needle not in buf:
        left = end - time.monotonic()
        assert left > 0, f'no {needle!r} within {timeout:.0f} s: {buf[-2000:]!r}'
        if select.select([fd], [], [], min(left, 0.5))[0]:
            try:
                chunk = os.read(fd, 4096)
            except OSError:             # the pty's other side closed
                chunk = b''
            assert chunk, f'ended without {needle!r}: {buf[-2000:]!r}'
            buf += chunk
    return buf


def _wait(proc, timeout=60.0):
    """The exit status; a process still running at the deadline is killed (not left behind
    to the rest of the suite) and reported as None."""
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


def _start_on_pty(argv, env, cwd):
    master, slave = pty.openpty()
    proc = subprocess.Popen(argv, env=env, cwd=cwd, stdin=slave, stdout=slave, stderr=slave,
                            start_new_session=True,
                            # a terminal's session: SIGHUP at its default, not the ignored
                            # one a suite run under nohup hands down (which the nodes keep,
                            # as nohup asks: the first CI run under nohup waited 60 s here)
                            preexec_fn=procs.ctrl_c_default)
    os.close(slave)
    return proc, master


@pytest.mark.parametrize('node', ['order_tracker', 'bag_recorder'])
def test_a_closed_terminal_ends_the_node_with_status_0_and_its_outputs(node, ros_env,
                                                                        tmp_path):
    if node == 'order_tracker':
        args, ready = ['-p', 'report_csv:=orders.csv'], b'tracking orders'
    else:
        args, ready = ['-p', 'output:=bag'], b'into'
    proc, master = _start_on_pty(pipeline.executable(node) + ['--ros-args'] + args,
                                 ros_env, tmp_path)
    try:
        _read_until(master, ready)
    finally:
        os.close(master)                    # the terminal window closed ...
    proc.send_signal(signal.SIGHUP)         # ... and the kernel's hang-up
    assert _wait(proc) == 0
    if node == 'order_tracker':
        assert (tmp_path / 'orders.csv').read_text().startswith('t_s,rpm,flags')
    else:
        from pathlib import Path

        from rosbags.highlevel import AnyReader
        assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
        with AnyReader([Path(tmp_path / 'bag')]) as reader:
            assert sum(1 for _ in reader.messages()) == 0


def test_a_tracker_piped_into_head_writes_its_report_csv_on_ctrl_c(ros_env, tmp_path):
    proc = subprocess.Popen(pipeline.executable('order_tracker')
                            + ['--ros-args', '-p', 'report_csv:=orders.csv'], env=ros_env,
                            cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, preexec_fn=procs.ctrl_c_default)
    err = _read_until(proc.stderr.fileno(), b'tracking orders')
    proc.stdout.close()                     # `| head` had what it wanted
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 0
    err += proc.stderr.read()
    proc.stderr.close()
    assert b'error' not in err, err.decode()
    assert (tmp_path / 'orders.csv').read_text().startswith('t_s,rpm,flags')


@pytest.mark.parametrize('cmd, ready, status', [
    (['study', '-o', 'study', '--workers', '1', '--no-plots'], b'[ 1/', 129),
    (['view', 'BAG', '--port', '0'], b'Ctrl-C to stop', 0),      # a stop is its normal end
])
def test_a_closed_terminal_ends_dmf_cpva_with_its_status(cmd, ready, status, ros_env,
                                                         tmp_path):
    """The closing line ("dmf-cpva: interrupted (SIGHUP); ...", view's "stopped") to a
    terminal that is gone raised EIO out of main(): status 1 instead of 129 / 0."""
    bag = os.path.join(os.path.dirname(__file__), '..', 'bags', 'runup_dmf')
    argv = pipeline.executable('dmf-cpva') + [bag if a == 'BAG' else a for a in cmd]
    proc, master = _start_on_pty(argv, ros_env, tmp_path)
    try:
        _read_until(master, ready)
    finally:
        os.close(master)
    proc.send_signal(signal.SIGHUP)
    assert _wait(proc) == status


def test_study_piped_into_head_ends_at_once(tmp_path):
    """`dmf-cpva study 2>&1 | head -2`: its progress lines then had no reader (EPIPE) while
    the pool ran; in about 1 run in 5 the stopped pool's manager thread held the exit for
    ever (status 124 under `timeout`).  Now it ends with status 0 within seconds, each time."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1')
    for attempt in range(10):
        out = tmp_path / f'study{attempt}'
        proc = subprocess.Popen(pipeline.executable('dmf-cpva')
                                + ['study', '-o', str(out), '--workers', '2'],
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT)
        _read_until(proc.stdout.fileno(), b'[ 2/')
        proc.stdout.close()                 # `head -2` had its lines
        try:
            code = proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError(f'attempt {attempt}: still running 30 s after its reader '
                                 f'ended') from None
        assert code == 0, (attempt, code)

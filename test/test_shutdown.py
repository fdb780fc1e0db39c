"""Clean shutdown of every node on SIGINT and SIGTERM at different moments: before the first
message, while publishing / receiving / writing.  Always exit status 0, no traceback, and the
outputs complete: the tracker's summary printed once, the recorder's bag readable with its
metadata.yaml, the player's summary.  One simulator streams for the whole module; the moments
are conditions (a log line, messages counted), not delays.  At the end: a signal while a
program starts (dmf-cpva: 130 / 143 and one line; a node: 0), sent at delays after a
condition (the package's import reported on stderr)."""
import os
import shutil
import signal

import numpy as np
import pytest

from dmf_cpva_ros.bag.reader import BagReader

from conftest import ROOT, config_path
import procs

SIGNALS = [signal.SIGINT, signal.SIGTERM]


def clean(code, out, name):
    assert code == 0, f'{name}: exit {code}\n{out[-3000:]}'
    assert 'Traceback' not in out and 'Error' not in out.replace('error_', ''), out[-3000:]


# SIGHUP (the terminal or ssh session closed) as SIGTERM: by default it killed the process
# (a recorder's bag without metadata.yaml)
WITH_HUP = SIGNALS + [signal.SIGHUP]


@pytest.mark.parametrize('sig', WITH_HUP, ids=['SIGINT', 'SIGTERM', 'SIGHUP'])
@pytest.mark.parametrize('moment', ['waiting', 'publishing'])
def test_simulator_stops_cleanly(ros_env, sig, moment):
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'rate:=1.0',
        '-p', f'wait_for:={1 if moment == "waiting" else 0}',
        '-p', f'config:={config_path("driving_dmf.yaml")}'], ros_env,
        preexec_fn=procs.ctrl_c_default)
    if moment == 'waiting':
        sim.wait_line('waiting for 1 subscriber')
    else:
        counter = procs.count_messages('/dmf/speeds', 10, ros_env)
        assert counter.wait(300) == 0
    sim.signal(sig)
    clean(*sim.finish(), 'powertrain_sim')


@pytest.fixture(scope='module')
def stream(tmp_path_factory):
    """A simulator streaming at real time for every receiving node of this module."""
    from dmf_cpva_ros import domains
    held = domains.lease()
    env = dict(os.environ, ROS_DOMAIN_ID=str(held.domain), ROS_AUTOMATIC_DISCOVERY_RANGE=
               'LOCALHOST', ROS_LOG_DIR=str(tmp_path_factory.mktemp('ros_log')),
               PYTHONUNBUFFERED='1')
    sim = procs.Node('powertrain_sim', [
        '--ros-args', '-p', 'profile:=steady', '-p', 'rpm:=1500.0', '-p', 'rate:=1.0',
        '-p', f'config:={config_path("driving_dmf.yaml")}'], env)
    sim.wait_line('x real time', timeout=300)
    yield env
    sim.signal(signal.SIGINT)
    clean(*sim.finish(), 'powertrain_sim')
    held.release()


@pytest.mark.parametrize('sig', SIGNALS, ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('moment', ['started', 'receiving'])
def test_tracker_stops_cleanly_and_reports_once(stream, sig, moment):
    trk = procs.Node('order_tracker', ['--ros-args'], stream)
    trk.wait_line('tracking orders' if moment == 'started' else 'first sample at t = ')
    sig_name = signal.Signals(sig).name
    trk.signal(sig)
    code, out = trk.finish()
    clean(code, out, f'order_tracker ({sig_name})')
    assert out.count('order_tracker: ') == 1, out


@pytest.mark.parametrize('sig', WITH_HUP, ids=['SIGINT', 'SIGTERM', 'SIGHUP'])
@pytest.mark.parametrize('moment', ['started', 'writing'])
def test_recorder_stops_cleanly_with_a_readable_bag(stream, tmp_path, sig, moment):
    bag = str(tmp_path / 'bag')
    rec = procs.Node('bag_recorder', ['--ros-args', '-p', f'output:={bag}',
                                      '-p', 'chunk_size:=32768'], stream,
                     preexec_fn=procs.ctrl_c_default)
    rec.wait_line('recording /dmf/speeds' if moment == 'writing' else 'recording ')
    if moment == 'writing':
        counter = procs.count_messages('/dmf/speeds', 20, stream)
        assert counter.wait(300) == 0
    rec.signal(sig)
    code, out = rec.finish()
    clean(code, out, 'bag_recorder')
    assert 'bag_recorder: wrote' in out
    assert os.path.isfile(os.path.join(bag, 'metadata.yaml'))
    list(BagReader(bag).messages())              # readable to the end


@pytest.mark.parametrize('sig', SIGNALS, ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('moment', ['waiting', 'publishing'])
def test_player_stops_cleanly(ros_env, tmp_path, sig, moment):
    bag = str(tmp_path / 'runup_dmf')
    shutil.copytree(os.path.join(ROOT, 'bags', 'runup_dmf'), bag)
    ply = procs.Node('bag_player', ['--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=0.05',
                                    '-p', f'wait_for:={1 if moment == "waiting" else 0}'],
                     ros_env)
    if moment == 'publishing':
        counter = procs.count_messages('/dmf/speeds', 3, ros_env)
        assert counter.wait(300) == 0
    else:
        ply.wait_line('waiting for 1 subscriber')
    ply.signal(sig)
    clean(*ply.finish(), 'bag_player')


def test_events_executor_callbacks_raise_from_spin_once_and_not_after_shutdown(ros_env):
    """The compiled executor only logs what a callback raises (FATAL, with a stack) and goes
    on; ParamNode.guarded hands it to spin_once instead, once, and drops the one a publish on
    a context shut down by a signal raises (a SIGTERM while receiving printed that stack)."""
    import subprocess
    import sys
    probe = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'guard_probe.py')
    out = subprocess.run([sys.executable, probe], env=ros_env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split('\n')[:3] == ['raised: from the callback', 'raised once',
                                          'shutdown'], out.stdout + out.stderr


# -- a signal while a program starts ------------------------------------------------------------
START_DELAYS_MS = (0, 1, 3, 10, 30, 100)


def _sigint_ignored():
    """``preexec_fn`` of a background job of a shell without job control (`node &` in a
    script): SIGINT ignored on entry."""
    procs.ctrl_c_default()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _started(cmd, env, sig, delay, deadline=120.0, preexec=None):
    """Start ``cmd`` with Python's import-time report on stderr, wait until the package
    dmf_cpva_ros is imported (its line appears: the earliest point its code can act; before it
    is the interpreter's own start-up and site), then ``delay`` s more, and signal it.
    -> (exit status, stderr without the import-time lines)."""
    import re
    import selectors
    import subprocess
    import time
    env = dict(env, PYTHONPROFILEIMPORTTIME='1', PYTHONUNBUFFERED='1')
    # SIGINT as Ctrl-C gives it: not ignored, as a suite run in the background would pass on
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                            preexec_fn=preexec or procs.ctrl_c_default)
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    end = time.monotonic() + deadline
    buf, seen = b'', False
    try:
        while not seen:
            assert time.monotonic() < end and proc.poll() is None, (cmd, buf[-2000:])
            if sel.select(timeout=0.5):
                chunk = os.read(proc.stderr.fileno(), 65536)
                buf += chunk
                seen = re.search(rb'\|\s*dmf_cpva_ros\s*$', buf, re.M) is not None
        t0 = time.monotonic()
        while time.monotonic() - t0 < delay:      # a delay before sending, not a wait
            pass
        proc.send_signal(sig)
        while True:
            assert time.monotonic() < end, (cmd, 'still running after the signal')
            if sel.select(timeout=0.5):
                chunk = os.read(proc.stderr.fileno(), 65536)
                if not chunk:
                    break
                buf += chunk
        code = proc.wait(timeout=max(1.0, end - time.monotonic()))
    finally:
        sel.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    text = buf.decode('utf-8', 'replace')
    return code, [ln for ln in text.splitlines() if ln.strip() and
                  not ln.startswith('import time:')]


@pytest.mark.parametrize('how', ['console script', 'python -m'])
@pytest.mark.parametrize('sig', SIGNALS, ids=['SIGINT', 'SIGTERM'])
def test_a_signal_while_dmf_cpva_starts_ends_it_with_one_line(ros_env, tmp_path, how, sig):
    """SIGINT / SIGTERM in the first ~50-300 ms of dmf-cpva (its imports, before main()
    installed its handlers) ended in a KeyboardInterrupt traceback, or killed it without a
    word (SIGTERM, status -15).  Now handlers are installed by the package's first lines:
    130 / 143 and the one interrupted line, at every delay after the package is imported."""
    import sys

    from dmf_cpva_ros import pipeline
    cmd = (pipeline.executable('dmf-cpva') if how == 'console script' else
           [sys.executable, '-m', 'dmf_cpva_ros.cli'])
    assert how != 'console script' or cmd[0].endswith('dmf-cpva'), cmd
    cmd = cmd + ['simulate', config_path('driving_dmf.yaml'), '--duration', '3600',
                 '--out', str(tmp_path / 'never.npz')]
    name = 'SIGINT' if sig == signal.SIGINT else 'SIGTERM'
    for delay in START_DELAYS_MS:
        code, lines = _started(cmd, ros_env, sig, delay / 1000.0)
        where = f'{how} {name} {delay} ms: {lines[-12:]}'
        assert not any('Traceback' in ln or 'KeyboardInterrupt' in ln for ln in lines), where
        assert code == 128 + sig, where
        assert len(lines) == 1 and lines[0].startswith(f'dmf-cpva: interrupted ({name}); '), \
            where
    assert not os.path.exists(tmp_path / 'never.npz')


# the signal comes just as main() installs its handler for it (the C-level signal caught
# while the early handler was in: Python runs the handler in place when it gets to it), or
# just as main() puts the former handlers back, the command done
RACING_SIGNAL = r"""
import os, signal, sys
from dmf_cpva_ros import cli, outputs
real, which, phase = signal.signal, int(sys.argv[1]), sys.argv[2]
def racing(sig, handler):
    ours = handler is outputs._on_signal
    if sig == which and phase == 'restore' and not ours and \
            signal.getsignal(sig) is outputs._on_signal:
        os.kill(os.getpid(), sig)
    old = real(sig, handler)
    if sig == which and phase == 'install' and ours:
        os.kill(os.getpid(), sig)
    return old
signal.signal = racing
sys.argv = ['dmf-cpva'] + sys.argv[3:]
sys.exit(cli.main())
"""


@pytest.mark.parametrize('phase', ['install', 'restore'])
@pytest.mark.parametrize('sig', SIGNALS, ids=['SIGINT', 'SIGTERM'])
def test_a_signal_as_dmf_cpva_swaps_its_handlers_ends_it_cleanly(ros_env, tmp_path, sig,
                                                                  phase):
    """A signal delivered while ``main()`` installs its handlers (one CI run in ~20: SIGINT
    3 ms after the package's import) or puts the former ones back at its end (an audit: 1 in
    7 signals 5-10 ms after the last line) was raised out of main() as an Interrupted
    traceback, status 1.  Installing: 130 / 143 and the one interrupted line, nothing
    written; putting back: 130 / 143, quietly, the command's output complete."""
    import subprocess
    import sys
    out = tmp_path / 'run.npz'
    proc = subprocess.run([sys.executable, '-c', RACING_SIGNAL, str(int(sig)), phase,
                           'simulate', config_path('driving_dmf.yaml'), '--duration',
                           '3600' if phase == 'install' else '0.05', '--out', str(out)],
                          env=ros_env, capture_output=True, text=True, timeout=300)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 128 + sig and 'Traceback' not in text, text
    if phase == 'install':
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith(
            f'dmf-cpva: interrupted ({signal.Signals(sig).name}); '), proc.stderr
        assert not out.exists()
    else:
        assert 'simulated 0.050 s' in proc.stdout and proc.stderr.strip() == '', text
        with np.load(out) as data:
            assert len(data.files) > 1


# a SIGINT right after track's figure is drawn (to its temporary: the results are not
# renamed yet), or right after the first of its two outputs is renamed
TRACK_CUT = r"""
import os, signal, sys
import matplotlib.figure
from dmf_cpva_ros import cli
where = sys.argv[1]
if where == 'drawn':
    draw = matplotlib.figure.Figure.savefig
    def drawn(self, *a, **kw):
        draw(self, *a, **kw)
        os.kill(os.getpid(), signal.SIGINT)
    matplotlib.figure.Figure.savefig = drawn
else:
    rename = os.replace
    def renamed(src, dst, **kw):
        rename(src, dst, **kw)
        if str(dst).endswith(('o.csv', 'o.png')):
            os.kill(os.getpid(), signal.SIGINT)
    os.replace = renamed
sys.argv = ['dmf-cpva'] + sys.argv[2:]
sys.exit(cli.main())
"""


@pytest.mark.parametrize('reader', ['recording', 'speeds'])
def test_an_interrupted_track_keeps_its_results_and_figure_together(ros_env, tmp_path,
                                                                    reader):
    """``track`` wrote its results, then drew its figure straight onto its name: a Ctrl-C
    while it was drawn left a 0-byte PNG (destroying the last run's) beside the new results,
    and said "none written".  Now the pair appears together or not at all: interrupted
    before, the old pair stays as it was, nothing partial left; interrupted between the two
    renames, both are renamed and the line names both kept."""
    import subprocess
    import sys
    bag = os.path.join(ROOT, 'bags', 'runup_dmf')
    out = tmp_path / 'o.csv'
    png = tmp_path / 'o.png'
    topic = [] if reader == 'recording' else ['--topic', '/dmf/speeds']

    def track(order, where=None):
        args = ['track', bag, '--order', order, '--out', str(out)] + topic
        cmd = ([sys.executable, '-c', TRACK_CUT, where] if where else
               [sys.executable, '-m', 'dmf_cpva_ros.cli']) + args
        return subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=300)

    first = track('4')
    assert first.returncode == 0, first.stderr
    old = out.read_bytes(), png.read_bytes()
    cut = track('2', 'drawn')
    assert cut.returncode == 130 and 'Traceback' not in cut.stderr, cut.stderr
    assert 'none written' in cut.stderr, cut.stderr
    assert (out.read_bytes(), png.read_bytes()) == old
    assert sorted(os.listdir(tmp_path)) == ['o.csv', 'o.png']       # no temporary left
    late = track('2', 'renamed')
    assert late.returncode == 130 and 'Traceback' not in late.stderr, late.stderr
    assert f'kept: 2 in {tmp_path}: o.csv, o.png' in late.stderr, late.stderr
    assert out.read_bytes() != old[0] and png.read_bytes() != old[1]
    assert sorted(os.listdir(tmp_path)) == ['o.csv', 'o.png']


@pytest.mark.parametrize('how', ['console script', 'python -m'])
@pytest.mark.parametrize('sig', SIGNALS, ids=['SIGINT', 'SIGTERM'])
def test_a_signal_while_a_node_starts_ends_it_quietly(ros_env, how, sig):
    """The same for the nodes, whose status on a signal is 0 at any moment (README, ROS
    launch's "finished cleanly"): `python -m dmf_cpva_ros.nodes.order_tracker` imports rclpy
    and numpy before its main() installs handlers, where a signal gave a KeyboardInterrupt
    traceback (SIGINT) or status -15 (SIGTERM).  Now status 0 and no traceback at every
    delay after the package is imported, by console script and by python -m."""
    import sys

    from dmf_cpva_ros import pipeline
    cmd = (pipeline.executable('order_tracker') if how == 'console script' else
           [sys.executable, '-m', 'dmf_cpva_ros.nodes.order_tracker'])
    for delay in START_DELAYS_MS:
        code, lines = _started(cmd, ros_env, sig, delay / 1000.0)
        where = f'{how} {sig!r} {delay} ms: {lines[-12:]}'
        assert not any('Traceback' in ln or 'KeyboardInterrupt' in ln for ln in lines), where
        assert code == 0, where
        assert all(ln.startswith('[INFO]') for ln in lines), where


def test_a_node_started_with_sigint_ignored_takes_it_from_its_first_lines(ros_env):
    """`order_tracker &` in a script starts it with SIGINT ignored: the package kept it
    ignored until rclpy's init installed a handler, so a SIGINT in the first ~0.1-0.2 s was
    lost and the node ran on (7 of 7 tries, once for ten minutes), one later ended it.  Now
    a node ends quietly at every delay after the package is imported, as later."""
    from dmf_cpva_ros import pipeline
    cmd = pipeline.executable('order_tracker')
    for delay in START_DELAYS_MS:
        code, lines = _started(cmd, ros_env, signal.SIGINT, delay / 1000.0, deadline=60.0,
                               preexec=_sigint_ignored)
        where = f'{delay} ms: {lines[-12:]}'
        assert code == 0, where
        assert not any('Traceback' in ln for ln in lines), where


def test_dmf_cpva_started_with_sigint_ignored_takes_it_from_its_first_lines(ros_env, tmp_path):
    """`dmf-cpva view BAG &` in a script starts it with SIGINT ignored: main() takes it all the
    same (README: "So does every dmf-cpva command"), but the package's first lines kept it
    ignored for dmf-cpva, so a SIGINT in the first ~0.15 s (the imports) was lost and the
    command ran on (a view served its page until a SIGTERM).  Now 130 and the one interrupted
    line at every delay after the package is imported, as without SIG_IGN."""
    from dmf_cpva_ros import pipeline
    cmd = pipeline.executable('dmf-cpva') + [
        'simulate', config_path('driving_dmf.yaml'), '--duration', '3600',
        '--out', str(tmp_path / 'never.npz')]
    for delay in START_DELAYS_MS:
        code, lines = _started(cmd, ros_env, signal.SIGINT, delay / 1000.0, deadline=60.0,
                               preexec=_sigint_ignored)
        where = f'{delay} ms: {lines[-12:]}'
        assert code == 130, where
        assert len(lines) == 1 and lines[0].startswith('dmf-cpva: interrupted (SIGINT); '), \
            where
    assert not os.path.exists(tmp_path / 'never.npz')


def test_an_interrupt_that_the_code_it_cut_turned_into_another_error(monkeypatch, capsys):
    """SIGTERM during numpy's first import (the command's lazy imports): numpy's C module
    init turned the KeyboardInterrupt raised in it into "ImportError: ... PyCapsule_Import
    could not import module 'datetime'", which ended dmf-cpva in a traceback (seen once in
    48 starts of the test above).  An error raised while the command is stopping is the
    interrupt: 143 and the interrupted line."""
    from dmf_cpva_ros import cli, outputs

    def cut(args):
        try:
            outputs._on_signal(signal.SIGTERM, None)       # what the handler does
        except KeyboardInterrupt:
            raise ImportError('PyCapsule_Import could not import module "datetime"') from None

    monkeypatch.setattr(cli, '_cmd_modal', cut)
    assert cli.main(['modal', config_path('driving_dmf.yaml')]) == 143
    err = capsys.readouterr().err
    assert err.startswith('dmf-cpva: interrupted (SIGTERM); ') and len(err.splitlines()) == 1
    monkeypatch.setattr(cli, '_cmd_modal', lambda args: (_ for _ in ()).throw(ImportError('x')))
    with pytest.raises(ImportError):                      # not stopping: a real error
        cli.main(['modal', config_path('driving_dmf.yaml')])


LOST_INTERRUPT = r"""
import sys, time
from dmf_cpva_ros import cli, outputs
outputs.WATCHDOG_S = 2.0

def swallowing(args):                 # a library that catches what the interrupt became
    end = time.monotonic() + 120.0
    while True:
        try:                           # 'ready' inside the try: the interrupt the test sends
            print('ready', flush=True) # after it lands in here, never before the try
            while time.monotonic() < end:
                time.sleep(0.05)
            break
        except KeyboardInterrupt:
            continue
    print('ran on', flush=True)

cli._cmd_modal = swallowing
sys.argv = ['dmf-cpva', 'modal', sys.argv[1]]
sys.exit(cli.main())
"""


@pytest.mark.parametrize('sig', SIGNALS, ids=['SIGINT', 'SIGTERM'])
def test_an_interrupt_lost_inside_a_library_still_ends_the_command(sig):
    """A SIGINT landing in a library's import of a C module can be made an ImportError there
    and caught as a missing optional dependency: the command ran on (seen once: `simulate`
    signalled 99 ms after its start still ran 15 s later; a second Ctrl-C only said "still
    stopping").  Now the command itself ends WATCHDOG_S after the interrupt, 128 + signum and
    one line."""
    import subprocess
    import sys
    import time
    proc = subprocess.Popen([sys.executable, '-c', LOST_INTERRUPT,
                             config_path('driving_dmf.yaml')], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=procs.ctrl_c_default)
    try:
        procs.wait_ready(proc, 'the command', word='ready')    # a read with a deadline
        proc.send_signal(sig)
        end = time.monotonic() + 60.0
        while proc.poll() is None and time.monotonic() < end:
            time.sleep(0.05)                   # polling the process, with a deadline
        assert proc.poll() is not None, 'still running 60 s after the signal'
    finally:
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate()
    name = 'SIGINT' if sig == signal.SIGINT else 'SIGTERM'
    assert proc.returncode == 128 + sig, err
    assert 'ran on' not in out and 'Traceback' not in err
    assert err.strip() == (f'dmf-cpva: interrupted ({name}); still running 2 s after the signal '
                           f'(the interrupt was lost inside a library): ended now'), err


QUIET_EXECUTOR = r"""
import gc, sys
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from dmf_cpva_ros.nodes.common import QuietExecutor
seen = []
sys.unraisablehook = lambda u: seen.append(type(u.exc_value).__name__)
for cls in (SingleThreadedExecutor, QuietExecutor):
    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    rclpy.shutdown(context=ctx)              # as a signal during the node's start-up does
    try:
        cls(context=ctx)
        print(cls.__name__, 'built on a shut-down context')
    except Exception as e:                   # the guard condition on a dead context
        print(cls.__name__, 'refused:', type(e).__name__)
    gc.collect()
    print(cls.__name__, 'unraisable:', seen)
    seen.clear()
"""


def test_an_executor_cut_short_by_a_signal_leaves_no_traceback(ros_env):
    """A SIGINT while bag_player started (0.35 s in, 1 in 25 starts here) shut the context
    down during SingleThreadedExecutor's construction; the half-built executor's __del__
    then printed "Exception ignored ... AttributeError: _sigint_gc" although the node ended
    with status 0.  The nodes' QuietExecutor leaves nothing for __del__ to trip on: checked
    against rclpy's own executor, which shows the traceback, on a context shut down first."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, '-c', QUIET_EXECUTOR], env=ros_env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith('SingleThreadedExecutor refused'), lines
    assert lines[1] == "SingleThreadedExecutor unraisable: ['AttributeError']", lines
    assert lines[2].startswith('QuietExecutor refused'), lines
    assert lines[3] == 'QuietExecutor unraisable: []', lines


# the end of a script whose signal must reach the main thread: the command going on for 20 s,
# or ended by the signal as a KeyboardInterrupt
GOES_ON = r"""
    end = time.monotonic() + 20
    while time.monotonic() < end:         # the command going on
        sum(range(1000))
    print('ran on', flush=True)
except KeyboardInterrupt as stop:
    print('interrupted', getattr(stop, 'signum', None), flush=True)
"""


LOST_IN_A_CALLBACK = r"""
import os, signal, sys, time, weakref
from dmf_cpva_ros.outputs import handle_signals
handle_signals(watchdog=True)
class Thing:
    pass
def callback(ref):
    # the signal arrives while Python runs this weakref callback, where an exception
    # cannot propagate (as in importlib's module-lock clean-up during the imports)
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(100000):
        pass
thing = Thing()
ref = weakref.ref(thing, callback)
try:
    del thing
""" + GOES_ON


@pytest.mark.parametrize('delay', [None, 0.0], ids=['as-shipped', 'at-once'])
def test_an_interrupt_raised_inside_a_callback_is_delivered_again(delay):
    """A signal whose handler ran inside a weakref callback (an exception there cannot
    propagate: Python prints "Exception ignored in ..." with a traceback and drops it) was
    lost: seen in CI as a traceback 30 ms into dmf-cpva's start-up and the command running on
    until its 30 s watchdog.  Now it reaches the main thread right after the callback, as
    the command's Interrupted, with nothing printed."""
    import subprocess
    import sys
    import time
    t0 = time.monotonic()
    # at once: the delivery again lands while the unraisable hook still runs (its timer's
    # thread starting), as a loaded CI machine had it with the 1 ms delay ("Exception ignored
    # in sys.unraisablehook", the interrupt lost, 'ran on')
    script = LOST_IN_A_CALLBACK if delay is None else LOST_IN_A_CALLBACK.replace(
        'handle_signals(watchdog=True)',
        f'import dmf_cpva_ros.outputs as o; o.REDELIVER_S = {delay}; '
        'handle_signals(watchdog=True)')
    done = subprocess.run([sys.executable, '-c', script], capture_output=True,
                          text=True, timeout=120, preexec_fn=procs.ctrl_c_default)
    took = time.monotonic() - t0
    assert done.stdout.strip() == f'interrupted {int(signal.SIGINT)}', (done.stdout, done.stderr)
    assert 'Traceback' not in done.stderr and 'Exception ignored' not in done.stderr, done.stderr
    assert done.returncode == 0 and took < 15, (done.returncode, took)


SIGNAL_IN_ANOTHER_HOOK = r"""
import os, signal, sys, time, weakref
def their_hook(info):
    # another tool's unraisable hook (a logger's), printing an error raised in a __del__;
    # the Ctrl-C comes while it runs
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(100000):
        pass
    print('their hook:', type(info.exc_value).__name__, file=sys.stderr, flush=True)
sys.unraisablehook = their_hook
from dmf_cpva_ros.outputs import handle_signals
handle_signals(watchdog=True)
class Thing:
    def __del__(self):
        raise ValueError('closing a file failed')
try:
    thing = Thing()
    del thing
""" + GOES_ON


def test_a_signal_while_another_unraisable_hook_runs_is_not_lost():
    """A Ctrl-C that arrived while the hook dmf-cpva hands other unraisable errors to (the
    caller's or a library's) was running was raised inside it: "Exception ignored in
    sys.unraisablehook", and the command ran on (to its watchdog).  Now it is delivered to
    the main thread once that hook has returned, and that hook still did its work."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, '-c', SIGNAL_IN_ANOTHER_HOOK], capture_output=True,
                          text=True, timeout=120, preexec_fn=procs.ctrl_c_default)
    assert done.stdout.strip() == f'interrupted {int(signal.SIGINT)}', (done.stdout, done.stderr)
    assert 'their hook: ValueError' in done.stderr, done.stderr
    assert 'Exception ignored' not in done.stderr and 'Traceback' not in done.stderr, \
        done.stderr
    assert done.returncode == 0


def test_a_command_called_from_python_leaves_the_unraisable_hook_as_it_was(tmp_path):
    """cli.main(argv) installs its unraisable hook (the interrupts' re-delivery) for the
    command only: the caller's hook is back afterwards."""
    import sys

    from dmf_cpva_ros import cli
    before = sys.unraisablehook
    assert cli.main(['modal', config_path('driving_dmf.yaml')]) == 0
    assert sys.unraisablehook is before


@pytest.mark.parametrize('name, ready', [('order_tracker', 'tracker ready'),
                                         ('powertrain_sim', 'model ready')])
def test_a_signal_while_the_entities_are_made_is_a_clean_stop(ros_env, name, ready):
    """A signal the moment the node starts making its publishers and subscriptions (the
    line it logs just before): rcl's "publisher's context is invalid" from a QoS-overridable
    entity was reported as a bad qos_overrides value, exit 2 (the tracker 19 times in 20).
    Now exit 0 and no error line, every time."""
    import subprocess

    from dmf_cpva_ros import pipeline
    args = ['--ros-args', '-p', f'config:={config_path("driving_dmf.yaml")}'] \
        if name == 'powertrain_sim' else ['--ros-args']
    for i in range(4):
        sig = SIGNALS[i % 2]
        proc = subprocess.Popen(pipeline.executable(name) + args, env=ros_env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                preexec_fn=procs.ctrl_c_default)
        seen = b''
        for line in proc.stdout:                 # read directly: signalled at once
            seen += line
            if ready.encode() in line:
                proc.send_signal(sig)
                break
        out, _ = proc.communicate(timeout=120)
        text = (seen + out).decode(errors='replace')
        assert ready in text, text
        clean(proc.returncode, text, f'{name} ({sig.name}, try {i + 1})')
        assert 'error' not in text, text


class _Manager:
    """A pool's manager thread stuck in a read (a worker ended while it sent a result)."""

    def __init__(self):
        self.joins = []

    def is_alive(self):
        return True

    def join(self, timeout=None):
        self.joins.append(timeout)


class _Pool:
    def __init__(self):
        self._executor_manager_thread = _Manager()
        self._processes = {}
        self.shut = []

    def shutdown(self, wait=True, cancel_futures=False):
        self.shut.append((wait, cancel_futures))


@pytest.mark.parametrize('interrupted', [False, True])
def test_an_interrupted_pool_is_not_waited_for(interrupted, monkeypatch):
    """stop_pool waited up to 5 s for the pool's manager thread, which one stuck in a read
    takes in full: 5 s between Ctrl-C and the end of `study --workers 2` (2 interrupts in
    12).  An interrupt of the command itself ends through os._exit, where no exit hook can
    race the thread's clean-up: it is not waited for.  A pool stopped otherwise (a worker
    killed: the command returns its error through the interpreter's exit) still is."""
    from dmf_cpva_ros import outputs
    monkeypatch.setitem(outputs._state, 'watchdog', True)
    monkeypatch.setitem(outputs._state, 'stopping', signal.SIGINT if interrupted else None)
    pool = _Pool()
    outputs.stop_pool(pool)
    assert pool.shut == [(False, True)]
    assert pool._executor_manager_thread.joins == ([] if interrupted else [5.0])


def test_an_interrupted_replay_says_it_writes_no_files(ros_env):
    """Ctrl-C in `dmf-cpva replay BAG` ended with "no output was complete yet: none written
    (outputs of earlier runs left as they were)", of a command that writes no file at all."""
    run = procs.Node('dmf-cpva', ['replay', os.path.join(ROOT, 'bags', 'runup_dmf')], ros_env,
                     preexec_fn=procs.ctrl_c_default)
    run.wait_line('replaying')                    # its nodes starting, the table seconds away
    run.signal(signal.SIGINT)
    code, out = run.finish()
    lines = out.strip().splitlines()
    assert code == 130, out
    assert lines[-1] == ('dmf-cpva: interrupted (SIGINT); replay stopped before its end (it '
                         'writes no files)'), out

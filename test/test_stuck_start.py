"""A node stuck before its first line.  Seen once, in a loaded CI run with other ROS jobs on
the machine: `make demo`'s last vehicle test ended after its whole 600 s deadline,
'order_tracker still running, last said: (no output)' (its ROS log opened, no line: in its
DDS participant's creation as far as could be told), the simulator waiting for it, and CI
failed.  Now the pipeline asks such a process for its Python stack (SIGUSR1, which the
package's programs answer with faulthandler and go on), names where it is, and runs the
vehicle test or the replay again, once."""
import os
import signal
import sys

import pytest

from dmf_cpva_ros import pipeline, shm

import procs

STUCK = r"""
import faulthandler, signal, time
faulthandler.register(signal.SIGUSR1, all_threads=True)
def participant_creation():
    time.sleep(600)
participant_creation()
"""


def test_a_node_prints_its_stack_on_sigusr1_and_goes_on(ros_env):
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'report:=none'], ros_env)
    trk.wait_line('tracking orders', timeout=300)
    trk.signal(signal.SIGUSR1)
    # the main thread's stack, headed 'Current thread' when the kernel handed the signal to
    # it and 'Thread' when one of DDS's threads took it (seen under load)
    trk.wait_line('in _run_node')
    trk.signal(signal.SIGINT)
    code, out = trk.finish()
    assert code == 0 and 'File "' in out and 'Traceback' not in out, out


def test_a_silent_start_is_named_with_its_stack(tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, 'STUCK_S', 1.0)
    monkeypatch.setattr(pipeline, 'executable', lambda name: [sys.executable, '-c', STUCK])
    quiet = pipeline.Proc('bag_recorder', [], dict(os.environ), str(tmp_path), prompt=False)
    stuck = pipeline.Proc('order_tracker', [], dict(os.environ), str(tmp_path))
    with pytest.raises(pipeline.StuckStart) as err:
        pipeline.run_all([quiet, stuck], 120.0, 'vehicle test x')
    text = str(err.value)
    # the tracker named, not the recorder (which says nothing until a publisher appears)
    assert text.startswith('vehicle test x: order_tracker printed nothing in 1 s after its '
                           'start (stuck while starting, in File "<string>", line 5 in '
                           'participant_creation; its log: '), text
    assert stuck.poll() is not None and quiet.poll() is not None      # both stopped


def test_a_vehicle_test_stuck_at_its_start_runs_again_once(tmp_path, monkeypatch):
    calls = []

    def run(config, profile, damper, bag, **kw):
        calls.append(os.path.basename(bag))
        os.makedirs(bag, exist_ok=True)          # what the stuck attempt's recorder left
        if len(calls) == 1 or os.path.basename(bag) == 'runup_dmf':
            raise pipeline.StuckStart(f'vehicle test {os.path.basename(bag)}: order_tracker '
                                      f'printed nothing')
        return 'table', {'orders': str(tmp_path / 'none.csv')}
    monkeypatch.setattr(pipeline, 'run_vehicle_test', run)
    cleaned = []        # before each second attempt: the stale Fast DDS files removed
    monkeypatch.setattr(shm, 'clean', lambda: cleaned.append(1) or [])
    said = []
    with pytest.raises(pipeline.StuckStart):
        pipeline.vehicle_tests(str(tmp_path / 'vt'), str(tmp_path), progress=said.append)
    # idle_dmf: stuck once, then run; idle_bifilar once; runup_dmf stuck twice: the error,
    # its recording set aside
    assert calls == ['idle_dmf', 'idle_dmf', 'idle_bifilar', 'runup_dmf', 'runup_dmf'], calls
    assert any('order_tracker printed nothing; running idle_dmf again (once)' in s
               for s in said), said
    assert sorted(os.listdir(tmp_path / 'vt')) == ['idle_bifilar', 'idle_dmf',
                                                  'runup_dmf.partial']
    assert len(cleaned) == 2


def test_a_replay_stuck_at_its_start_runs_again_once(tmp_path, monkeypatch):
    bag = tmp_path / 'in.mcap'
    bag.write_bytes(b'')
    record = tmp_path / 'out'
    said = 'import sys; print(sys.argv[1:]); print("order_tracker: 9 samples, 2 estimates")'
    monkeypatch.setattr(pipeline, 'executable', lambda name: [sys.executable, '-c', said])
    monkeypatch.setattr(pipeline, '_reliable_replay', lambda bag, topic: [])
    real, calls = pipeline.run_all, []

    def run_all(procs, timeout, what, progress=None):
        calls.append(os.path.dirname(procs[0].log))
        if len(calls) == 1:
            record.mkdir()                       # what the stuck attempt's recorder left
            raise pipeline.StuckStart(f'{what}: order_tracker printed nothing')
        assert not record.exists()               # the stuck attempt's recording removed
        return real(procs, timeout, what, progress)
    monkeypatch.setattr(pipeline, 'run_all', run_all)
    monkeypatch.setattr(shm, 'clean', lambda: ['/dev/shm/fastrtps_port7411'])
    lines = []
    report, logs = pipeline.replay(str(bag), domain=220, log_dir=str(tmp_path / 'logs'),
                                   record=str(record), progress=lines.append)
    assert calls == [str(tmp_path / 'logs'), str(tmp_path / 'logs' / 'again')], calls
    assert lines == [f'    replay of {bag}: order_tracker printed nothing; replaying again '
                     f'(once, 1 stale shared-memory file(s) of Fast DDS removed)'], lines
    assert 'order_tracker: 9 samples, 2 estimates' in report
    assert logs['order_tracker'] == str(tmp_path / 'logs' / 'again' / 'order_tracker.log')
    # a second stuck start is the error
    calls.clear()

    def stuck(procs, *args, **kw):
        calls.append(1)
        raise pipeline.StuckStart('stuck')
    monkeypatch.setattr(pipeline, 'run_all', stuck)
    with pytest.raises(pipeline.StuckStart):
        pipeline.replay(str(bag), domain=220, progress=lines.append)
    assert len(calls) == 2


def test_progress_lines_are_passed_on_once_each_and_whole(tmp_path, monkeypatch):
    """run_all reads each child's new lines only (it read every whole log every 50 ms), and
    a line is passed on once it is complete, not half-written."""
    script = r"""
import sys, time
print('[INFO] [1] [bag_player]: played 5.0 s of 18.0 s of the bag, 100 messages', flush=True)
sys.stdout.write('[INFO] [2] [bag_player]: played 10.0 s'); sys.stdout.flush()
time.sleep(0.5)
print(' of 18.0 s of the bag, 200 messages', flush=True)
print('[INFO] [3] [bag_player]: compiling the model (a first run)', flush=True)
print('[INFO] [4] [bag_player]: compiling the model again', flush=True)
"""
    monkeypatch.setattr(pipeline, 'executable', lambda name: [sys.executable, '-c', script])
    ply = pipeline.Proc('bag_player', [], dict(os.environ), str(tmp_path))
    said = []
    pipeline.run_all([ply], 60.0, 'replay', said.append)
    assert said == ['    bag_player: played 5.0 s of 18.0 s of the bag, 100 messages',
                    '    bag_player: played 10.0 s of 18.0 s of the bag, 200 messages',
                    '    bag_player: compiling the model (a first run)'], said

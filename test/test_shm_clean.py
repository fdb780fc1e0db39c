"""The stale Fast DDS shared-memory files removed before a run are only those nobody holds:
a file mapped or open by a live process, a new one, and other programs' files stay."""
import os
import subprocess
import sys
import time

from dmf_cpva_ros import shm as shm_clean

HOLD = r"""
import mmap, sys
fh = open(sys.argv[1], 'r+b')
m = mmap.mmap(fh.fileno(), 4096)
fh.close()                        # mapped only, no descriptor left
print('mapped', flush=True)
sys.stdin.read()
"""


def test_only_files_nobody_holds_are_removed(tmp_path):
    if shm_clean.referenced(str(tmp_path)) is None:
        import pytest
        pytest.skip('the processes of other users cannot be read here (not root)')
    old = time.time() - 3600
    for name in ('fastrtps_port7411', 'fastrtps_port7411_el', 'sem.fastrtps_port7411_mutex',
                 'fastrtps_port7412', 'fastrtps_port7412_el', 'sem.fastrtps_port7412_mutex',
                 'fastrtps_0123', 'fastrtps_new', 'other_program'):
        (tmp_path / name).write_bytes(b'\0' * 4096)
        if name != 'fastrtps_new':
            os.utime(tmp_path / name, (old, old))
    opened = open(tmp_path / 'fastrtps_port7411_el', 'rb')          # a lock held by its fd
    child = subprocess.Popen([sys.executable, '-c', HOLD, str(tmp_path / 'fastrtps_0123')],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == 'mapped'
        removed = shm_clean.clean(str(tmp_path))
    finally:
        child.stdin.close()
        child.wait(30)
        opened.close()
    # the port's lock held: its memory and its mutex stay with it (a live port's mutex is
    # held by nobody between uses); an unheld old port goes whole
    assert sorted(os.path.basename(p) for p in removed) == [
        'fastrtps_port7412', 'fastrtps_port7412_el', 'sem.fastrtps_port7412_mutex'], removed
    assert sorted(os.listdir(tmp_path)) == ['fastrtps_0123', 'fastrtps_new',
                                            'fastrtps_port7411', 'fastrtps_port7411_el',
                                            'other_program', 'sem.fastrtps_port7411_mutex']
    # once the holders are gone, what they held is stale too
    assert sorted(os.path.basename(p) for p in shm_clean.clean(str(tmp_path))) == [
        'fastrtps_0123', 'fastrtps_port7411', 'fastrtps_port7411_el',
        'sem.fastrtps_port7411_mutex']


LOCKER = r"""
import fcntl, sys
fh = open(sys.argv[1], 'rb')
fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)     # what a live Fast DDS owner holds
print('locked', flush=True)
sys.stdin.read()
"""


def test_a_port_whose_lock_is_held_stays_though_its_owner_is_out_of_sight(tmp_path,
                                                                          monkeypatch):
    """An owner /proc does not show (another PID namespace sharing /dev/shm: a container run
    with --ipc=host, a node as a container's pid 1) had its live files removed: an audit
    saw a running tracker deaf to a new simulator after the clean-up.  Fast DDS's own test,
    the flock on the port's or segment's _el / _sl file, now keeps them."""
    monkeypatch.setattr(shm_clean, 'referenced', lambda shm=None: set())     # nobody seen
    old = time.time() - 3600
    names = ('fastrtps_port7411', 'fastrtps_port7411_el', 'sem.fastrtps_port7411_mutex',
             'fastrtps_abcd', 'fastrtps_abcd_sl', 'fastrtps_port7412', 'fastrtps_port7412_el')
    for name in names:
        (tmp_path / name).write_bytes(b'')
        os.utime(tmp_path / name, (old, old))
    owners = [subprocess.Popen([sys.executable, '-c', LOCKER, str(tmp_path / lock)],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
              for lock in ('fastrtps_port7411_el', 'fastrtps_abcd_sl')]
    try:
        for owner in owners:
            assert owner.stdout.readline().strip() == 'locked'
        removed = shm_clean.clean(str(tmp_path))
    finally:
        for owner in owners:
            owner.stdin.close()
            owner.wait(30)
    assert sorted(os.path.basename(p) for p in removed) == ['fastrtps_port7412',
                                                            'fastrtps_port7412_el'], removed
    # the owners gone, their locks are free: stale now
    assert sorted(os.path.basename(p) for p in shm_clean.clean(str(tmp_path))) == sorted(
        n for n in names if '7412' not in n)


def test_a_running_node_holds_every_fast_dds_file_it_made(ros_env):
    """What a live participant uses is never taken for stale: every /dev/shm file that
    appeared with a running tracker is mapped or open by a process (age aside)."""
    import procs
    if shm_clean.referenced() is None:
        import pytest
        pytest.skip('the processes of other users cannot be read here (not root)')
    before = set(os.listdir(shm_clean.SHM))
    trk = procs.Node('order_tracker', ['--ros-args', '-p', 'report:=none'], ros_env)
    try:
        trk.wait_line('tracking orders', timeout=300)
        made = {os.path.join(shm_clean.SHM, n) for n in set(os.listdir(shm_clean.SHM)) - before
                if n.startswith(shm_clean.PREFIXES)}
        assert made, 'the tracker made no shared-memory file: nothing was checked'
        assert not made & set(shm_clean.stale(min_age=0.0)), sorted(made)
    finally:
        trk.signal(2)
        trk.finish()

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
    assert sorted(os.path.basename(p) for p in removed) == [
        'fastrtps_port7411', 'sem.fastrtps_port7411_mutex'], removed
    assert sorted(os.listdir(tmp_path)) == ['fastrtps_0123', 'fastrtps_new',
                                            'fastrtps_port7411_el', 'other_program']
    # once the holders are gone, what they held is stale too
    assert sorted(os.path.basename(p) for p in shm_clean.clean(str(tmp_path))) == [
        'fastrtps_0123', 'fastrtps_port7411_el']

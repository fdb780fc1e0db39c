"""Stale Fast DDS shared-memory files in /dev/shm (stdlib only: .ci/run calls it before the
venv exists).  Removed before the suite and CI run, and by the pipeline before it runs a
vehicle test or a replay again after a stuck start.

Seen once, in a loaded CI run next to another one: a node stuck for good before its first
line, gdb showing Fast DDS's SharedMemGlobal::open_port_internal spinning in
boost::interprocess's open_or_create on a port file that a process killed while creating it
had left half-initialised.  Every participant that opens that port hangs the same way until
the file is gone (``fastdds shm clean`` did not take it).  A file that no process has mapped
or open, and that is not new, belongs to nobody: removing it is what Fast DDS's own clean-up
would do.  Where a process cannot be read (another user's, not root) nothing is removed;
the init process (pid 1, unreadable in a sandbox) runs no DDS and is not asked.

``python3 -m dmf_cpva_ros.shm`` prints what it removed (nothing when there was nothing).
"""
import os
import sys
import time

SHM = '/dev/shm'
PREFIXES = ('fastrtps_', 'sem.fastrtps_', 'fastdds_', 'sem.fastdds_')
MIN_AGE_S = 60.0          # a file younger than this may be being created right now


def referenced(shm=SHM):
    """The paths under ``shm`` that a process has mapped or open, or None when some process
    could not be read."""
    mark = shm.rstrip('/') + '/'
    paths = set()
    for pid in os.listdir('/proc'):
        if not pid.isdigit() or pid == '1':    # the init (a sandbox's is not readable)
            continue
        try:
            with open(f'/proc/{pid}/maps') as fh:
                for line in fh:
                    if mark in line:
                        path = line.split(None, 5)[-1].strip()
                        paths.add(path.removesuffix(' (deleted)'))
            for fd in os.listdir(f'/proc/{pid}/fd'):
                try:
                    target = os.readlink(f'/proc/{pid}/fd/{fd}')
                except OSError:
                    continue
                if target.startswith(mark):
                    paths.add(target)
        except (FileNotFoundError, ProcessLookupError):
            continue                       # ended meanwhile
        except PermissionError:
            return None
    return paths


def _group(name):
    """The port or segment a file belongs to: ``fastrtps_port7411`` for the port's memory,
    its ``_el`` lock file and its ``sem.fastrtps_port7411_mutex`` (a named mutex, which the
    port's users open only while they use it: held by nobody while the port is alive)."""
    base = name.removeprefix('sem.')
    for suffix in ('_el', '_mutex'):
        base = base.removesuffix(suffix)
    return base


def stale(shm=SHM, prefixes=PREFIXES, min_age=MIN_AGE_S):
    """The Fast DDS files under ``shm`` of a port or segment whose files nobody holds, all
    older than ``min_age`` s (None: the processes could not all be read)."""
    try:
        names = [n for n in os.listdir(shm) if n.startswith(prefixes)]
    except OSError:
        return []
    if not names:
        return []
    held = referenced(shm)
    if held is None:
        return None
    now = time.time()
    groups = {}
    for name in sorted(names):
        groups.setdefault(_group(name), []).append(os.path.join(shm, name))
    out = []
    for paths in groups.values():
        try:
            old = all(now - os.lstat(p).st_mtime > min_age for p in paths)
        except OSError:
            continue
        if old and not any(p in held for p in paths):
            out += paths
    return out


def clean(shm=SHM, prefixes=PREFIXES, min_age=MIN_AGE_S):
    """Remove the stale files; returns the removed paths.  A clean-up that cannot read what
    it needs removes nothing (it only ever helps; it must never be why a run fails)."""
    try:
        gone = stale(shm, prefixes, min_age) or []
    except OSError:
        return []
    removed = []
    for path in gone:
        try:
            os.unlink(path)
            removed.append(path)
        except OSError:
            pass
    return removed


if __name__ == '__main__':
    gone = clean()
    if gone:
        print(f'removed {len(gone)} stale Fast DDS shared-memory file(s) from {SHM} '
              f'(held by no process)', file=sys.stderr)

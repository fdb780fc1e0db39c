"""Stale Fast DDS shared-memory files in /dev/shm (stdlib only: .ci/run calls it before the
venv exists).  Removed before the suite and CI run, and by the pipeline before it runs a
vehicle test or a replay again after a stuck start.

Seen once, in a loaded CI run next to another one: a node stuck for good before its first
line, gdb showing Fast DDS's SharedMemGlobal::open_port_internal spinning in
boost::interprocess's open_or_create on a port file that a process killed while creating it
had left half-initialised.  Every participant that opens that port hangs the same way until
the file is gone (``fastdds shm clean`` did not take it).  A port or segment is in use while
its owner holds the flock on its ``_el`` (or ``_sl``) lock file, Fast DDS's own test, which
also sees owners in other PID namespaces sharing this /dev/shm (a container run with
``--ipc=host``, a node as a container's pid 1: /proc shows neither, and an audit found their
live files removed when only /proc was asked); and while a process this one can see has one
of its files mapped or open.  Neither, and all its files over a minute old: it belongs to
nobody, and removing it is what Fast DDS's clean-up of a zombie does.  Where a process cannot
be read (another user's, not root) nothing is removed; the init process (pid 1, unreadable in
a sandbox) is not asked (its files, if any, are covered by their locks).

``python3 -m dmf_cpva_ros.shm`` prints what it removed (nothing when there was nothing).
"""
import fcntl
import os
import sys
import time

SHM = '/dev/shm'
PREFIXES = ('fastrtps_', 'sem.fastrtps_', 'fastdds_', 'sem.fastdds_')
MIN_AGE_S = 60.0          # a file younger than this may be being created right now
LOCKS = ('_el', '_sl')    # Fast DDS's lock files: its exclusive / shared robust locks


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
    for suffix in LOCKS + ('_mutex',):
        base = base.removesuffix(suffix)
    return base


def _take(path):
    """Fast DDS's lock on ``path`` taken without waiting: the open descriptor holding it, or
    None when some owner holds it (or it cannot be tried: counted as held)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def locked(path):
    """Whether some open file holds a flock on ``path`` (a live Fast DDS owner, in whatever
    PID namespace)."""
    if not os.path.exists(path):
        return False
    fd = _take(path)
    if fd is None:
        return True
    os.close(fd)                          # and with it the lock just taken
    return False


def _stale_groups(shm, prefixes, min_age):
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
        if old and not any(p in held for p in paths) and \
                not any(locked(p) for p in paths if p.endswith(LOCKS)):
            out.append(paths)
    return out


def stale(shm=SHM, prefixes=PREFIXES, min_age=MIN_AGE_S):
    """The Fast DDS files under ``shm`` of a port or segment whose files nobody holds (no
    lock taken, none mapped or open), all older than ``min_age`` s (None: the processes
    could not all be read)."""
    groups = _stale_groups(shm, prefixes, min_age)
    return None if groups is None else [p for paths in groups for p in paths]


def clean(shm=SHM, prefixes=PREFIXES, min_age=MIN_AGE_S):
    """Remove the stale files; returns the removed paths.  A group's lock files are held
    while its files go, so that an owner starting meanwhile waits for it or finds them gone
    (not half of them).  A clean-up that cannot read what it needs removes nothing (it only
    ever helps; it must never be why a run fails)."""
    try:
        groups = _stale_groups(shm, prefixes, min_age) or []
    except OSError:
        return []
    removed = []
    for paths in groups:
        fds = [_take(p) for p in paths if p.endswith(LOCKS)]
        try:
            if any(fd is None for fd in fds):
                continue                  # an owner came meanwhile
            for path in paths:
                try:
                    os.unlink(path)
                    removed.append(path)
                except OSError:
                    pass
        finally:
            for fd in fds:
                if fd is not None:
                    os.close(fd)
    return removed


if __name__ == '__main__':
    gone = clean()
    if gone:
        print(f'removed {len(gone)} stale Fast DDS shared-memory file(s) from {SHM} '
              f'(held by no process)', file=sys.stderr)

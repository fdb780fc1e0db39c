"""Shared fixtures.  Every test keeps ROS discovery on this machine and gets its own domain."""
import os
import sys

import pytest

from dmf_cpva_ros import domains

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')


def pytest_sessionstart(session):
    """Stale Fast DDS shared-memory files (a killed run's, nobody holds them) removed first:
    one left half-initialised hangs every node that opens it (dmf_cpva_ros/shm.py)."""
    from dmf_cpva_ros import shm
    gone = shm.clean()
    if gone:
        print(f'removed {len(gone)} stale Fast DDS shared-memory file(s) from {shm.SHM}',
              file=sys.stderr)


def config_path(name):
    return os.path.join(CONFIG, name)


@pytest.fixture(autouse=True)
def _no_node_left_behind():
    """The nodes a test started (test/procs.Node) end with it, also when it failed half-way
    (those of wider-scoped fixtures, started before, are theirs to end)."""
    import procs
    since = len(procs.STARTED)
    yield
    procs.stop_leftovers(since)


@pytest.fixture
def ros_env(tmp_path):
    """Environment for a ROS process of this test: localhost discovery, a domain of its own
    (held by a lock file, so that concurrent suites and demos never share one)."""
    held = domains.lease()
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(held.domain)
    env['ROS_LOG_DIR'] = str(tmp_path / 'ros_log')
    env['AMENT_PREFIX_PATH'] = env.get('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONUNBUFFERED'] = '1'
    yield env
    held.release()

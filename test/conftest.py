"""Shared fixtures.  Every test keeps ROS discovery on this machine and gets its own domain."""
import itertools
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')

_domains = itertools.count(100 + (os.getpid() % 50) * 2)


def config_path(name):
    return os.path.join(CONFIG, name)


@pytest.fixture
def ros_env(tmp_path):
    """Environment for a ROS process of this test: localhost discovery, a unique domain."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(next(_domains) % 230)
    env['ROS_LOG_DIR'] = str(tmp_path / 'ros_log')
    env['AMENT_PREFIX_PATH'] = env.get('AMENT_PREFIX_PATH', sys.prefix)
    env['PYTHONUNBUFFERED'] = '1'
    return env

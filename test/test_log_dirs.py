"""The processes' logs of `dmf-cpva replay` and of the vehicle tests: every successful run
left its temporary directory in /tmp (772 dmf_replay_* and 485 dmf_run_* here after a few
days of work, 4.6 GB of /tmp in all).  Now a temporary log directory goes when the run
succeeds and stays, named in the error, when it fails; a directory the caller names stays."""
import os
import subprocess
import tempfile

import pytest

from dmf_cpva_ros import pipeline

from conftest import ROOT, config_path

BAGS = os.path.join(ROOT, 'bags')


def leftovers(d, prefix):
    return sorted(n for n in os.listdir(d) if n.startswith(prefix))


def test_a_successful_replay_leaves_no_log_directory(ros_env, tmp_path):
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    env = dict(ros_env, TMPDIR=str(tmp))
    res = subprocess.run(pipeline.executable('dmf-cpva') + [
        'replay', os.path.join(BAGS, 'idle_dmf'), '--domain', env['ROS_DOMAIN_ID']],
        capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    assert '0 dropped' in res.stdout, res.stdout
    assert leftovers(tmp, 'dmf_replay_') == [], os.listdir(tmp)


def test_a_vehicle_test_without_a_log_directory_leaves_none(ros_env, tmp_path, monkeypatch):
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp))
    text, logs = pipeline.run_vehicle_test(
        config_path('idle_dmf.yaml'), 'idle', 'dmf', str(tmp_path / 'bag'), duration=2.0,
        domain=int(ros_env['ROS_DOMAIN_ID']))
    assert 'samples, 0 dropped' in text, text
    assert logs == {}                     # nothing to point at: the logs are gone
    assert leftovers(tmp, 'dmf_run_') == [], os.listdir(tmp)
    assert os.path.isdir(tmp_path / 'bag')


def test_the_logs_of_a_failed_run_stay_and_a_named_directory_stays(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))
    with pytest.raises(RuntimeError):
        with pipeline.log_place(None, 'dmf_replay_') as d:
            open(os.path.join(d, 'order_tracker.log'), 'w').write('what went wrong\n')
            raise RuntimeError('the tracker failed')
    (kept,) = leftovers(tmp_path, 'dmf_replay_')
    assert open(tmp_path / kept / 'order_tracker.log').read() == 'what went wrong\n'
    named = tmp_path / 'mine' / 'logs'
    with pipeline.log_place(str(named), 'dmf_replay_') as d:
        assert d == str(named) and named.is_dir()
        open(os.path.join(d, 'x.log'), 'w').write('kept\n')
    assert (named / 'x.log').read_text() == 'kept\n'
    with pipeline.log_place(None, 'dmf_replay_') as d:
        assert os.path.isdir(d)
    assert not os.path.exists(d) and leftovers(tmp_path, 'dmf_replay_') == [kept]

"""Progress of a paced replay: `dmf-cpva replay BAG --rate 1` of the 18 s run-up said nothing
between its first line and the table.  The player says where the play is every 5 s of wall
(the bag's log time, of its span, as ``ros2 bag play`` shows it) and replay passes it on."""
import os
import re
import subprocess

from dmf_cpva_ros import pipeline

from conftest import ROOT


def test_a_paced_replay_says_where_it_is(ros_env):
    bag = os.path.join(ROOT, 'bags', 'idle_dmf')           # 19.9 s of log time
    res = subprocess.run(pipeline.executable('dmf-cpva') + [
        'replay', bag, '--rate', '2', '--domain', ros_env['ROS_DOMAIN_ID']],
        capture_output=True, text=True, env=ros_env, timeout=600)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    said = [re.fullmatch(r'    bag_player: played (\d+\.\d) s of (\d+\.\d) s of the bag, '
                         r'(\d+) messages', ln) for ln in lines]
    said = [m for m in said if m]
    # 10 s of wall at rate 2: at least one line (two unless a loaded machine's start ate
    # into it), every one inside the bag, later ones further on, all before the table
    assert said, res.stdout
    played = [float(m.group(1)) for m in said]
    assert all(0 < p < float(m.group(2)) for p, m in zip(played, said)), res.stdout
    assert all(float(m.group(2)) == 19.9 for m in said), res.stdout
    assert played == sorted(played) and len(set(played)) == len(played), res.stdout
    table = next(k for k, ln in enumerate(lines) if 'analog' in ln)
    assert all(lines.index(m.group(0)) < table for m in said), res.stdout
    assert '0 dropped' in res.stdout, res.stdout

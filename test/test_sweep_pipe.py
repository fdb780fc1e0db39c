"""dmf-cpva sweep whose progress pipe closes: the sweep goes on to its sweep.csv."""
import os
import subprocess
import sys

from dmf_cpva_ros.paper.study import default_config_dir

CONFIG = os.path.join(default_config_dir(), 'driving_bifilar.yaml')

SPEC = f"""
name: piped
config: {CONFIG}
rpm: 1500
set:
  absorbers[0].target_order: null
parameters:
  absorbers[0].order: {{range: [1.9, 2.1], points: 40}}
"""


def test_a_closed_progress_pipe_does_not_stop_the_sweep(tmp_path):
    """`dmf-cpva sweep SPEC 2>&1 | less` quit after the first screen (or `| head`): the
    first progress line after the reader had gone raised BrokenPipeError, which the CLI
    takes for `modal | head` and ended with status 0, a sweep.partial.csv of 3 of 10000
    cases and no sweep.csv: a sweep stopped as if it had finished.  Progress is for the
    reader; the cases go on without one."""
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SPEC)
    out = tmp_path / 'out'
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'dmf_cpva_ros.cli', 'sweep', str(spec), '--out', str(out),
         '--workers', '1', '--no-plots'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    first = proc.stderr.readline()          # 'sweep piped: 40 cases ...', before any case
    assert first.startswith(b'sweep piped: 40 cases'), first
    proc.stderr.close()                     # the reader quits
    assert proc.wait(timeout=300) == 0
    assert not (out / 'sweep.partial.csv').exists()
    lines = (out / 'sweep.csv').read_text().splitlines()
    assert len(lines) == 1 + 40

"""Outputs that cannot be written: a disk that fills up during the work, here a file size
limit (RLIMIT_FSIZE in the child, as `ulimit -f`: EFBIG "File too large", the same path
through the code as ENOSPC; unprivileged, so it runs everywhere) or a write patched to fail
with ENOSPC.  Each ends with one line naming the output, a non-zero exit, no traceback; what
was recorded is kept readable, an earlier output of the same name is left as it was."""
import errno
import os
import subprocess
import sys

from full_disk import file_size_limit, write_until_full
import numpy as np
import pytest
import yaml

from conftest import config_path

resource = pytest.importorskip('resource')
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BAGS = os.path.join(ROOT, 'bags')


def _cli(args, limit, cwd=None):
    env = dict(os.environ, PYTHONPATH=ROOT, OPENBLAS_NUM_THREADS='1', MPLBACKEND='Agg')
    return subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', *args],
                          capture_output=True, text=True, timeout=300, env=env, cwd=cwd,
                          preexec_fn=file_size_limit(limit))


def _one_error_line(res):
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert 'Traceback' not in res.stderr, res.stderr
    errors = [ln for ln in res.stderr.splitlines() if 'error' in ln]
    assert len(errors) == 1, res.stderr
    return errors[0]


def test_a_bag_cut_by_a_full_disk_reads_as_it_is_in_both_readers(tmp_path):
    """The recorder's bag when the disk fills: every message of its completed chunks, and
    readable as it is by the project's reader and by rosbags (the MCAP file ended inside
    the chunk that could not be written, without summary or footer: "File end magic is
    invalid" from both, until `bag repair`).  The file is cut back to its last completed
    chunk, which frees the space for the summary, and finished there."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    from dmf_cpva_ros.bag.reader import BagReader
    path = str(tmp_path / 'full')
    out, accepted, kept = write_until_full(path)
    assert 0 < kept < accepted
    assert (f'close: {path}: writing failed (File too large); the bag keeps the {kept} of '
            f'{accepted} messages in its completed chunks, readable as it is') in out
    with open(os.path.join(path, 'metadata.yaml')) as fh:
        info = yaml.safe_load(fh)['rosbag2_bagfile_information']
    assert info['message_count'] == kept and info['custom_data'] == {'run': 'full'}
    with AnyReader([Path(path)]) as reader:
        theirs = [raw for _, _, raw in reader.messages()]
    assert len(theirs) == kept
    with BagReader(path) as bag:
        ours = [bytes(raw) for _, _, raw, _, _ in bag.messages(['/chatter'])]
    assert ours == [bytes(r) for r in theirs]


def test_a_bag_on_a_disk_full_from_the_start_is_one_line_and_no_bag(tmp_path):
    """Not even the MCAP header fits: one BagError (it was the OSError of the header's write,
    "bag_recorder: internal error: OSError: [Errno 28] No space left on device"), and no
    empty bag directory left behind that looks like a recording."""
    code = ('import sys\nfrom dmf_cpva_ros.bag.writer import BagWriter\n'
            'from dmf_cpva_ros.errors import BagError\n'
            'try:\n    BagWriter(sys.argv[1]).open()\n'
            'except BagError as err:\n    print("refused:", err)\n')
    path = str(tmp_path / 'none')
    res = subprocess.run([sys.executable, '-c', code, path], capture_output=True, text=True,
                         timeout=120, preexec_fn=file_size_limit(0),
                         env=dict(os.environ, PYTHONPATH=ROOT))
    assert res.returncode == 0 and 'Traceback' not in res.stderr, res.stderr
    assert f'refused: {path}: cannot create the bag: File too large' in res.stdout
    assert not os.path.exists(path)


@pytest.fixture(scope='module')
def speed_csv(tmp_path_factory):
    t = np.arange(0.0, 30.0, 1 / 4000.0)
    rpm = 1000 + 100 * t + 30 * np.sin(2 * np.pi * 40 * t)
    path = tmp_path_factory.mktemp('in') / 'speed.csv'
    np.savetxt(path, np.c_[t, rpm, 0.99 * rpm], delimiter=',', fmt='%.6f', comments='',
               header='Time [s],primary [rpm],gearbox [rpm]')
    return str(path)


def test_import_on_a_full_disk_names_the_bag_not_its_temporary(tmp_path, speed_csv):
    """`import` writes its bag under a hidden temporary and renames it when complete; a
    full disk ended it with the writer's line about that temporary ("dmf-cpva: error:
    .../.imp.partial-nq1gvyr6/imp: writing failed ...; the bag keeps the 509 of 636 messages
    ..., readable as it is"), a bag that was then deleted.  Now the line names --out and says
    that nothing was written under it, and an earlier bag replaced with --force stays."""
    args = ['import', speed_csv, '--primary', 'primary', '--gearbox', 'gearbox']
    res = _cli(args + ['-o', 'imp'], 300_000, cwd=tmp_path)
    line = _one_error_line(res)
    assert line == ('dmf-cpva: error: imp: writing failed (File too large); no bag was '
                    'written under that name'), line
    assert os.listdir(tmp_path) == []
    good = tmp_path / 'good'
    assert _cli(args + ['-o', str(good)], 2 ** 30).returncode == 0
    before = {p: (good / p).read_bytes() for p in os.listdir(good)}
    line = _one_error_line(_cli(args + ['-o', str(good), '--force'], 300_000))
    assert line.endswith('no bag was written under that name; the earlier one left as it '
                         'was'), line
    assert {p: (good / p).read_bytes() for p in os.listdir(good)} == before
    assert sorted(os.listdir(tmp_path)) == ['good']


def test_uff_export_on_a_full_disk_says_why(tmp_path):
    """`track --out x.uff` when the disk fills: pyuff turns the OSError into "Error writing
    data-set #58", and the line said only that ("writing UFF failed (Error writing data-set
    #58)"), not that the disk is full.  It now says so as the CSV and MDF exports do, and
    the earlier result and its figure stay as they were."""
    out = tmp_path / 'x.uff'
    out.write_text('earlier\n')
    (tmp_path / 'x.png').write_text('earlier figure\n')
    res = _cli(['track', os.path.join(BAGS, 'runup_bifilar'), '--topic', '/dmf/speeds',
                '-o', str(out)], 200_000)
    line = _one_error_line(res)
    assert line == (f'dmf-cpva: error: {out}, {tmp_path / "x.png"}: writing failed (File too '
                    f'large); nothing was written under those names'), line
    assert out.read_text() == 'earlier\n'
    assert (tmp_path / 'x.png').read_text() == 'earlier figure\n'
    assert sorted(os.listdir(tmp_path)) == ['x.png', 'x.uff']


def test_a_full_disk_while_calibrate_writes_keeps_the_earlier_set(tmp_path, monkeypatch):
    """The calibrated chains and the three CSVs are one fit: a disk that filled after some
    of them (each file atomic, the set not) left the new chains and calibration.csv beside
    the earlier fit's ablation.csv.  Written as a set now: the earlier set stays whole, and
    one line.  (The fit, the points and the ablation stubbed: only the writing is run.)"""
    from dmf_cpva_ros.errors import DmfCpvaError
    from dmf_cpva_ros.paper import calibration as cal
    config_dir = os.path.dirname(config_path('driving_bifilar.yaml'))
    fitted = {}

    def fit(config_dir, **kw):
        return {'values': dict(fitted), 'history': [], 'wall': 0.0, 'rms': 0.0, 'std': {},
                'raws': cal.load_raws(config_dir)}
    monkeypatch.setattr(cal, 'fit', fit)
    monkeypatch.setattr(cal, 'evaluate_points', lambda *a, **kw: {})
    monkeypatch.setattr(cal, 'run_ablation', lambda *a, **kw: [])
    out = str(tmp_path / 'calibrated')
    fitted.update({n: 0.5 * (lo + hi) for n, (lo, hi) in cal.BOUNDS.items()})
    cal.run_calibration(config_dir, out, warm=False, progress=lambda msg: None)

    def files():
        return {os.path.relpath(os.path.join(d, f), out): open(os.path.join(d, f), 'rb').read()
                for d, _, names in os.walk(out) for f in names}
    earlier = files()
    assert {'calibration.csv', 'ablation.csv', 'fit_points.csv'} < set(earlier)

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, 'No space left on device')
    monkeypatch.setattr(cal, 'write_ablation_csv', full)     # the last of the set
    fitted.update({n: lo for n, (lo, hi) in cal.BOUNDS.items()})
    with pytest.raises(DmfCpvaError, match=r'writing failed \(No space left on device\); '
                                           r'nothing was written under those names'):
        cal.run_calibration(config_dir, out, warm=False, progress=lambda msg: None)
    assert files() == earlier


TRACKER = r"""
import errno, sys
import numpy
def full(*a, **kw):
    raise OSError(errno.ENOSPC, 'No space left on device')
numpy.savetxt = full               # report_csv's write: the disk is full
from dmf_cpva_ros.nodes.order_tracker import main
sys.argv = ['order_tracker'] + sys.argv[1:]
main()
"""


def test_tracker_prints_its_table_when_report_csv_cannot_be_written(ros_env, tmp_path):
    """order_tracker at its end: report_csv on a full disk raised before the attenuation
    table was printed, so the run's only other result was lost with the CSV.  The table is
    printed, then the one error line (exit 2), and an earlier CSV stays as it was."""
    import procs
    csv = tmp_path / 'orders.csv'
    csv.write_text('earlier\n')
    env = dict(ros_env, PYTHONPATH=ROOT)
    trk = subprocess.Popen([sys.executable, '-c', TRACKER, '--ros-args', '-p',
                            'damper:=bifilar', '-p', 'exit_at_end:=true', '-p',
                            f'report_csv:={csv}'], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    try:
        sim = procs.Node('powertrain_sim', [
            '--ros-args', '-p', f'config:={config_path("calibrated/driving_bifilar.yaml")}',
            '-p', 'profile:=runup', '-p', 'rate:=0.0', '-p', 'wait_for:=1'], ros_env)
        code, sim_out = sim.finish(timeout=300)
        assert code == 0, sim_out
        out, _ = trk.communicate(timeout=120)
    finally:
        if trk.poll() is None:
            trk.kill()
            trk.wait()
    assert trk.returncode == 2, out
    assert 'Traceback' not in out, out
    assert 'attenuation J8 -> J10' in out, out
    assert (f'order_tracker: error while closing: {csv}: writing failed (No space left on '
            f'device); nothing was written under that name') in out, out
    assert out.index('attenuation J8 -> J10') < out.index('error while closing')
    assert csv.read_text() == 'earlier\n'
    assert sorted(os.listdir(tmp_path)) == ['orders.csv', 'ros_log']

"""The command line as a user meets it every day (audit 8): signals during the long commands
(SIGINT from the terminal reaches every process of the group, SIGTERM only the parent; a
second Ctrl-C while the first is handled), the files they leave, their progress lines, and
the messages of output paths that cannot be used.

Each long command runs in a session of its own, is signalled once it printed its first
progress line, and is waited for with a deadline; afterwards no process of its session may be
left (pool workers, ROS nodes).  test_wrong_inputs.py has the single SIGINT of a sweep and of
an hour's simulation (the parent alone); these cases are the ones that broke."""
import glob
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from dmf_cpva_ros import cli, outputs, sweep

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIG = os.path.join(os.path.dirname(HERE), 'config')
BIF = os.path.join(CONFIG, 'driving_bifilar.yaml')


def session_pids(sid):
    """Processes (zombies excluded) whose session id is ``sid``."""
    found = []
    for stat in glob.glob('/proc/[0-9]*/stat'):
        try:
            with open(stat) as fh:
                fields = fh.read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != 'Z':
            found.append(int(stat.split('/')[2]))
    return found


class Run:
    """A ``dmf-cpva`` command in a session of its own, its output collected by threads."""

    def __init__(self, *args, env=None):
        env = dict(os.environ if env is None else env, PYTHONUNBUFFERED='1',
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        env.pop('ROS_DOMAIN_ID', None)           # the command leases its own
        self.popen = subprocess.Popen([sys.executable, '-m', 'dmf_cpva_ros.cli', *args],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True, env=env, start_new_session=True,
                                      preexec_fn=lambda: signal.signal(signal.SIGINT,
                                                                       signal.SIG_DFL))
        self.out, self.err = [], []
        self.readers = [threading.Thread(target=lambda s=s, d=d: d.extend(s), daemon=True)
                        for s, d in ((self.popen.stdout, self.out),
                                     (self.popen.stderr, self.err))]
        for r in self.readers:
            r.start()

    def wait_for(self, cond, what, timeout=300.0):
        end = time.monotonic() + timeout
        while not cond():
            if self.popen.poll() is not None:
                pytest.fail(f'ended (exit {self.popen.returncode}) before {what}:\n'
                            + ''.join(self.out[-20:] + self.err[-20:]))
            if time.monotonic() > end:
                self.kill()
                pytest.fail(f'no {what} within {timeout:.0f} s:\n' + ''.join(self.out[-20:]))
            time.sleep(0.05)

    def wait_line(self, needle, timeout=300.0):
        """A line on stdout or stderr (study and report print their progress there)."""
        self.wait_for(lambda: any(needle in ln for ln in list(self.out) + list(self.err)),
                      repr(needle), timeout)

    def signal(self, sig, group=False):
        if group:
            os.killpg(self.popen.pid, sig)       # Ctrl-C in a terminal: the whole group
        else:
            self.popen.send_signal(sig)

    def kill(self):
        for pid in session_pids(self.popen.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def finish(self, timeout=180.0):
        """Exit status and stderr; fails if it hangs or leaves a process of its session.  The
        deadline is a loaded machine's: the nodes' and pools' teardown took tens of seconds
        there."""
        try:
            code = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f'still running {timeout:.0f} s after the signal:\n'
                        + ''.join(self.out[-10:] + self.err[-10:]))
        for r in self.readers:
            r.join(10)
        end = time.monotonic() + 60
        while session_pids(self.popen.pid) and time.monotonic() < end:
            time.sleep(0.1)
        left = session_pids(self.popen.pid)
        names = []
        for pid in left:
            try:
                with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                    names.append(fh.read().replace(b'\0', b' ').decode()[:200])
            except OSError:
                pass
        self.kill()
        assert not left, f'processes left running after the command ended: {names}\n' + \
            ''.join(self.out[-10:] + self.err[-10:])
        return code, ''.join(self.err)


def assert_interrupted(code, err, sig):
    """Exit 128 + signal, no traceback, and one line naming the signal, the last of stderr
    (before it: progress lines of the commands that print them there)."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err, err
    assert code == 128 + sig, (code, err)
    name = {signal.SIGINT: 'SIGINT', signal.SIGTERM: 'SIGTERM'}[sig]
    said = [ln for ln in lines if ln.startswith('dmf-cpva: interrupted')]
    assert len(said) == 1 and said[0] == lines[-1], err
    assert said[0].startswith(f'dmf-cpva: interrupted ({name}); '), said
    return said[0]


def no_partials(folder):
    return [p for p in glob.glob(os.path.join(str(folder), '**', '.*partial*'), recursive=True)]


@pytest.fixture
def long_spec(tmp_path):
    """A sweep of 400 short cases (minutes): the signal always lands mid-run."""
    spec = tmp_path / 'long.yaml'
    spec.write_text(f'name: long\nconfig: {BIF}\nrpm: 1500\nparameters:\n'
                    '  dmf.K1: {range: [450.0, 750.0], points: 400}\nresponses: [j10_order]\n')
    return str(spec)


@pytest.mark.parametrize('sig, group, twice', [
    (signal.SIGTERM, False, False),      # `kill PID`: exited -15, its workers ran on
    (signal.SIGINT, True, True),         # Ctrl-C twice in a terminal: hung for ever
])
def test_sweep_signals_end_it_and_its_workers(tmp_path, long_spec, sig, group, twice):
    run = Run('sweep', long_spec, '--workers', '2', '--out', str(tmp_path / 'sw'),
              '--no-plots')
    run.wait_line('[')
    run.signal(sig, group)
    if twice:
        run.signal(sig, group)
    code, err = run.finish()
    line = assert_interrupted(code, err, sig)
    # the cases finished (at least the one whose line was waited for) are kept, named
    assert line.endswith(f'kept: {tmp_path / "sw" / "sweep.partial.csv"}'), line
    assert not (tmp_path / 'sw' / 'sweep.csv').exists() and not no_partials(tmp_path)
    # progress: case count and an estimate of what is left, no carriage returns in a pipe
    text = ''.join(run.err)
    assert '\r' not in text
    assert any(ln.startswith('[') and 'left)' in ln for ln in run.err), text[-2000:]


def test_sigterm_ends_a_simulation_without_a_file(tmp_path):
    out = tmp_path / 'long.npz'
    run = Run('simulate', BIF, '--duration', '3600', '--out', str(out))
    run.wait_line('profile steady')
    run.signal(signal.SIGTERM)
    code, err = run.finish()
    assert_interrupted(code, err, signal.SIGTERM)
    assert not out.exists() and not no_partials(tmp_path)


def test_sigterm_during_calibrate_ends_its_pool_and_keeps_the_previous_fit(tmp_path):
    """calibrate's progress says how far (of at most the budget) and how long at most; a
    SIGTERM ends its worker processes and leaves the previous calibration as it was."""
    out = tmp_path / 'cal'
    out.mkdir()
    before = b'parameter,value\n'                 # not read: --cold
    (out / 'calibration.csv').write_bytes(before)
    run = Run('calibrate', '--out', str(out), '--max-evals', '3', '--cold')
    run.wait_line('evaluation   1 of at most 3')
    assert any('more)' in ln for ln in run.err if 'evaluation   1' in ln), run.err
    run.signal(signal.SIGTERM)
    code, err = run.finish()
    assert_interrupted(code, err, signal.SIGTERM)
    assert sorted(os.listdir(out)) == ['calibration.csv']
    assert (out / 'calibration.csv').read_bytes() == before


def test_sigterm_during_report_ends_its_pool(tmp_path):
    run = Run('report', '--out', str(tmp_path / 'rep'))
    run.wait_line('[ 1/')
    run.signal(signal.SIGTERM)
    code, err = run.finish()
    assert_interrupted(code, err, signal.SIGTERM)
    assert not no_partials(tmp_path)


def test_ctrl_c_during_vehicle_tests_sets_the_partial_bag_apart(tmp_path):
    """Ctrl-C (to the whole group: the nodes get it too) while the first bag is recorded:
    the nodes end, the half recording is kept as idle_dmf.partial (never under the test's
    name), the line says so; the next run of the same directory starts cleanly."""
    out = tmp_path / 'vt'
    run = Run('vehicle-tests', '--out', str(out))
    run.wait_line('[1/4] idle_dmf')
    run.wait_for(lambda: os.path.isfile(out / 'idle_dmf' / 'idle_dmf_0.mcap'),
                 'recording of idle_dmf')
    run.signal(signal.SIGINT, group=True)
    code, err = run.finish()
    line = assert_interrupted(code, err, signal.SIGINT)
    assert not (out / 'idle_dmf').exists()
    assert (out / 'idle_dmf.partial').is_dir()
    assert 'idle_dmf.partial (the interrupted recording, incomplete)' in line, line
    again = Run('vehicle-tests', '--out', str(out))
    again.wait_line('[1/4] idle_dmf')
    again.wait_for(lambda: not (out / 'idle_dmf.partial').exists(), 'the stale partial removed')
    again.signal(signal.SIGTERM)
    code, err = again.finish()
    assert_interrupted(code, err, signal.SIGTERM)


def test_an_interrupted_csv_is_not_left_under_its_name(tmp_path, monkeypatch):
    """An interrupt while sweep.csv is written leaves no file looking complete and keeps the
    old one (the temporary is removed)."""
    spec = sweep.Spec(os.path.join(CONFIG, 'sweeps', 'rl_study.yaml'))
    path = tmp_path / 'sweep.csv'
    path.write_text('old\n')
    results = [dict({r: 1.0 for r in sweep.RESPONSES}, error='') for _ in spec.cases]
    rows = []

    class Writer:
        def __init__(self, fh, **kw):
            self.fh = fh

        def writerow(self, row):
            rows.append(row)
            self.fh.write(','.join(map(str, row)) + '\n')
            if len(rows) == 3:
                raise KeyboardInterrupt
    monkeypatch.setattr(sweep.csv, 'writer', Writer)
    with pytest.raises(KeyboardInterrupt):
        sweep.write_csv(str(path), spec, results)
    assert path.read_text() == 'old\n'
    assert os.listdir(tmp_path) == ['sweep.csv']


def test_a_signal_inside_a_set_of_files_waits_for_its_end(tmp_path):
    """calibrate renames its chains and CSVs as one set: a signal during it acts after."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        outputs.handle_signals()
        written = []
        with pytest.raises(KeyboardInterrupt):
            with outputs.signals_deferred():
                for name in ('a.yaml', 'b.yaml'):
                    with outputs.atomic_open(str(tmp_path / name), 'w') as fh:
                        fh.write('x\n')
                    written.append(name)
                    signal.raise_signal(signal.SIGTERM)
        assert written == ['a.yaml', 'b.yaml']
        assert sorted(os.listdir(tmp_path)) == ['a.yaml', 'b.yaml']
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def test_run_cases_progress_has_an_estimate():
    lines = []
    sweep.run_cases(lambda c: c, list(range(5)), workers=1, progress=lines.append)
    assert len(lines) == 5
    assert all(', about ' in ln and ln.endswith(' left)') for ln in lines[:-1]), lines
    assert lines[-1].startswith('[5/5]') and 'left' not in lines[-1]


def test_out_under_a_file_names_the_path_given(tmp_path, capsys):
    afile = tmp_path / 'afile'
    afile.write_text('')
    assert cli.main(['study', '--out', f'{afile}/sub', '--no-plots']) == 2
    err = capsys.readouterr().err.strip()
    assert err == f'dmf-cpva: error: --out {afile}/sub: {afile} is a file, not a directory', err


def test_out_under_a_file_given_relative_names_it_relative(tmp_path, monkeypatch, capsys):
    """docs/errors.md's line: a relative --out under a file named the file by its absolute
    path (/work/.../runs/afile), not as given (runs/afile)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / 'runs').mkdir()
    (tmp_path / 'runs' / 'afile').write_text('')
    assert cli.main(['simulate', os.path.join(CONFIG, 'idle_dmf.yaml'),
                     '--out', 'runs/afile/o.npz']) == 2
    err = capsys.readouterr().err.strip()
    assert err == 'dmf-cpva: error: --out runs/afile/o.npz: runs/afile is a file, not a ' \
                  'directory', err


def test_study_no_plots_says_it_wrote_no_figures(tmp_path, capsys):
    """study --no-plots said 'wrote ... rl_study.csv and figures' and wrote none."""
    out = tmp_path / 'study'
    assert cli.main(['study', '--out', str(out), '--no-plots', '--workers', '1']) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f'wrote {out}/table4.csv, table5.csv, rl_study.csv', last
    assert not glob.glob(str(out / '*.png'))


@pytest.fixture
def typo_dir(tmp_path):
    """A copy of the shipped chains with one key misspelt in idle_dmf.yaml."""
    import shutil
    d = tmp_path / 'chains'
    d.mkdir()
    for path in glob.glob(os.path.join(CONFIG, '*.yaml')):
        shutil.copy(path, d)
    bad = d / 'idle_dmf.yaml'
    bad.write_text(bad.read_text().replace('\nname:', '\nnmae:', 1).replace('name:', 'nmae:', 1))
    return d


@pytest.mark.parametrize('command', [
    ['simulate', '{d}/idle_dmf.yaml', '--out', '{t}/x.npz'],
    ['modal', '{d}/idle_dmf.yaml'],
    ['study', '--config-dir', '{d}', '--out', '{t}/study', '--no-plots'],
    ['calibrate', '--config-dir', '{d}', '--out', '{t}/cal', '--max-evals', '1'],
    ['report', '--config-dir', '{d}', '--out', '{t}/rep', '--default'],
])
def test_a_typo_in_a_chain_names_its_file(typo_dir, tmp_path, capsys, command):
    """One of the ten chains of a --config-dir with a misspelt key: the line names the file
    read (it said only "unknown top-level key 'nmae'"), and calibrate refuses it before
    fitting (it ran the fit with every trial rejected, then failed)."""
    argv = [a.format(d=typo_dir, t=tmp_path) for a in command]
    code = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    # the file read (a chain whose base: is idle_dmf.yaml carries its keys)
    assert re.match(rf'dmf-cpva: error: {re.escape(str(typo_dir))}/\w+\.yaml: ', err) and \
        "'nmae'" in err, err
    assert not (tmp_path / 'cal').exists() and not (tmp_path / 'x.npz').exists()


def test_simulate_help_shows_the_defaults_and_ranges():
    text = cli.build_parser()._subparsers._group_actions[0].choices['simulate'].format_help()
    flat = ' '.join(text.split())
    assert 'in [300, 7000] (default: profiles.steady.rpm of the config' in flat, flat
    assert "in (0, 3600] (default: the profile's own duration" in flat, flat

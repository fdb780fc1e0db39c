"""dmf-cpva sweep: spec validation, derived keys, and the same numbers on every engine."""
import csv
import math
import os

import numpy as np
import pytest

from dmf_cpva_ros import cli, sweep
from dmf_cpva_ros.config import build_config, read_raw
from dmf_cpva_ros.paper.study import default_config_dir, steady_point
from dmf_cpva_ros.sweep import (
    Spec,
    SweepError,
    apply_values,
    case_raw,
    run_case,
    run_cases,
    run_sweep,
)

CONFIG = os.path.join(default_config_dir(), 'driving_bifilar.yaml')

SMALL = f"""
name: small
config: {CONFIG}
rpm: 1500
duration: 0.8
settle: 0.4
set:
  absorbers[0].target_order: null
parameters:
  absorbers[0].order: [1.9, 2.1]
  dmf.K1: [500.0, 700.0]
responses: [j10_order, attenuation]
"""


def write_spec(tmp_path, text, name='spec.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def read_csv(path):
    with open(path, newline='') as fh:
        return list(csv.reader(fh))


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('sweep')
    spec = write_spec(tmp, SMALL)
    out = {}
    for label, kw in (('w1', dict(workers=1)), ('w2', dict(workers=2))):
        _, _, paths = run_sweep(spec, str(tmp / label), progress=lambda m: None, **kw)
        out[label] = paths
    return tmp, spec, out


def test_grid_cases_and_csv(small):
    tmp, spec, out = small
    rows = read_csv(out['w1'][0])
    assert rows[0][:4] == ['case', 'absorbers[0].order', 'dmf.K1_N_m_rad', 'rpm']
    assert 'j10_order_rad_s2' in rows[0] and 'attenuation_pct' in rows[0]
    assert len(rows) == 1 + 4
    # cartesian product, first key slowest
    assert [(float(r[1]), float(r[2])) for r in rows[1:]] == [
        (1.9, 500.0), (1.9, 700.0), (2.1, 500.0), (2.1, 700.0)]
    assert all(r[-1] == '' for r in rows[1:])          # no failed case
    # PNGs of the chosen responses
    pngs = [p for p in out['w1'] if p.endswith('.png')]
    assert {os.path.basename(p) for p in pngs} == {'j10_order_vs_absorbers_0_order.png',
                                                    'attenuation_vs_absorbers_0_order.png'}
    assert all(os.path.getsize(p) > 5000 for p in pngs)


def test_one_case_is_the_study_steady_point(small):
    """Case 3 (order 2.1, K1 700) against steady_point on the config edited by hand."""
    tmp, spec, out = small
    raw = read_raw(CONFIG)
    del raw['absorbers'][0]['target_order']
    raw['absorbers'][0]['l'] = raw['absorbers'][0]['R'] / 2.1 ** 2
    raw['couplings'][7]['K1'] = 700.0
    assert raw['couplings'][7]['type'] == 'dmf'
    j8o, j8s, j10o, j10s = steady_point(build_config(raw, CONFIG), 1500, duration=0.8,
                                        settle=0.4)
    row = read_csv(out['w1'][0])[4]
    head = read_csv(out['w1'][0])[0]
    assert float(row[head.index('j10_order_rad_s2')]) == j10s
    assert float(row[head.index('j8_overall_rad_s2')]) == j8o
    assert float(row[head.index('attenuation_pct')]) == pytest.approx(100 * (1 - j10s / j8s))


def test_two_workers_give_identical_numbers(small):
    tmp, spec, out = small
    assert read_csv(out['w1'][0]) == read_csv(out['w2'][0])


def test_dask_local_cluster_gives_identical_numbers(small):
    """A Dask LocalCluster: a local scheduler and two worker processes."""
    pytest.importorskip('distributed')
    tmp, spec, out = small
    _, _, paths = run_sweep(spec, str(tmp / 'dask'), dask=True, workers=2, plots=False,
                            progress=lambda m: None)
    assert read_csv(paths[0]) == read_csv(out['w1'][0])


def test_monte_carlo_is_seeded(tmp_path):
    text = f"""
config: {CONFIG}
mode: monte_carlo
samples: 5
seed: 11
parameters:
  dmf.K1: {{normal: [600.0, 30.0]}}
  absorbers[0].mistuning: {{uniform: [0.0, 0.08]}}
"""
    a = Spec(write_spec(tmp_path, text))
    b = Spec(write_spec(tmp_path, text, 'again.yaml'))
    assert a.values == b.values and len(a.values) == 5
    c = Spec(write_spec(tmp_path, text.replace('seed: 11', 'seed: 12'), 'other.yaml'))
    assert c.values != a.values
    assert all(0.0 <= v['absorbers[0].mistuning'] <= 0.08 for v in a.values)


def test_derived_keys_order_and_mistuning():
    raw = read_raw(CONFIG)
    R = raw['absorbers'][0]['R']
    tuned = apply_values(raw, {'absorbers[0].order': 1.8})
    assert tuned['absorbers'][0]['l'] == pytest.approx(R / 1.8 ** 2)
    cfg = build_config(tuned, CONFIG)
    assert cfg.absorbers[0].tuning_order == pytest.approx(1.8, rel=1e-12)
    split = build_config(apply_values(raw, {'absorbers[0].mistuning': 0.1}), CONFIG)
    assert len(split.absorbers) == 2
    n = build_config(raw, CONFIG).absorbers[0].tuning_order
    assert sorted(a.tuning_order for a in split.absorbers) == pytest.approx(
        [n * 0.95, n * 1.05], rel=1e-12)
    assert sum(a.m for a in split.absorbers) == pytest.approx(raw['absorbers'][0]['m'])
    # simple pendulum with its own inertia: the quadratic for l
    simple = read_raw(os.path.join(default_config_dir(), 'driving_simple_inertia.yaml'))
    simple['absorbers'][0].pop('target_order', None)
    cfg = build_config(apply_values(simple, {'absorbers[0].order': 1.5}), CONFIG)
    assert cfg.absorbers[0].tuning_order == pytest.approx(1.5, rel=1e-12)


def test_run_cases_keeps_case_order_with_two_workers():
    assert run_cases(math.sqrt, [4.0, 9.0, 16.0, 25.0], workers=2) == [2.0, 3.0, 4.0, 5.0]


def test_the_pool_gets_a_few_cases_ahead_not_all(monkeypatch):
    """Every case was submitted at once: a Future and a work item each (2.3 KB), 350 MB in
    the parent for a 100000-case grid whose cases hold 120 MB.  Now POOL_AHEAD a worker."""
    from concurrent.futures import ProcessPoolExecutor

    from dmf_cpva_ros import sweep as sweep_mod
    ahead = getattr(sweep_mod, 'POOL_AHEAD', 4)
    real, live, most = ProcessPoolExecutor.submit, set(), [0]

    def submit(self, fn, *args):
        fut = real(self, fn, *args)
        live.add(fut)
        fut.add_done_callback(live.discard)
        most[0] = max(most[0], len(live))
        return fut
    monkeypatch.setattr(ProcessPoolExecutor, 'submit', submit)
    values = [float(k) for k in range(60)]
    assert run_cases(math.sqrt, values, workers=2) == [math.sqrt(v) for v in values]
    assert 2 <= most[0] <= ahead * 2, most


def test_failed_case_is_recorded_not_fatal(tmp_path):
    """A case whose solve aborts (runaway-speed limit below the case's speed) gets NaN and
    the reason in its row; the other cases are unaffected."""
    spec = Spec(write_spec(tmp_path, SMALL))
    base = dict(spec.cases[0]['base'], solver={'max_speed_rpm': 100.0})
    res = run_case(dict(spec.cases[0], base=base))
    assert math.isnan(res['j10_order']) and math.isnan(res['attenuation'])
    assert 'rpm' in res['error'] and res['error'].strip() == res['error']


BAD = [
    ('absorbers[0].X: [1, 2]', r"case 0 \(absorbers\[0\]\.X = 1\): absorbers\[0\]: unknown key "
                               r"'X'"),
    ('foo.bar: [1, 2]', r"foo\.bar: unknown config section 'foo'"),
    ('absorbers[3].R: [0.1]', r'absorbers\[3\]\.R: absorbers has 1 entries; index 3'),
    ('absorbers[0].R: {range: [0.12, 0.10], points: 3}',
     r'parameters\.absorbers\[0\]\.R\.range: \[0\.12, 0\.1\] is empty; expected lo <= hi'),
    ('absorbers[0].R: {range: [0.10, 0.12], points: 0}', r'points: 0; expected an integer >= 1'),
    ('absorbers[0].R: {uniform: [0.10, 0.12]}', r'uniform is for mode monte_carlo'),
    ('absorbers[0].R: [-0.1]', r'absorbers\[0\]\.R: -0\.1 m is out of range; expected > 0 m'),
    ('absorbers[0].R: [0.2]', r'R \+ l = 0\.228 m lies outside the plate'),
    ('dmf.K1: [abc]', r"parameters\.dmf\.K1\.values: 'abc' is not a finite number"),
    ('absorbers[0]..R: [1]', r'malformed'),
    ('rpm: [0]', r'rpm 0; expected >= 300 rpm and <= 7000 rpm'),
]


def test_a_list_as_a_coupling_type_under_set_is_one_line(tmp_path, capsys):
    """set: {couplings[7].type: [shaft]} was a TypeError traceback (an unhashable looked up
    in the config's table of coupling types)."""
    path = write_spec(tmp_path, f'config: {CONFIG}\nset:\n  couplings[7].type: [shaft]\n'
                                'parameters:\n  rpm: [1500]\n')
    assert cli.main(['sweep', path, '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dmf-cpva: error: case 0 (rpm = 1500): couplings[7].type: ['shaft']; "
                   'expected shaft or dmf'], err


@pytest.mark.parametrize('line,match', BAD)
def test_bad_spec_gets_one_clear_line(tmp_path, capsys, line, match):
    path = write_spec(tmp_path, f'config: {CONFIG}\nparameters:\n  {line}\n')
    with pytest.raises(SweepError, match=match):
        Spec(path)
    assert cli.main(['sweep', path, '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('dmf-cpva: error: ')
    assert 'Traceback' not in err[0]


@pytest.mark.parametrize('extra,match', [
    ('responses: [j11_order]', r"unknown response 'j11_order'"),
    ('mode: random', r"mode: 'random'; expected grid or monte_carlo"),
    ('colour: red', r"unknown key 'colour'"),
    ('name: ../../elsewhere', r"name: '\.\./\.\./elsewhere'; expected a plain name"),
    ('name: ..', r"name: '\.\.'; expected a plain name"),
    ('duration: 1.0\nsettle: 2.0', r'settle 2 s leaves nothing of the 1 s run'),
    ('plots:\n  - x: dmf.K2', r"plots\[0\]\.x: 'dmf\.K2' is not a swept parameter"),
    # these three were TypeError tracebacks (iterating an int, an unhashable in a dict)
    ('plots:\n  - {x: dmf.K1, y: 5}', r'plots\[0\]\.y: 5; expected a response or a non-empty'),
    ('responses: [[j10_order]]', r"unknown response \['j10_order'\]"),
    ('responses: [{j10_order: 1}]', r"unknown response \{'j10_order': 1\}"),
    ('plots:\n  - {x: dmf.K1, y: []}', r'plots\[0\]\.y: \[\]; expected a response'),
    ('name: [a]', r"name: \['a'\]; expected a plain name"),        # was out/sweeps/['a']
    # was 'responses: expected a list' of a list
    ('responses: []', r'responses: \[\]; expected a non-empty list of j8_overall, j8_order, '),
])
def test_bad_spec_top_level(tmp_path, extra, match):
    path = write_spec(tmp_path, f'config: {CONFIG}\nparameters:\n  dmf.K1: [600]\n{extra}\n')
    with pytest.raises(SweepError, match=match):
        Spec(path)


def test_cli_workers_flag_is_checked(tmp_path, capsys):
    path = write_spec(tmp_path, SMALL)
    assert cli.main(['sweep', path, '--out', str(tmp_path / 'o'), '--workers', '0']) == 2
    assert '--workers 0: expected >= 1' in capsys.readouterr().err


def test_example_specs_validate():
    here = os.path.join(default_config_dir(), 'sweeps')
    rl = Spec(os.path.join(here, 'rl_study.yaml'))
    assert len(rl.cases) == 12
    r_sum = [ab['R'] + ab['l'] for ab in (case_raw(c)['absorbers'][0] for c in rl.cases)]
    assert min(r_sum) == pytest.approx(0.132) and max(r_sum) == pytest.approx(0.154)
    assert len(Spec(os.path.join(here, 'mistuning_mc.yaml')).cases) == 24


@pytest.mark.parametrize('text,match', [
    (f'config: {CONFIG}\nparamters:\n  dmf.K1: [600]\n',
     r"unknown key 'paramters'; expected one of .*; did you mean parameters\?$"),
    (f'config: {CONFIG}\nparameters:\n  absorber[0].R: [0.11]\n',
     r"unknown config section 'absorber'; .*; did you mean absorbers\?$"),
    (f'config: {CONFIG}\nparameters:\n  absorbers[0].Rr: [0.11]\n',
     r"absorbers\[0\]: unknown key 'Rr'; .*; did you mean R\?$"),
    # with plots of the key it meant: the plot's x "is not a swept parameter; did you mean
    # absorbers[0].Rr?" was said first
    (f'config: {CONFIG}\nparameters:\n  absorbers[0].Rr: [0.11]\nplots:\n  - x: '
     f'absorbers[0].R\n', r"absorbers\[0\]: unknown key 'Rr'; .*; did you mean R\?$"),
    (f'config: {CONFIG}\nparameters:\n  dmf.K1: {{rnage: [500, 700], points: 3}}\n',
     r'got points, rnage; did you mean range\?$'),
    (f'config: {CONFIG}\nparameters:\n  dmf.K1: [600]\nresponses: [j10_ordr]\n',
     r"unknown response 'j10_ordr'; .*; did you mean j10_order\?$"),
    # these three named no nearest key (the config lists its own keys only), and the plot's
    # message ended in a doubled brace
    (f'config: {CONFIG}\nparameters:\n  absorbers[0].mistunning: [0.01]\n',
     r"absorbers\[0\]\.mistunning: unknown key 'mistunning'; .* or the derived order and "
     r"mistuning; did you mean mistuning\?$"),
    (f'config: {CONFIG}\nparameters:\n  Rpm: [1500]\n',
     r'Rpm: unknown key; .*did you mean rpm\?$'),
    (f'config: {CONFIG}\nparameters:\n  dmf.K1: [600]\nplots:\n  - x: dmf.K1\n'
     '    groop: dmf.K1\n',
     r"plots\[0\]: expected \{x: KEY, y: \[RESPONSE, \.\.\.\], group: KEY\}; unknown key 'groop'; "
     r"did you mean group\?$"),
])
def test_typo_names_the_nearest_valid_key(tmp_path, text, match):
    with pytest.raises(SweepError, match=match):
        Spec(write_spec(tmp_path, text))


def test_null_under_set_with_a_typo_is_refused(tmp_path):
    """``null`` removes a key; a mistyped one removed nothing and the sweep ran with the
    check the user meant to lift (or the setting meant to be reset) still there."""
    text = (f'config: {CONFIG}\nset:\n  absorbers[0].target_ordr: null\nparameters:\n'
            '  dmf.K1: [600]\n')
    with pytest.raises(SweepError, match=r"absorbers\[0\]\.target_ordr: unknown key "
                                         r"'target_ordr'; .*did you mean target_order\?$"):
        Spec(write_spec(tmp_path, text))
    # the right key, and a valid key the config does not set, are fine
    ok = text.replace('target_ordr', 'target_order') + 'duration: 0.5\nsettle: 0.2\n'
    assert len(Spec(write_spec(tmp_path, ok, 'ok.yaml')).cases) == 1
    assert len(Spec(write_spec(tmp_path, ok.replace('target_order', 'pin_friction'),
                               'ok2.yaml')).cases) == 1


# ---------------------------------------------------------------------------------------------
# a sweep that stops early keeps what it finished
# ---------------------------------------------------------------------------------------------
LONG = f"""
name: long
config: {CONFIG}
rpm: 1500
duration: 12.0
settle: 1.0
set:
  absorbers[0].target_order: null
parameters:
  dmf.K1: {{range: [500, 700], points: 40}}
"""


def _children(pid):
    import psutil
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _all_gone(procs, timeout=60.0):
    import psutil
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    return [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]


def _own_group():
    """preexec_fn: Ctrl-C's default disposition, and a process group of its own, as a
    terminal's foreground job has (a Ctrl-C reaches every process of the group)."""
    from procs import ctrl_c_default
    ctrl_c_default()
    os.setpgrp()


def _sweep_proc(tmp_path, *flags):
    from procs import Node
    spec = write_spec(tmp_path, LONG)
    out = tmp_path / 'out'
    node = Node('dmf-cpva', ['sweep', spec, '--out', str(out), '--no-plots', *flags],
                dict(os.environ), preexec_fn=_own_group)
    return node, out


def _partial_rows(out):
    assert not (out / 'sweep.csv').exists()
    rows = read_csv(out / 'sweep.partial.csv')
    head, body = rows[0], rows[1:]
    assert head[:3] == ['case', 'dmf.K1_N_m_rad', 'rpm']
    cases = [int(r[0]) for r in body]
    assert cases == sorted(cases) and 3 <= len(cases) < 40     # finished ones, in case order
    assert all(math.isfinite(float(r[head.index('j10_order_rad_s2')])) for r in body)
    return body


@pytest.mark.parametrize('sig,flags', [('SIGINT', ['--workers', '2']),
                                       ('SIGTERM', ['--workers', '2']),
                                       ('SIGINT', ['--workers', '1']),
                                       ('SIGTERM', ['--dask', '--workers', '2']),
                                       ('SIGINT', ['--dask', '--workers', '2'])])
def test_interrupted_sweep_keeps_the_finished_cases(tmp_path, sig, flags):
    """Ctrl-C (to the whole process group, as a terminal sends it) / SIGTERM (to the
    command) after three cases: one line naming sweep.partial.csv (the finished cases, in
    case order), 128 + signal, no worker process left."""
    import signal
    if '--dask' in flags:
        pytest.importorskip('distributed')
    node, out = _sweep_proc(tmp_path, *flags)
    node.wait_line('[ 3/40]', timeout=240)
    kids = _children(node.popen.pid)
    if sig == 'SIGINT':
        os.killpg(node.popen.pid, signal.SIGINT)
    else:
        node.signal(signal.SIGTERM)
    code, text = node.finish(timeout=180)   # a pool's teardown, loaded machine
    assert code == 128 + getattr(signal, sig), text[-2000:]
    tail = [ln for ln in text.splitlines() if not ln.startswith('[')]
    assert tail[-1] == (f'dmf-cpva: interrupted ({sig}); kept: '
                        f'{out / "sweep.partial.csv"}'), text[-2000:]
    # one line: a Ctrl-C reached each LocalCluster worker too, which printed "interrupted
    # (SIGINT); no output was complete yet: none written" before it
    assert [ln for ln in tail if ln.startswith('dmf-cpva:')] == tail[-1:], text[-2000:]
    assert 'Traceback' not in text and 'ERROR' not in text, text[-2000:]
    assert not _all_gone(kids)
    _partial_rows(out)


def test_a_killed_worker_ends_the_sweep_with_one_line_and_the_finished_cases(tmp_path):
    """A worker killed (the out-of-memory killer's SIGKILL) breaks the pool: one line naming
    it and the partial file, exit 2, not a BrokenProcessPool traceback and nothing kept."""
    import signal
    node, out = _sweep_proc(tmp_path, '--workers', '2')
    node.wait_line('[ 3/40]', timeout=240)
    kids = _children(node.popen.pid)
    workers = [k for k in kids if 'resource_tracker' not in ' '.join(k.cmdline())]
    assert workers, kids
    victim = workers[-1]
    victim.send_signal(signal.SIGKILL)
    code, text = node.finish(timeout=180)   # a pool's teardown, loaded machine
    assert code == 2, text[-2000:]
    last = text.strip().splitlines()[-1]
    assert last.startswith(f'dmf-cpva: error: a worker process ended abruptly (pid '
                           f'{victim.pid} by SIGKILL: out of memory?'), text[-2000:]
    assert last.endswith(f'finished case(s) are in {out / "sweep.partial.csv"}')
    assert 'Traceback' not in text
    assert not _all_gone(kids)
    _partial_rows(out)


def test_unexpected_error_in_one_case_is_its_row(tmp_path, monkeypatch):
    """Any exception of one case (not only the package's own errors) fails that case, in its
    row, on the pool too; the other cases are written; a complete run removes an earlier
    run's partial file."""
    from dmf_cpva_ros.paper import study
    real = study.steady_point

    def flaky(cfg, rpm, **kw):
        if cfg.couplings[7].params['K1'] == 700.0:
            raise ZeroDivisionError('float division by zero\n  in a helper')
        return real(cfg, rpm, **kw)
    monkeypatch.setattr(study, 'steady_point', flaky)
    spec = write_spec(tmp_path, SMALL)
    (tmp_path / 'o').mkdir()
    (tmp_path / 'o' / 'sweep.partial.csv').write_text('old\n')
    _, results, paths = run_sweep(spec, str(tmp_path / 'o'), workers=2, plots=False,
                                  progress=lambda m: None)
    rows = read_csv(paths[0])
    assert [r[-1] for r in rows[1:]] == [
        '', 'unexpected ZeroDivisionError: float division by zero in a helper'] * 2
    assert all(math.isfinite(float(r[rows[0].index('j10_order_rad_s2')])) for r in rows[1::2])
    assert not (tmp_path / 'o' / 'sweep.partial.csv').exists()


def _interrupt_after(monkeypatch, n):
    """steady_point that raises KeyboardInterrupt (a Ctrl-C) on its call n + 1; the calls
    made are counted in the returned list."""
    from dmf_cpva_ros.paper import study
    real, calls = study.steady_point, []

    def counted(cfg, rpm, **kw):
        calls.append(cfg.couplings[7].params['K1'])
        if len(calls) == n + 1:
            raise KeyboardInterrupt
        return real(cfg, rpm, **kw)
    monkeypatch.setattr(study, 'steady_point', counted)
    return calls


def _interrupted_run(monkeypatch, spec, out, n):
    """A sweep of ``spec`` into ``out`` interrupted (Ctrl-C) after n cases, its partial file
    kept; steady_point is itself again afterwards."""
    _interrupt_after(monkeypatch, n)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, str(out), workers=1, plots=False, progress=lambda m: None)
    monkeypatch.undo()


def test_resume_runs_only_the_missing_cases_and_writes_the_whole_csv(small, tmp_path,
                                                                      monkeypatch):
    """An interrupted run (two of four cases done) resumed: the two others run, the CSV is
    the uninterrupted run's byte for byte, the partial file and its id are gone."""
    _, spec, ref = small
    out = tmp_path / 'o'
    calls = _interrupt_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, str(out), workers=1, plots=False, progress=lambda m: None)
    assert [r[0] for r in read_csv(out / 'sweep.partial.csv')[1:]] == ['0', '1']
    assert (out / 'sweep.partial.id').exists() and not (out / 'sweep.csv').exists()
    calls.clear()
    lines = []
    _, results, paths = run_sweep(spec, str(out), workers=1, plots=False,
                                  progress=lines.append, resume=True)
    assert len(calls) == 2                                  # cases 2 and 3 only
    assert lines[1] == f'--resume: 2 of 4 cases from {out / "sweep.partial.csv"}; 2 to run'
    with open(paths[0]) as a, open(ref['w1'][0]) as b:
        assert a.read() == b.read()
    assert not (out / 'sweep.partial.csv').exists() and not (out / 'sweep.partial.id').exists()
    # a run without --resume beside a partial file says it replaces it (an interrupt of it
    # wrote its few cases over the file's many, without a word)
    monkeypatch.undo()
    _interrupted_run(monkeypatch, spec, out, 2)
    lines.clear()
    run_sweep(spec, str(out), workers=1, plots=False, progress=lines.append)
    assert lines[1] == (f'note: {out / "sweep.partial.csv"} holds the finished cases of an '
                        'interrupted run; this run runs every case and replaces it (--resume '
                        'runs only the others)')
    calls = _interrupt_after(monkeypatch, 99)
    # a resumed run with nothing left to run writes the CSV of the partial file alone
    calls.clear()
    with open(paths[0]) as fh:
        (out / 'sweep.partial.csv').write_text(fh.read())
    run_sweep(spec, str(out), workers=1, plots=False, progress=lambda m: None, resume=True)
    assert calls == []
    with open(paths[0]) as a, open(ref['w1'][0]) as b:
        assert a.read() == b.read()


def test_resume_refuses_a_partial_file_that_is_not_this_specs(small, tmp_path, capsys,
                                                              monkeypatch):
    """--resume without a partial file, with one of a changed spec (its id, or without the
    id its values), or with a damaged row: one line naming it, exit 2, the file kept."""
    _, spec, _ = small
    out = tmp_path / 'o'

    def resume(path=spec):
        code = cli.main(['sweep', path, '--out', str(out), '--no-plots', '--resume'])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1, err
        return err[0]
    assert 'no sweep.partial.csv in' in resume()
    _interrupted_run(monkeypatch, spec, out, 2)
    partial = (out / 'sweep.partial.csv').read_text()
    changed = write_spec(tmp_path, SMALL.replace('dmf.K1: [500.0, 700.0]',
                                                 'dmf.K1: [500.0, 600.0]'), 'changed.yaml')
    assert 'another version of' in resume(changed)
    # computed by other numerics (the package updated or edited since): refused
    ident = (out / 'sweep.partial.id').read_text()
    assert ident.splitlines()[2] == f'code {sweep.code_identity()}'
    monkeypatch.setattr(sweep, 'code_identity', lambda: '0' * 64)
    assert 'computed by another version of the package' in resume()
    monkeypatch.undo()
    (out / 'sweep.partial.id').unlink()                 # an older partial file: no id
    err = resume(changed)
    assert 'case 1: dmf.K1_N_m_rad is 700.0 there and 600.0 in the spec' in err, err
    (out / 'sweep.partial.csv').write_text(partial.replace(',', ';', 3))
    assert 'its columns' in resume()
    lines = partial.splitlines()
    (out / 'sweep.partial.csv').write_text('\n'.join(lines[:2] + [lines[2][:-9]]) + '\n')
    assert 'line 3: ' in resume()
    assert (out / 'sweep.partial.csv').exists() and not (out / 'sweep.csv').exists()


def test_resume_survives_an_edit_of_what_only_draws_the_results(small, tmp_path, monkeypatch):
    """name, responses, plots and comments change no number of sweep.csv: a partial file
    stays resumable across their edit (a plot's typo fixed after an interrupt had refused the
    resume as another version of the spec); a duration does not."""
    _, spec, ref = small
    out = tmp_path / 'o'
    _interrupted_run(monkeypatch, spec, out, 2)
    edited = write_spec(tmp_path, '# comment\n' + SMALL.replace('name: small', 'name: other')
                        .replace('responses: [j10_order, attenuation]',
                                 'responses: [j8_order]\nplots:\n  - x: dmf.K1'), 'e.yaml')
    longer = write_spec(tmp_path, SMALL.replace('duration: 0.8', 'duration: 0.9'), 'l.yaml')
    with pytest.raises(SweepError, match='another version of'):
        run_sweep(longer, str(out), workers=1, plots=False, progress=lambda m: None,
                  resume=True)
    calls = _interrupt_after(monkeypatch, 2)
    _, _, paths = run_sweep(edited, str(out), workers=1, progress=lambda m: None, resume=True)
    assert len(calls) == 2
    with open(paths[0]) as a, open(ref['w1'][0]) as b:
        assert a.read() == b.read()
    assert [os.path.basename(p) for p in paths[1:]] == ['j8_order_vs_dmf_K1.png']


def test_an_interrupt_while_sweep_csv_is_written_keeps_every_case(small, tmp_path, capsys,
                                                                   monkeypatch):
    """Every case finished, the interrupt while sweep.csv is written (100000 rows: a second):
    the cases had been lost with it (the partial file only holds what an interrupted run
    finished); now they are in sweep.partial.csv, and --resume runs none.  A resumed run
    interrupted before a new case finished names the partial file it leaves as it was (it
    said nothing was kept)."""
    from dmf_cpva_ros import sweep as sweep_mod
    _, spec, ref = small
    out = tmp_path / 'o'
    real = sweep_mod.write_csv

    def cut(path, *a, **kw):
        if os.path.basename(path) == 'sweep.csv':
            raise KeyboardInterrupt
        return real(path, *a, **kw)
    monkeypatch.setattr(sweep_mod, 'write_csv', cut)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, str(out), workers=1, plots=False, progress=lambda m: None)
    monkeypatch.undo()
    assert [r[0] for r in read_csv(out / 'sweep.partial.csv')[1:]] == ['0', '1', '2', '3']
    calls = _interrupt_after(monkeypatch, 0)
    run_sweep(spec, str(out), workers=1, plots=False, progress=lambda m: None, resume=True)
    assert calls == []
    with open(out / 'sweep.csv') as a, open(ref['w1'][0]) as b:
        assert a.read() == b.read()
    # a resume cut before its first case: the earlier cases are named as kept
    monkeypatch.undo()
    _interrupted_run(monkeypatch, spec, out, 2)
    before = (out / 'sweep.partial.csv').read_bytes()
    _interrupt_after(monkeypatch, 0)
    code = cli.main(['sweep', spec, '--out', str(out), '--no-plots', '--resume'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130, err
    assert err[-1] == f'dmf-cpva: interrupted (SIGINT); kept: {out / "sweep.partial.csv"}'
    assert (out / 'sweep.partial.csv').read_bytes() == before


def test_resume_refuses_a_partial_file_whose_numbers_were_edited(small, tmp_path, capsys,
                                                                  monkeypatch):
    """A number of sweep.partial.csv changed since the run wrote it (a hand edit, a damaged
    byte) had gone into sweep.csv as if computed: the id holds the file's sha256 too."""
    _, spec, ref = small
    out = tmp_path / 'o'
    _interrupted_run(monkeypatch, spec, out, 2)
    partial = out / 'sweep.partial.csv'
    text = partial.read_text()
    lines = text.splitlines()
    cells = lines[1].split(',')
    cells[4] = repr(float(cells[4]) * 1.5)
    partial.write_text('\n'.join([lines[0], ','.join(cells)] + lines[2:]) + '\n')
    code = cli.main(['sweep', spec, '--out', str(out), '--no-plots', '--resume'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert 'it changed since the interrupted run wrote it' in err[0], err
    assert partial.exists() and not (out / 'sweep.csv').exists()
    partial.write_text(text)
    ident = (out / 'sweep.partial.id').read_bytes()
    (out / 'sweep.partial.id').write_bytes(b'\xff\xfe' + ident)   # a damaged id: a traceback
    code = cli.main(['sweep', spec, '--out', str(out), '--no-plots', '--resume'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and 'sweep.partial.id: damaged (not text)' in err[0], err
    (out / 'sweep.partial.id').write_bytes(ident)      # as written: resumed
    assert cli.main(['sweep', spec, '--out', str(out), '--no-plots', '--resume']) == 0
    with open(out / 'sweep.csv') as a, open(ref['w1'][0]) as b:
        assert a.read() == b.read()


def test_resume_refuses_a_partial_file_of_an_edited_base_config_or_spec(tmp_path, capsys,
                                                                         monkeypatch):
    """The id covers the configs of the base: chain (driving_bifilar.yaml's K of the vehicle
    shaft is in driving_dmf.yaml), and is that of the spec as loaded, not as it is when the
    run is interrupted (an edit meanwhile had made the new spec's id, and its resume
    mixed the two)."""
    import shutil
    cfg_dir = tmp_path / 'config'
    shutil.copytree(default_config_dir(), cfg_dir)
    spec = write_spec(tmp_path, SMALL.replace(CONFIG, str(cfg_dir / 'driving_bifilar.yaml')))
    out = tmp_path / 'o'

    def resume():
        code = cli.main(['sweep', spec, '--out', str(out), '--no-plots', '--resume'])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1, err
        assert 'another version of' in err[0], err
    _interrupted_run(monkeypatch, spec, out, 2)
    base = cfg_dir / 'driving_dmf.yaml'
    text = base.read_text()
    assert 'K: 200.0, c: 2.0' in text
    base.write_text(text.replace('K: 200.0, c: 2.0', 'K: 50.0, c: 2.0'))
    resume()
    base.write_text(text)
    # the spec edited while the run went on: the partial file is the loaded spec's
    loaded = Spec(spec)
    with open(spec) as fh:
        edited = fh.read().replace('duration: 0.8', 'duration: 0.7')
    with open(spec, 'w') as fh:
        fh.write(edited)
    _interrupt_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(loaded, str(out), workers=1, plots=False, progress=lambda m: None)
    monkeypatch.undo()
    resume()
    assert (out / 'sweep.partial.csv').exists() and not (out / 'sweep.csv').exists()


@pytest.mark.parametrize('address,match', [
    ('tcp://:8786', r'a host and a port 1-65535'),                # no host: waited 30 s
    ('tcp://127.0.0.1:99999', r'a host and a port 1-65535'),      # was a ValueError traceback
    ('http://127.0.0.1:8786', r"scheme 'http'; expected"),         # "what answered is not ..."
    ('tcp://127.0.0.1:8786/status', r'nothing after the port'),
    ('127.0.0.1', r'a host and a port'),
    ('tcp://host:abc', r'a host and a port'),
])
def test_malformed_scheduler_address_is_refused_before_connecting(tmp_path, capsys, monkeypatch,
                                                                   address, match):
    """Refused in one line before any connection is tried (a host-less address waited 30 s
    for one).  Connections are recorded, not timed: under 10 s of wall, as this asserted,
    raced a loaded machine's first import of the sweep's modules."""
    import re
    import socket
    tried = []

    def no_connection(*args, **kw):
        tried.append(args)
        raise OSError('the test allows no connection')
    monkeypatch.setattr(sweep, '_connect', no_connection)
    monkeypatch.setattr(socket, 'create_connection', no_connection)
    path = write_spec(tmp_path, SMALL)
    assert cli.main(['sweep', path, '--out', str(tmp_path / 'o'), '--scheduler', address]) == 2
    assert tried == []                             # no connection tried
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f'dmf-cpva: error: --scheduler {address}: ')
    assert re.search(match, err[0]), err[0]


def test_workers_with_a_scheduler_is_refused_not_ignored(tmp_path, capsys):
    """The cluster's workers run the cases: --workers beside --scheduler would be ignored."""
    path = write_spec(tmp_path, SMALL)
    out = tmp_path / 'o'
    assert cli.main(['sweep', path, '--out', str(out), '--workers', '2',
                     '--scheduler', 'tcp://127.0.0.1:8786']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('dmf-cpva: error: --workers 2 with --scheduler')
    assert 'drop --workers' in err[0]
    assert not out.exists()                         # refused before anything was written


def test_running_scheduler_gives_identical_numbers(small):
    """--scheduler ADDRESS of a running scheduler (here a LocalCluster's, one worker)."""
    distributed = pytest.importorskip('distributed')
    import logging
    tmp, spec, out = small
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None,
                                  silence_logs=logging.CRITICAL) as cluster:
        _, _, paths = run_sweep(spec, str(tmp / 'sched'), scheduler=cluster.scheduler_address,
                                plots=False, progress=lambda m: None)
    assert read_csv(paths[0]) == read_csv(out['w1'][0])


def test_a_big_grid_is_counted_before_its_cases_are_checked(tmp_path, monkeypatch):
    """Checking every case's config takes ~0.4 ms a case (40 s for 100000): the count is
    said first, not after a silence."""
    from dmf_cpva_ros import sweep
    said = []
    real = Spec._case

    def case(self, index, values):
        assert said, 'a case was checked before the count was said'
        return real(self, index, values)
    monkeypatch.setattr(Spec, '_case', case)
    text = (f'config: {CONFIG}\nparameters:\n  dmf.K1: {{range: [500, 700], points: 100}}\n'
            f'  dmf.c: {{range: [0.5, 1.5], points: {sweep.CHECK_NOTICE // 100}}}\n')
    spec = Spec(write_spec(tmp_path, text), progress=said.append)
    assert len(spec.cases) == sweep.CHECK_NOTICE
    assert said == [f'sweep spec: {sweep.CHECK_NOTICE} cases; checking the config of each '
                    'before the first one runs ...']


def test_estimates_leave_out_the_first_compilation(monkeypatch):
    """A first run compiles the integrator (half a minute) in ``warm``; the time left
    estimated after the first case is the cases' rate, not 'about 16 h left' for 2000 cases
    of 30 ms."""
    from dmf_cpva_ros import sweep
    clock = [0.0]
    monkeypatch.setattr(sweep.time, 'perf_counter', lambda: clock[0])

    built = []

    def compile_once():
        if not built:
            clock[0] += 30.0
            built.append(True)

    def fn(x):
        compile_once()              # a case compiles what warm did not
        clock[0] += 1.0
        return x
    warm = compile_once
    lines = []
    assert run_cases(fn, [1, 2, 3], workers=1, progress=lines.append, warm=warm) == [1, 2, 3]
    assert lines[0] == '[1/3] case 0 (1.0 s since the start, about 2 s left)'


def test_monte_carlo_draws_of_a_parameter_are_its_own(tmp_path):
    """A parameter's draws depend on the seed and its key only: adding a parameter before
    it, or reordering, leaves them; 8 samples extend the 5 (the first 5 cases are those)."""
    def spec(params, samples=5, name='s.yaml'):
        text = (f'config: {CONFIG}\nmode: monte_carlo\nsamples: {samples}\nseed: 3\n'
                'parameters:\n' + ''.join(f'  {p}\n' for p in params))
        return Spec(write_spec(tmp_path, text, name)).values
    k1 = 'dmf.K1: {normal: [600.0, 30.0]}'
    mis = 'absorbers[0].mistuning: {uniform: [0.0, 0.08]}'
    rpm = 'rpm: [1500, 2000, 2500]'
    base = spec([k1, mis])
    assert [v['dmf.K1'] for v in spec([mis, k1], name='r.yaml')] == [v['dmf.K1'] for v in base]
    more = spec([rpm, k1, mis], name='m.yaml')
    assert [(v['dmf.K1'], v['absorbers[0].mistuning']) for v in more] == [
        (v['dmf.K1'], v['absorbers[0].mistuning']) for v in base]
    assert spec([k1, mis, rpm], samples=8, name='e.yaml')[:5] == more


def test_lognormal_draws_are_positive_around_the_median(tmp_path):
    """{lognormal: [median, sd of ln]}: a scatter that cannot draw a negative stiffness
    (a normal of a wide sd can, and the config then refuses the whole sweep)."""
    text = (f'config: {CONFIG}\nmode: monte_carlo\nsamples: 400\nseed: 1\nparameters:\n'
            '  dmf.K1: {lognormal: [600.0, 0.05]}\n')
    k1 = np.array([v['dmf.K1'] for v in Spec(write_spec(tmp_path, text)).values])
    assert (k1 > 0).all()
    assert np.median(k1) == pytest.approx(600.0, rel=0.02)
    assert np.std(np.log(k1)) == pytest.approx(0.05, rel=0.15)
    for bad, match in (('[0.0, 0.05]', r'lognormal: median 0; expected > 0'),
                       ('[600.0, -0.1]', r'lognormal: standard deviation -0\.1 < 0')):
        with pytest.raises(SweepError, match=match):
            Spec(write_spec(tmp_path, text.replace('[600.0, 0.05]', bad), 'bad.yaml'))
    grid = text.replace('mode: monte_carlo\nsamples: 400\n', '')
    with pytest.raises(SweepError, match=r'lognormal is for mode monte_carlo'):
        Spec(write_spec(tmp_path, grid, 'grid.yaml'))


def test_csv_reads_with_pandas_units_in_the_header(small, tmp_path):
    """sweep.csv as the project's other CSVs: units in the column names, the swept keys'
    from the config schema; numbers parse as numbers; the same spec writes the same file."""
    pd = pytest.importorskip('pandas')
    tmp, spec, out = small
    frame = pd.read_csv(out['w1'][0], keep_default_na=False)
    assert list(frame.columns) == [
        'case', 'absorbers[0].order', 'dmf.K1_N_m_rad', 'rpm', 'j8_overall_rad_s2',
        'j8_order_rad_s2', 'j10_overall_rad_s2', 'j10_order_rad_s2', 'attenuation_pct',
        'error']
    assert frame['dmf.K1_N_m_rad'].tolist() == [500.0, 700.0, 500.0, 700.0]
    assert frame['j10_order_rad_s2'].dtype.kind == 'f' and (frame['error'] == '').all()
    text = (f'config: {CONFIG}\nparameters:\n  absorbers[0].m: [1.2]\n  inertias[8].J: [0.1]\n'
            '  engine.cycle.p_intake: [1.0e5]\n  rpm: [1500]\n')
    from dmf_cpva_ros.sweep import csv_header
    s = Spec(write_spec(tmp_path, text))
    assert csv_header(s)[1:5] == ['absorbers[0].m_kg', 'inertias[8].J_kg_m2',
                                  'engine.cycle.p_intake_Pa', 'rpm']


def test_default_plots_show_each_monte_carlo_parameter_and_no_zigzag(tmp_path, monkeypatch):
    """Monte Carlo: every parameter moves in every case, so the default plots are each
    response against each parameter (mistuning_mc's attenuation is driven by the mistuning,
    the second key, which had no plot); a grid's lines join one value per x only."""
    import matplotlib.axes

    from dmf_cpva_ros.sweep import write_plots
    text = (f'config: {CONFIG}\nmode: monte_carlo\nsamples: 3\nparameters:\n'
            '  dmf.K1: {normal: [600.0, 30.0]}\n  absorbers[0].mistuning: {uniform: [0, 0.08]}\n'
            'responses: [attenuation]\n')
    mc = Spec(write_spec(tmp_path, text))
    assert [(p['x'], p['y']) for p in mc.plots] == [('dmf.K1', ['attenuation']),
                                                    ('absorbers[0].mistuning', ['attenuation'])]
    styles = []
    real = matplotlib.axes.Axes.plot
    monkeypatch.setattr(matplotlib.axes.Axes, 'plot',
                        lambda self, x, y, fmt, **kw: styles.append(fmt) or real(self, x, y, fmt,
                                                                                **kw))
    fake = [{'attenuation': 90.0 + k, 'j10_order': 1.0} for k in range(12)]
    paths = write_plots(str(tmp_path), mc, fake[:3])
    assert [os.path.basename(p) for p in paths] == [
        'attenuation_vs_dmf_K1.png', 'attenuation_vs_absorbers_0_mistuning.png']
    assert styles == ['.', '.']
    grid = (f'config: {CONFIG}\nparameters:\n  dmf.K1: [500, 600]\n  dmf.c: [0.5, 1.0]\n'
            '  dmf.k_h: [0.0, 0.1, 0.2]\nresponses: [attenuation]\n')
    g3 = Spec(write_spec(tmp_path, grid, 'g3.yaml'))
    styles.clear()
    write_plots(str(tmp_path), g3, fake)           # K1 by c: k_h varies within each line
    assert styles == ['.', '.']
    g2 = Spec(write_spec(tmp_path, grid.replace('  dmf.k_h: [0.0, 0.1, 0.2]\n', ''), 'g2.yaml'))
    styles.clear()
    write_plots(str(tmp_path), g2, fake[:4])
    assert styles == ['o-', 'o-']


def test_csv_is_utf8_in_an_ascii_locale(tmp_path):
    """A case's error text is any exception's (a path with a non-ASCII name): in a C locale
    without UTF-8 mode sweep.csv had been a UnicodeEncodeError (a traceback, no CSV)."""
    import subprocess
    import sys
    spec = write_spec(tmp_path, SMALL)
    code = ('import sys\nfrom dmf_cpva_ros.sweep import Spec, write_csv, RESPONSES\n'
            'spec = Spec(sys.argv[1])\n'
            "res = [dict({r: float('nan') for r in RESPONSES}, error='/home/j\\u00fcrgen: x')"
            ' for _ in spec.cases]\nwrite_csv(sys.argv[2], spec, res)\n')
    env = dict(os.environ, LC_ALL='C', PYTHONUTF8='0')
    out = tmp_path / 'sweep.csv'
    proc = subprocess.run([sys.executable, '-c', code, spec, str(out)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(out, encoding='utf-8') as fh:
        assert fh.read().splitlines()[1].endswith(',/home/j\u00fcrgen: x')


def test_a_group_of_many_values_is_a_colour_scale_not_a_legend(tmp_path, monkeypatch):
    """A Monte Carlo plot grouped by a drawn parameter has one group per case: its legend of
    one entry a case covered the plot (and matplotlib warned on stderr that the layout
    failed); more than LEGEND_GROUPS groups get a colour bar of the group key instead.  A few
    groups keep their legend."""
    import warnings

    from dmf_cpva_ros import sweep as sweep_mod
    figures = []
    real = sweep_mod.savefig
    monkeypatch.setattr(sweep_mod, 'savefig',
                        lambda fig, path, **kw: figures.append(fig) or real(fig, path, **kw))
    text = (f'config: {CONFIG}\nmode: monte_carlo\nsamples: 40\nparameters:\n'
            '  dmf.K1: {normal: [600.0, 30.0]}\n  dmf.c: {lognormal: [1.0, 0.2]}\n'
            'responses: [attenuation]\nplots:\n  - x: dmf.K1\n    group: dmf.c\n')
    mc = Spec(write_spec(tmp_path, text))
    fake = [{'attenuation': 90.0 + k} for k in range(40)]
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        sweep_mod.write_plots(str(tmp_path), mc, fake)
    (ax, bar), = [f.axes for f in figures]
    assert ax.get_legend() is None and bar.get_ylabel() == 'dmf.c [N*m*s/rad]'
    figures.clear()
    few = Spec(write_spec(tmp_path, text.replace('samples: 40', 'samples: 5'), 'few.yaml'))
    sweep_mod.write_plots(str(tmp_path), few, fake[:5])
    (ax,), = [f.axes for f in figures]
    assert len(ax.get_legend().get_texts()) == 5


def test_failed_cases_are_named_and_all_failed_is_an_error(tmp_path, capsys):
    """Some cases failed: the summary names them and the first reason (the CSV keeps all);
    every case failed: no result, exit 2 (the CSV with the reasons still written: into
    sweep.failed.csv where a sweep.csv of a run before is there, which is kept: it was
    replaced by the rows of NaN, session 18's audit)."""
    base = f"""
config: {CONFIG}
duration: 0.5
settle: 0.2
set:
  absorbers[0].target_order: null
  solver.max_speed_rpm: 1800
parameters:
  rpm: [1500, 2500, 1600, 3000]
"""
    out = tmp_path / 'o'
    assert cli.main(['sweep', write_spec(tmp_path, base), '--out', str(out), '--no-plots',
                     '--workers', '1']) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-2].startswith('4 cases, 2 failed; wrote ')
    assert lines[-1].startswith('failed: case 1, 3 (case 1: ') and 'rpm' in lines[-1]
    assert lines[-1].endswith('NaN and the reason in their rows')
    every = base.replace('[1500, 2500, 1600, 3000]', '[2500, 3000]')
    assert cli.main(['sweep', write_spec(tmp_path, every, 'all.yaml'), '--out', str(out),
                     '--no-plots', '--workers', '1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    # the progress (a line a case, after the sweep's own), then the one error line
    assert [ln[:3] for ln in err[1:-1]] == ['[1/', '[2/'] and err[0].startswith('sweep all: ')
    assert err[-1].startswith('dmf-cpva: error: all 2 cases failed (case 0: ')
    assert err[-1].endswith(f'their reasons are in {out / "sweep.failed.csv"}; '
                            f'{out / "sweep.csv"} of the run before is left as it was')
    assert len(read_csv(out / 'sweep.failed.csv')) == 3
    assert len(read_csv(out / 'sweep.csv')) == 5                 # the first run's 4 cases
    fresh = tmp_path / 'fresh'
    assert cli.main(['sweep', write_spec(tmp_path, every, 'all.yaml'), '--out', str(fresh),
                     '--no-plots', '--workers', '1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith(f'their reasons are in {fresh / "sweep.csv"}')
    assert len(read_csv(fresh / 'sweep.csv')) == 3


@pytest.mark.parametrize('body,match', [
    ('parameters:\n  dmf.K1: [600, 700]\n  couplings[7].K1: [500]\n',
     r'parameters\.couplings\[7\]\.K1: dmf\.K1 and couplings\[7\]\.K1 are the same config key '
     r'\(couplings\[7\]\.K1\); give it once$'),
    ('set:\n  dmf.K1: 500\nparameters:\n  dmf.K1: [600]\n',
     r'parameters\.dmf\.K1: dmf\.K1 is both under set and parameters; give it once$'),
    ('set:\n  dmf.K1: 500\nparameters:\n  couplings[7].K1: [600]\n',
     r'dmf\.K1 \(under set\) and couplings\[7\]\.K1 are the same config key'),
    ('rpm: 1500\nset:\n  rpm: 2000\nparameters:\n  dmf.K1: [600]\n',
     r'set\.rpm: the speed is given twice'),
    ('set:\n  rpm: 2000\nparameters:\n  rpm: [1500]\n',
     r'parameters\.rpm: rpm is both under set and parameters'),
    # absorbers[0].order sets l: an l beside it was overwritten, its CSV column of no effect
    ('parameters:\n  absorbers[0].order: [2.0]\n  absorbers[0].l: [0.026, 0.03]\n',
     r'parameters\.absorbers\[0\]\.l: absorbers\[0\]\.order \(under parameters\) sets '
     r'the l of absorbers\[0\] from its R; give the order or l, not both$'),
    ('set:\n  absorbers[0].order: 2.0\nparameters:\n  absorbers[0].l: [0.026]\n',
     r'parameters\.absorbers\[0\]\.l: absorbers\[0\]\.order \(under set\) sets the l'),
    ('set:\n  absorbers[0].l: 0.03\nparameters:\n  absorbers[0].order: [2.0]\n',
     r'set\.absorbers\[0\]\.l: absorbers\[0\]\.order \(under parameters\) sets the l'),
])
def test_one_key_given_twice_is_refused(tmp_path, body, match):
    """dmf.K1 swept and couplings[7].K1 (its other name) swept too: the last applied won in
    silence while the CSV showed the other as if it acted."""
    with pytest.raises(SweepError, match=match):
        Spec(write_spec(tmp_path, f'config: {CONFIG}\n{body}'))


def test_rpm_under_set_is_the_speed(tmp_path):
    """``set: {rpm: 3000}`` was ignored (the config's 2000 rpm ran), rpm being no config key."""
    spec = Spec(write_spec(tmp_path, f'config: {CONFIG}\nset:\n  rpm: 3000\nparameters:\n'
                                     '  dmf.K1: [600]\n'))
    assert spec.rpm == 3000.0 and [c['rpm'] for c in spec.cases] == [3000.0]


def test_steady_profile_keys_act_or_are_refused(tmp_path):
    """profiles.steady.rpm swept or set is the cases' speed: it had been the base config's
    2000 rpm in silence (the CSV a column of no effect, every row the same).  Beside the
    spec's own rpm / duration / settle it is refused (the spec's would win); a case whose
    profile leaves nothing after the settling time is refused before the first case (it had
    been an IndexError in every row)."""
    head = f'config: {CONFIG}\nset:\n  absorbers[0].target_order: null\n'
    swept = Spec(write_spec(tmp_path, head + '  profiles.steady.duration: 0.8\n'
                                             '  profiles.steady.settle: 0.4\nparameters:\n'
                                             '  profiles.steady.rpm: [1500, 3000]\n'))
    assert [c['rpm'] for c in swept.cases] == [1500.0, 3000.0]
    _, results, _ = run_sweep(swept, str(tmp_path / 'o'), workers=1, plots=False,
                              progress=lambda m: None)
    ref = Spec(write_spec(tmp_path, head + 'duration: 0.8\nsettle: 0.4\nparameters:\n'
                                           '  rpm: [1500, 3000]\n', 'ref.yaml'))
    _, expected, _ = run_sweep(ref, str(tmp_path / 'r'), workers=1, plots=False,
                               progress=lambda m: None)
    assert [r['j10_order'] for r in results] == [r['j10_order'] for r in expected]
    assert results[0]['j10_order'] != results[1]['j10_order']
    fixed = Spec(write_spec(tmp_path, head + '  profiles.steady.rpm: 3000\nparameters:\n'
                                             '  dmf.K1: [600]\n', 'fixed.yaml'))
    assert [c['rpm'] for c in fixed.cases] == [3000.0]
    # the case's settle with the spec's duration: it had been refused with the base's 2 s
    short = Spec(write_spec(tmp_path, 'duration: 1.0\n' + head + '  profiles.steady.settle: 0.2\n'
                                      'parameters:\n  dmf.K1: [600]\n', 'short.yaml'))
    assert len(short.cases) == 1
    section = Spec(write_spec(tmp_path, head + '  profiles.steady: {rpm: 2500, duration: 3.0, '
                                               'settle: 1.0}\nparameters:\n  dmf.K1: [600]\n',
                              'section.yaml'))
    assert [c['rpm'] for c in section.cases] == [2500.0]
    with pytest.raises(SweepError, match=r'case 0 \(dmf\.K1 = 600\): profiles\.steady\.duration '
                                         r'of its config is 4 and the spec gives duration too'):
        Spec(write_spec(tmp_path, head.replace('set:', 'duration: 2.5\nset:') +
                        '  profiles.steady: {duration: 4.0, settle: 1.0}\nparameters:\n'
                        '  dmf.K1: [600]\n', 'section2.yaml'))
    for body, match in (
            ('rpm: 1500\nparameters:\n  profiles.steady.rpm: [1500, 3000]\n',
             r'parameters\.profiles\.steady\.rpm: the rpm of the cases is given twice'),
            ('duration: 3.0\nparameters:\n  profiles.steady.duration: [2.5, 3.5]\n',
             r'parameters\.profiles\.steady\.duration: the duration of the cases is given'),
            ('parameters:\n  profiles.steady.duration: [0.5]\n',
             r'case 0 \(profiles\.steady\.duration = 0\.5\): settle 2 s leaves nothing of '
             r'the 0\.5 s run')):
        with pytest.raises(SweepError, match=match):
            Spec(write_spec(tmp_path, head + body, 'bad.yaml'))


def test_a_case_needing_too_many_steps_fails_at_once(tmp_path):
    """inertias[9].J = 1e-9 makes rk4's step 9e-10 s: 1.1e9 steps a second, 13 minutes a case
    here, with no line while it held its worker (the chain's own bound is an hour).  A sweep
    case takes at most CASE_MAX_STEPS (70 s here) unless the spec's max_steps says more."""
    from dmf_cpva_ros.sweep import CASE_MAX_STEPS
    text = (f'config: {CONFIG}\nduration: 1.0\nsettle: 0.5\nset:\n'
            '  absorbers[0].target_order: null\nparameters:\n  inertias[9].J: [1.0e-9]\n')
    spec = Spec(write_spec(tmp_path, text))
    assert spec.cases[0]['max_steps'] == CASE_MAX_STEPS == 10 ** 8
    res = run_case(spec.cases[0])
    assert math.isnan(res['j10_order'])
    assert 'would take 1.11e+09 steps (at most 1e+08)' in res['error'], res['error']
    # the spec's max_steps: here a bound a normal case exceeds
    small = Spec(write_spec(tmp_path, text.replace('1.0e-9', '0.01') + 'max_steps: 1000\n',
                            'small.yaml'))
    assert '(at most 1e+03)' in run_case(small.cases[0])['error']
    big = Spec(write_spec(tmp_path, text + 'max_steps: 2e9\n', 'big.yaml'))
    assert big.max_steps == 2 * 10 ** 9
    for bad in ('0', '1.5', 'many', 'true'):
        with pytest.raises(SweepError, match=r'max_steps: .*(; expected a whole number|is not '
                                             r'a finite number)'):
            Spec(write_spec(tmp_path, text + f'max_steps: {bad}\n', 'bad.yaml'))


@pytest.mark.parametrize('mode', ['', 'mode: grid\n'])
def test_a_seed_on_a_grid_is_refused_not_ignored(tmp_path, mode):
    """A grid draws nothing: ``seed: 5`` on it was taken and changed nothing (the same
    cases as without it), so a user comparing two seeds compared one run with itself."""
    body = f'config: {CONFIG}\n{mode}parameters:\n  dmf.K1: [600, 700]\n'
    Spec(write_spec(tmp_path, body))                          # without the seed: a grid
    with pytest.raises(SweepError, match=r'^seed: only for mode monte_carlo'):
        Spec(write_spec(tmp_path, body + 'seed: 5\n', 'seeded.yaml'))


# --workers N above the number of cases: one worker a case, and said so

def test_a_local_cluster_starts_no_more_workers_than_cases(tmp_path, monkeypatch):
    """`--dask --workers 100` of a 12-case spec started a LocalCluster of 100 worker
    processes on a 2-core machine (a load average of 66, gigabytes of memory, minutes
    before the first case) to run 12 cases; the header said 100 workers."""
    distributed = pytest.importorskip('distributed')
    seen = {}

    class Started(Exception):
        pass

    def cluster(n_workers=None, **kw):
        seen['n'] = n_workers
        raise Started('stop here')

    monkeypatch.setattr(distributed, 'LocalCluster', cluster)
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SMALL)
    lines = []
    with pytest.raises(Exception) as got:  # noqa: B017 (the engine may wrap it)
        run_sweep(str(spec), str(tmp_path / 'out'), workers=100, dask=True,
                  progress=lines.append, plots=False)
    assert seen['n'] == 4, got.value
    assert lines[0].endswith('; Dask LocalCluster of 4 workers (one a case; --workers 100)')


def test_a_local_pool_header_names_the_workers_it_starts(tmp_path):
    """The local pool started one a case already, but the header said '100000 local worker
    process(es)'."""
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SMALL)
    lines = []
    _, results, _ = run_sweep(str(spec), str(tmp_path / 'out'), workers=100000,
                              progress=lines.append, plots=False)
    assert len(results) == 4 and not any(r['error'] for r in results)
    assert lines[0].endswith('; 4 local worker process(es) (one a case; --workers 100000)')


def test_dask_with_a_scheduler_is_refused_not_ignored(tmp_path, capsys):
    """`--dask --scheduler ADDRESS` ran on the scheduler, the --dask (a LocalCluster of this
    machine) dropped in silence, as --workers beside --scheduler had been."""
    from dmf_cpva_ros import cli
    spec = tmp_path / 'spec.yaml'
    spec.write_text(SMALL)
    assert cli.main(['sweep', str(spec), '--out', str(tmp_path / 'out'), '--dask',
                     '--scheduler', 'tcp://127.0.0.1:1']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['dmf-cpva: error: --dask with --scheduler tcp://127.0.0.1:1: --dask starts '
                   'a LocalCluster on this machine, --scheduler uses a running one; give one '
                   'of them'], err
    assert not (tmp_path / 'out').exists()

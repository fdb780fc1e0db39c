"""Solver failure modes and the simulate / modal commands."""
import os
import subprocess
import sys

import numpy as np
import pytest

from dmf_cpva_ros.config import build_config, load_config
from dmf_cpva_ros.errors import SolverError
from dmf_cpva_ros.model import chain
from dmf_cpva_ros.model.chain import Model, profile_table, simulate

from conftest import config_path


@pytest.mark.parametrize('method', ['verlet', 'rk4'])
def test_unstable_step_stops_with_a_clear_error(method):
    cfg = load_config(config_path('driving_bifilar.yaml'))
    model = Model(cfg)
    model.reset(150.0)
    with pytest.raises(SolverError, match=r'integration diverged: .* at t = \d'):
        model.run(1.0, dt=5 * model.stable_step(method), method=method)


def test_runaway_speed_stops_with_a_clear_error():
    cfg = build_config({'inertias': [{'name': 'r', 'J': 0.01}],
                        'torques': [{'at': 'r', 'mean': 100.0}],
                        'solver': {'max_speed_rpm': 5000.0}})
    with pytest.raises(SolverError, match=r'a speed passed 5000 rpm at t = 0\.0'):
        simulate(cfg, 'steady', rpm=1000.0, duration=1.0)


def steady_bifilar_runs(rpm, seconds, schemes, engine_cubic=None):
    """Runs of config/driving_bifilar.yaml at a steady ``rpm`` for ``seconds``, one per
    (method, dt) of ``schemes`` (dt None: the method's default step)."""
    cfg = load_config(config_path('driving_bifilar.yaml'))
    omega = rpm * np.pi / 30
    runs = []
    for method, dt in schemes:
        model = Model(cfg)
        if engine_cubic is not None:
            model.engine_cubic = engine_cubic
        model.set_profile(np.array([0.0, 1.0]), np.full(2, omega))
        model.reset(omega)
        runs.append(model.run(seconds, dt=dt, method=method))
    return runs


def test_default_step_is_stable_and_accurate():
    """Verlet at its default step agrees with RK4 at a tenth of its stability limit."""
    runs = steady_bifilar_runs(2000.0, 2.5, (('verlet', None), ('rk4', 1.0e-5)))
    i10 = runs[0].channel('input_shaft')
    a, b = runs[0].a[-4000:, i10], runs[1].a[-4000:, i10]
    assert np.max(np.abs(a - b)) < 2e-3 * np.max(np.abs(b))


def run_cli(*args, env=None):
    return subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', *args],
                          capture_output=True, text=True, env=env)


def test_simulate_command_writes_npz_and_reports_speed(tmp_path):
    out = tmp_path / 'run.npz'
    proc = run_cli('simulate', config_path('idle_bifilar.yaml'), '--profile', 'idle',
                   '--duration', '1.5', '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    words = last.split()
    assert words[0] == 'simulated' and words[2:4] == ['s', 'in'] and words[5:] == ['s', 'wall']
    assert float(words[1]) == pytest.approx(1.5)
    data = np.load(out)
    assert data['a'].shape[1] == 10 and data['phi'].shape[1] == 1
    assert np.all(np.isfinite(data['w']))
    rpm = data['w'][:, list(data['names']).index('primary')] * 30 / np.pi
    assert 700 < rpm.mean() < 800


def test_a_write_that_fails_is_named_with_its_output(tmp_path):
    """A full disk (here a file size limit, as `ulimit -f`) while the .npz is written: the
    line said only "dmf-cpva: error: File too large"; it names the output now, and nothing is
    left under that name nor beside it."""
    import resource
    out = tmp_path / 'big.npz'
    cmd = [sys.executable, '-m', 'dmf_cpva_ros.cli', 'simulate', config_path('idle_dmf.yaml'),
           '--duration', '2', '--out', str(out)]
    # the compiled kernels built first, without the limit (on a cold cache their files would
    # meet it before the .npz does)
    warm = subprocess.run(cmd[:-4] + ['--duration', '0.01', '--out', str(out)],
                          capture_output=True, text=True, timeout=600)
    assert warm.returncode == 0, warm.stderr
    out.unlink()

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (100 * 1024, 100 * 1024))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=limit)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == (f'dmf-cpva: error: {out}: writing failed (File too large); '
                                   f'nothing was written under that name'), proc.stderr
    assert os.listdir(tmp_path) == []


def test_modal_command_prints_frequencies(tmp_path):
    proc = run_cli('modal', config_path('idle_dmf.yaml'))
    assert proc.returncode == 0, proc.stderr
    freqs = [float(x) for x in proc.stdout.split()]
    assert len(freqs) == 9 and freqs == sorted(freqs)
    assert 15 < freqs[0] < 25


def test_bad_rpm_is_refused(tmp_path):
    proc = run_cli('simulate', config_path('idle_dmf.yaml'), '--rpm', '-5', '--out',
                   os.path.join(tmp_path, 'x.npz'))
    assert proc.returncode == 2 and 'Traceback' not in proc.stderr
    assert '--rpm: -5.0 rpm is out of range; expected >= 300 rpm and <= 7000 rpm' in proc.stderr


CLI = [sys.executable, '-m', 'dmf_cpva_ros.cli']


def test_track_refuses_a_hole_in_the_time_stamps_unless_lenient(tmp_path):
    """A 1.5 s hole in a speed CSV: refused in one line naming where; --lenient tracks
    through it with the estimates around the hole flagged and kept out of the plot's scale."""
    t = np.arange(0, 6.0, 1 / 2000.0)
    w = 157.0 + 0.5 * np.sin(2 * 2 * np.pi * 25.0 * t)
    keep = (t < 2.0) | (t >= 3.5)
    path = tmp_path / 'speed.csv'
    np.savetxt(path, np.column_stack([t[keep], w[keep]]), delimiter=',',
               header='t_s,omega_rad_s', comments='')
    proc = subprocess.run(CLI + ['track', str(path), '--out', str(tmp_path / 'o.csv')],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert 'a hole of 1.5' in proc.stderr and '--lenient' in proc.stderr
    assert 'Traceback' not in proc.stderr
    proc = subprocess.run(CLI + ['track', str(path), '--lenient', '--out',
                                 str(tmp_path / 'o.csv')], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    rows = np.genfromtxt(tmp_path / 'o.csv', delimiter=',', names=True)
    assert (rows['flags'] != 0).any() and (rows['flags'] == 0).any()
    with open(tmp_path / 'o.csv', 'rb') as fh:
        assert b'\r' not in fh.read()                   # LF line endings


# -- the exponential scheme (docs/model.md section 10) -----------------------------------------
def crank_like_chain(torques=()):
    """Four inertias on stiff shafts (a ~4 kHz mode, like the crank), absolute damping."""
    return build_config({
        'inertias': [{'name': 'a', 'J': 0.006}, {'name': 'b', 'J': 0.001, 'c_abs': 0.05},
                     {'name': 'c', 'J': 0.003}, {'name': 'd', 'J': 0.12}],
        'couplings': [{'type': 'shaft', 'between': ['a', 'b'], 'K': 1.5e5, 'c': 3.0},
                      {'type': 'shaft', 'between': ['b', 'c'], 'K': 3.0e5, 'c': 6.0},
                      {'type': 'shaft', 'between': ['c', 'd'], 'K': 8.0e5, 'c': 16.0}],
        'torques': list(torques), 'solver': {'dt_max': 1.0e-4}})


def free_response(cfg, dt, method, t_end=0.02):
    model = Model(cfg)
    model.reset(100.0)
    n = model.n
    model.state[:n] = [3e-4, -2e-4, 1e-4, 0.0]       # an initial twist
    model.state[n:2 * n] += [5.0, -3.0, 1.0, 0.0]
    x0 = model.state[:2 * n].copy()
    res = model.run(t_end, dt=dt, method=method, output_rate=1.0 / dt)
    return model, x0, res


@pytest.mark.parametrize('method', ['exp', 'etd4'])
def test_exp_is_exact_for_the_linear_shaft_chain_at_five_times_the_explicit_limit(method):
    """Free vibration of a stiff damped chain: the exponential schemes' states equal the
    closed form x(t) = expm(t L) x0 (scipy's expm, independent of the package's) to 1e-8, at
    a step five times Verlet's stability limit, where Verlet diverges."""
    from scipy.linalg import expm
    cfg = crank_like_chain()
    probe = Model(cfg)
    dt = 5.0 * probe.stable_step('verlet')
    model, x0, res = free_response(cfg, dt, method)
    n = model.n
    M, K, C = model.linear_matrices()
    L = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    for k in (1, len(res.t) // 2, len(res.t) - 1):
        x = expm(res.t[k] * L) @ x0
        twist = np.diff(x[:n])
        assert np.max(np.abs(np.diff(res.q[k]) - twist)) < 1e-8 * np.max(np.abs(np.diff(x0[:n])))
        assert np.max(np.abs(res.w[k] - x[n:])) < 1e-8 * np.max(np.abs(x[n:]))
    with pytest.raises(SolverError, match='diverged'):
        free_response(cfg, dt, 'verlet', t_end=0.5)


def forced_crank_chain(f):
    """(model, omega, exact acceleration amplitudes) of the stiff chain with a 50 N m torque
    at ``f`` Hz on its light inertia 'b': the closed form (K - w^2 M + i w C)^-1."""
    model = Model(crank_like_chain([{'at': 'b', 'amplitude': 50.0, 'frequency': f}]))
    M, K, C = model.linear_matrices()
    om = 2 * np.pi * f
    X = np.linalg.solve(K - om ** 2 * M + 1j * om * C, np.array([0, 50.0, 0, 0]))
    model.set_profile(np.array([0.0, 1.0]), np.zeros(2))
    return model, om, om ** 2 * np.abs(X)


def test_exp_forced_response_against_the_frequency_response():
    """A 400 Hz torque on the stiff chain: the steady acceleration amplitude of every inertia
    against the closed-form frequency response (K - w^2 M + i w C)^-1, within 1 % of the
    largest amplitude at the
    default step (dt_max = 100 us -> 83.3 us, a whole fraction of the output period; the
    scheme's error is of order (w h)^2 / 12 = 0.4 %), and 8 times smaller at a quarter of
    that step (second order).  Checked on the inertias the torque does not act on: the
    forced light inertia's acceleration is the difference of two terms 40 times larger than
    itself (T / J and the shaft torques / J), so the scheme's relative error in the twist is
    multiplied by 40 there (docs/model.md section 10)."""
    f = 400.0
    model, om, exact = forced_crank_chain(f)
    assert model.default_dt('exp') == pytest.approx(1.0 / 4000 / 3)
    errs = []
    for dt in (model.default_dt('exp'), model.default_dt('exp') / 4):
        model.reset(0.0)
        res = model.run(1.0, dt=dt, method='exp')
        t = res.t[-2000:]                   # the last 0.5 s: 200 whole periods
        amp = np.array([2 * abs(np.mean(res.a[-2000:, k] * np.exp(-1j * om * t)))
                        for k in (0, 2, 3)])
        errs.append(np.max(np.abs(amp - exact[[0, 2, 3]])) / exact.max())
    assert errs[0] < 1e-2 and errs[1] < 2e-3 and errs[1] < errs[0] / 8


def test_etd4_forced_response_is_fourth_order():
    """The 400 Hz torque on the stiff chain (4 kHz shaft mode): etd4's steady acceleration
    amplitudes against the closed-form frequency response, within 0.2 % of the largest at 16
    steps per period of the torque (156 us, beyond RK4's stability limit), and at least 16
    times closer at half that step (fourth order; the second-order exp scheme is 45 % off on
    the forced inertia at 16 steps)."""
    f = 400.0
    model, om, exact = forced_crank_chain(f)
    errs = []
    for dt in (1.0 / (16 * f), 1.0 / (32 * f)):
        model.reset(0.0)
        res = model.run(1.0, dt=dt, method='etd4', output_rate=1.0 / dt)
        last = int(round(0.5 / dt))         # the last 0.5 s: 200 whole periods
        t = res.t[-last:]
        amp = np.array([2 * abs(np.mean(res.a[-last:, k] * np.exp(-1j * om * t)))
                        for k in range(4)])
        errs.append(np.max(np.abs(amp - exact)) / exact.max())
    assert 1.0 / (16 * f) > model.stable_step('rk4')
    assert errs[0] < 2e-3 and errs[1] < errs[0] / 16, errs


def test_etd4_default_step_agrees_with_rk4_on_the_bifilar_chain():
    """The full nonlinear chain (DMF + Bouc-Wen + bifilar + engine + governor) at 3000 rpm:
    etd4 at its default step (250 us, one step per output sample) against RK4 at a sixth of
    its stability limit: the 2nd-order amplitude of every inertia's acceleration within
    0.5 %, the whole signals within 2 % of their range."""
    from dmf_cpva_ros.model.analysis import order_amplitude
    probe = Model(load_config(config_path('driving_bifilar.yaml')))
    probe.set_profile(np.array([0.0, 1.0]), np.full(2, 3000 * np.pi / 30))
    assert probe.default_dt('etd4') == pytest.approx(2.5e-4)
    runs = steady_bifilar_runs(3000.0, 2.0, (('etd4', None), ('rk4', 1.0e-5)))
    eng = runs[1].channel('crank_front')
    for ch in ('cyl1', 'primary', 'secondary', 'input_shaft'):
        k = runs[0].channel(ch)
        a, b = runs[0].a[-2000:, k], runs[1].a[-2000:, k]
        assert np.max(np.abs(a - b)) < 2e-2 * np.ptp(b), ch
        q = runs[1].q[-2000:, eng]
        a2, b2 = order_amplitude(q, a, 2.0), order_amplitude(q, b, 2.0)
        assert abs(a2 - b2) < 5e-3 * b2, (ch, a2, b2)


@pytest.mark.parametrize('cubic', [False, True])
def test_exp_agrees_with_rk4_on_the_bifilar_chain(cubic):
    """The full nonlinear chain (DMF + Bouc-Wen + bifilar + engine + governor) at 2000 rpm:
    exp at 83 us (16 steps per period of the 12th order at 3750 rpm) against RK4 at a tenth
    of its stability limit."""
    runs = steady_bifilar_runs(2000.0, 2.5, (('exp', 1.0 / 12000), ('rk4', 1.0e-5)),
                               engine_cubic=cubic)
    for ch in ('primary', 'input_shaft'):
        k = runs[0].channel(ch)
        a, b = runs[0].a[-4000:, k], runs[1].a[-4000:, k]
        assert np.max(np.abs(a - b)) < 3e-3 * np.max(np.abs(b)), ch
    assert np.max(np.abs(runs[0].phi - runs[1].phi)[-4000:]) < 1e-2 * np.abs(runs[1].phi).max()


def test_exp_stays_bounded_at_a_step_beyond_the_explicit_limit():
    """The run-up chain at 250 us (3.5 x Verlet's limit): exp runs through, the speeds stay on
    the profile; Verlet at that step diverges."""
    cfg = load_config(config_path('driving_bifilar.yaml'))
    model = Model(cfg)
    dt = 2.5e-4
    assert dt > 3 * model.stable_step('verlet')
    omega = 3000 * np.pi / 30
    model.set_profile(np.array([0.0, 1.0]), np.full(2, omega))
    model.reset(omega)
    res = model.run(2.0, dt=dt, method='exp')
    assert np.all(np.abs(res.w[-4000:] - omega) < 0.05 * omega)
    model.reset(omega)
    with pytest.raises(SolverError, match='diverged'):
        model.run(2.0, dt=dt, method='verlet')


def test_simulate_method_flag(tmp_path):
    out = tmp_path / 'run.npz'
    proc = run_cli('simulate', config_path('idle_dmf.yaml'), '--profile', 'idle',
                   '--duration', '0.5', '--method', 'exp', '--out', str(out))
    assert proc.returncode == 0, proc.stderr
    assert np.all(np.isfinite(np.load(out)['a']))


@pytest.mark.parametrize('method, tol', [('etd4', 1e-9), ('rk4', 1e-9), ('exp', 1e-5),
                                         ('verlet', 1e-5)])
def test_a_run_in_chunks_continues_where_it_stopped(method, tol):
    """The live simulator integrates chunk after chunk: four runs of 0.05 s give the run of
    0.2 s.  The RK schemes carry nothing between steps but the state (to rounding); exp and
    Verlet start each run with a fresh right-hand side where one run reuses the corrected
    one of its last step (measured 1e-7 of the signal, far below their own error)."""
    cfg = load_config(config_path('driving_bifilar.yaml'))
    runs = []
    for pieces in (1, 4):
        model = Model(cfg)
        times, speeds, amp, hz, _ = profile_table(cfg, 'runup')
        model.set_profile(times, speeds, amp, hz)
        model.reset(speeds[0])
        parts = [model.run(0.2 / pieces, method=method) for _ in range(pieces)]
        runs.append((np.concatenate([p.t for p in parts]), np.concatenate([p.a for p in parts]),
                     np.concatenate([p.z for p in parts]), model.state.copy()))
    (t1, a1, z1, y1), (t4, a4, z4, y4) = runs
    assert len(t1) == len(t4) == 800
    np.testing.assert_allclose(t4, t1, rtol=0, atol=1e-12)
    scale = np.abs(a1).max()
    assert np.max(np.abs(a4 - a1)) < tol * scale
    assert np.max(np.abs(z4 - z1)) < tol * np.abs(z1).max()
    assert np.max(np.abs(y4 - y1)) < tol * np.abs(y1).max()


@pytest.mark.parametrize('method,tol', [('etd4', 1e-12), ('rk4', 1e-12), ('exp', 1e-4),
                                        ('verlet', 1e-4)])
def test_a_long_run_in_pieces_is_the_run(method, tol, monkeypatch):
    """Model.run calls the kernel in pieces of CHUNK_STEPS steps (so that a signal is acted
    on between them): with pieces of 64 steps the run equals the run in one piece, every
    output row in place, the same end state and time (the RK schemes to rounding; exp and
    Verlet restart their lagged right-hand side at each of the 6-25 pieces, 2e-5 of the
    signal measured; a real run restarts once per 2^20 steps)."""
    cfg = load_config(config_path('driving_bifilar.yaml'))
    runs = []
    for chunk in (chain.CHUNK_STEPS, 64):
        monkeypatch.setattr(chain, 'CHUNK_STEPS', chunk)
        model = Model(cfg)
        times, speeds, amp, hz, _ = profile_table(cfg, 'runup')
        model.set_profile(times, speeds, amp, hz)
        model.reset(speeds[0])
        res = model.run(0.1, method=method)
        runs.append((res, model.state.copy(), model.t))
    (r1, y1, t1), (r2, y2, t2) = runs
    assert len(r1.t) == len(r2.t) == 400 and t1 == pytest.approx(t2, abs=1e-12)
    np.testing.assert_allclose(r2.t, r1.t, rtol=0, atol=1e-12)
    assert np.max(np.abs(r2.a - r1.a)) < tol * np.abs(r1.a).max()
    assert np.max(np.abs(r2.w - r1.w)) < tol * np.abs(r1.w).max()
    assert np.max(np.abs(y2 - y1)) < tol * np.abs(y1).max()


def test_saved_npz_is_what_np_savez_writes(tmp_path):
    """Result.save (chain.save_npz, each array written from its own buffer) against
    np.savez of the same arrays: the same names, dtypes, shapes and values, column views
    (q, w, phi, ...) and the 0-d wall time included."""
    res = simulate(load_config(config_path('driving_bifilar.yaml')), 'runup', duration=0.05,
                   method='etd4')
    assert not res.q.flags.c_contiguous          # a view into the state rows, as in a run
    res.save(tmp_path / 'fast.npz')
    np.savez(tmp_path / 'ref.npz', t=res.t, q=res.q, w=res.w, a=res.a, phi=res.phi,
             phid=res.phid, z=res.z, t_dmf=res.t_dmf, imep=res.imep, w_ref=res.w_ref,
             names=np.array(res.names), wall_time=res.wall_time)
    with np.load(tmp_path / 'fast.npz') as fast, np.load(tmp_path / 'ref.npz') as ref:
        assert sorted(fast.files) == sorted(ref.files)
        for key in ref.files:
            assert fast[key].dtype == ref[key].dtype and fast[key].shape == ref[key].shape, key
            assert np.array_equal(fast[key], ref[key]), key


def test_saved_npz_of_odd_layouts(tmp_path):
    """save_npz writes a view that is not contiguous in blocks of rows through one buffer:
    Fortran order, strided 1-D, 3-D, rows wider than the buffer, more rows than one block,
    empty, 0-d and strings come back from np.load as the arrays given (np.savez's file)."""
    from dmf_cpva_ros.model.chain import save_npz
    rng = np.random.default_rng(3)
    cube = np.arange(60.0).reshape(3, 4, 5)
    cases = {'fortran': np.asfortranarray(rng.random((7, 4))),
             'strided': np.arange(20.0)[::3], 'cube': cube[:, ::2, 1:],
             'wide': rng.random((5, 80000))[:, ::2], 'tall': rng.random((100000, 3))[:, :2],
             'empty': np.zeros((0, 3))[:, :2], 'scalar': np.float64(2.5),
             'ints': np.arange(10, dtype=np.int32)[::2], 'text': np.array(['ab', 'c'])}
    save_npz(tmp_path / 'odd.npz', **cases)
    np.savez(tmp_path / 'ref.npz', **cases)
    with np.load(tmp_path / 'odd.npz') as got:
        assert sorted(got.files) == sorted(cases)
        for key, val in cases.items():
            val = np.asarray(val)
            assert got[key].dtype == val.dtype and got[key].shape == val.shape, key
            assert np.array_equal(got[key], val), key
    import zipfile
    with zipfile.ZipFile(tmp_path / 'odd.npz') as a, zipfile.ZipFile(tmp_path / 'ref.npz') as b:
        for key in ('tall', 'wide', 'cube'):        # the same .npy bytes as np.savez writes
            assert a.read(key + '.npy') == b.read(key + '.npy'), key


def test_an_inertia_index_out_of_range_is_refused_before_the_kernel():
    """The kernels read their inertia indices as known non-negative (no wrap-around, no
    bounds check), so a chain whose index is out of range (which the config's checks do not
    let through; here forced past them) is refused naming it, instead of reading memory."""
    import dataclasses

    from dmf_cpva_ros.errors import ConfigError
    from dmf_cpva_ros.model.chain import Model
    cfg = load_config(config_path('driving_bifilar.yaml'))
    Model(cfg)                                                   # as shipped: accepted
    for k, bad in ((0, -1), (-1, cfg.n)):
        c = cfg.couplings[k]
        couplings = list(cfg.couplings)
        couplings[k] = dataclasses.replace(c, j=bad)
        with pytest.raises(ConfigError, match=f'inertia index .*{bad}.* outside 0..{cfg.n - 1}'):
            Model(dataclasses.replace(cfg, couplings=tuple(couplings)))

"""Ahead-of-time compiled kernels (dmf_cpva_ros/aot.py): the same numbers as numba's JIT, a
warm process without numba, one build for concurrent first runs, a failed build falling back
to the JIT with one line, and type descriptions that keep a module from wrong arguments."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from dmf_cpva_ros import aot
from dmf_cpva_ros.config import load_config
from dmf_cpva_ros.model import chain
from dmf_cpva_ros.model.chain import Model, profile_table

from conftest import config_path

PROBE = textwrap.dedent("""
    import numba as nb

    @nb.njit(cache=False)
    def scale(y, k, P):
        a, b = P
        for i in range(y.shape[0]):
            y[i] = k * y[i] + a[i % a.shape[0]] + b[0]
        return 7, float(y.sum())
""")

CALL = textwrap.dedent("""
    import os, sys
    import numpy as np
    from dmf_cpva_ros import aot
    e = aot.Entry('aot_probe', 'scale', [os.path.join({d!r}, 'aot_probe.py')])
    y = np.arange(4.0)
    print(e(y, 2.0, (np.ones(2), np.array([3], dtype=np.int64))), y.tolist())
    print('numba imported:', 'numba' in sys.modules)
""")


def _probe(tmp_path, **env_extra):
    (tmp_path / 'aot_probe.py').write_text(PROBE)
    env = dict(os.environ, PYTHONPATH=str(tmp_path),
               NUMBA_CACHE_DIR=str(tmp_path / 'cache'), **env_extra)
    return env, CALL.format(d=str(tmp_path))


def _run(code, env):
    return subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, timeout=600)


def test_type_key_tells_apart_what_numba_types_apart():
    a = np.zeros(6)
    keys = {aot.type_key(x) for x in (a, a[::2], a.astype(np.float32), a.reshape(2, 3),
                                       a.reshape(3, 2).T, np.zeros(6, dtype=np.int64))}
    assert len(keys) == 6
    ro = np.zeros(6)
    ro.flags.writeable = False
    assert aot.type_key(ro) != aot.type_key(a)
    assert aot.type_key(1) != aot.type_key(1.0) != aot.type_key(True)
    assert aot.type_key(np.float32(1)) != aot.type_key(1.0)
    assert aot.type_key((a, 1)) == ('t', aot.type_key(a), 'i')
    assert aot.type_key((a, 'x')) is None and aot.type_key([a]) is None


def test_probe_built_once_then_loaded_without_numba(tmp_path):
    env, code = _probe(tmp_path)
    first = _run(code, env)
    assert first.returncode == 0, first.stderr
    assert first.stdout.splitlines()[0] == '(7, 28.0) [4.0, 6.0, 8.0, 10.0]'
    built = [f for f in os.listdir(tmp_path / 'cache' / 'dmf_cpva_aot') if f.endswith(aot.EXT)]
    assert len(built) == 1, built
    second = _run(code, env)
    assert second.returncode == 0, second.stderr
    assert second.stdout.splitlines() == ['(7, 28.0) [4.0, 6.0, 8.0, 10.0]',
                                         'numba imported: False']
    # other argument types: another module, not the first one called with wrong types
    other = code.replace('np.arange(4.0)', 'np.arange(8.0)[::2]')
    third = _run(other, env)
    assert third.returncode == 0, third.stderr
    assert third.stdout.splitlines()[0] == '(7, 40.0) [4.0, 8.0, 12.0, 16.0]'
    built = [f for f in os.listdir(tmp_path / 'cache' / 'dmf_cpva_aot') if f.endswith(aot.EXT)]
    assert len(built) == 2, built


def test_concurrent_first_runs_build_once(tmp_path):
    env, code = _probe(tmp_path)
    procs = [subprocess.Popen([sys.executable, '-c', code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [o[1] for o in outs]
    assert all(o[0].startswith('(7, 28.0)') for o in outs)
    files = os.listdir(tmp_path / 'cache' / 'dmf_cpva_aot')
    assert len([f for f in files if f.endswith(aot.EXT)]) == 1, files
    assert not [f for f in files if f.startswith('build-')], files


def test_failed_build_falls_back_to_jit_once(tmp_path):
    env, code = _probe(tmp_path, CC='/bin/false')
    first = _run(code, env)
    assert first.returncode == 0, first.stderr
    assert first.stdout.startswith('(7, 28.0)')
    lines = [ln for ln in first.stderr.splitlines() if 'dmf-cpva' in ln]
    assert len(lines) == 1 and 'ahead-of-time build of scale failed' in lines[0], first.stderr
    assert 'Traceback' not in first.stderr
    again = _run(code, env)                      # not retried: no second message, same result
    assert again.returncode == 0 and again.stdout.startswith('(7, 28.0)')
    assert 'dmf-cpva' not in again.stderr
    off = _run(code, dict(env, CC='cc', DMF_CPVA_AOT='0'))
    assert off.stdout.splitlines()[-1] == 'numba imported: True'


@pytest.mark.parametrize('method', ['verlet', 'etd4'])
def test_built_model_kernel_is_the_jit_bit_for_bit(method, monkeypatch):
    cfg = load_config(config_path('driving_bifilar.yaml'))
    results = []
    for jit in (False, True):
        entry = chain.KERNELS[method]
        fresh = aot.Entry(entry.module, entry.name, entry.sources, entry.restype,
                          flags=entry.flags)
        if jit:
            fresh._resolve = lambda key, args, e=fresh: e.jit()
        monkeypatch.setitem(chain.KERNELS, method, fresh)
        model = Model(cfg)
        times, speeds, amp, hz, _ = profile_table(cfg, 'runup')
        model.set_profile(times, speeds, amp, hz)
        model.reset(speeds[0])
        results.append(model.run(0.3, method=method))
        kinds = {type(f).__name__ for f in fresh._fns.values()}
        assert kinds == ({'CPUDispatcher'} if jit else {'builtin_function_or_method'}), kinds
    assert np.array_equal(results[0].a, results[1].a)
    assert np.array_equal(results[0].z, results[1].z)


def test_kernel_layout_constant_matches():
    from dmf_cpva_ros.model import kernel
    assert chain.N_AUX_FIXED == kernel.N_AUX_FIXED


def test_a_module_of_other_sources_does_not_count_as_built(tmp_path, monkeypatch):
    """The 'compiling (first run only)' notice asks is_built(): a cache shared by several
    checkouts holds modules of other source versions, which must not answer for this one."""
    src = tmp_path / 'aot_probe.py'
    src.write_text(PROBE)
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'cache'))
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    cache = tmp_path / 'cache' / 'dmf_cpva_aot'
    cache.mkdir(parents=True)
    entry = aot.Entry('aot_probe', 'scale', [str(src)])
    assert not entry.is_built()
    (cache / (entry.module_name(('f8[:]',)) + aot.EXT)).write_bytes(b'')
    assert entry.is_built()
    src.write_text(PROBE + '\n# edited\n')
    assert not aot.Entry('aot_probe', 'scale', [str(src)]).is_built()


def test_a_module_built_for_another_processor_is_not_loaded(tmp_path, monkeypatch):
    """Modules are built for this processor's instruction set (as the JIT compiles): one built
    on another processor (a cache on a shared disk, a copied home) could crash with an
    illegal instruction, so the processor is part of the name, and so is a NUMBA_CPU_NAME
    asking for another target."""
    src = tmp_path / 'aot_probe.py'
    src.write_text(PROBE)
    ident = aot.cpu_identity()
    if os.path.exists('/proc/cpuinfo'):
        assert ident is not None and ident == aot.cpu_identity()
    names = set()
    for cpu, env in ((ident, None), ('another processor', None), (ident, 'generic')):
        monkeypatch.setattr(aot, '_CPU', cpu)
        if env is None:
            monkeypatch.delenv('NUMBA_CPU_NAME', raising=False)
        else:
            monkeypatch.setenv('NUMBA_CPU_NAME', env)
        names.add(aot.Entry('aot_probe', 'scale', [str(src)]).module_name(('f8[:]',)))
    assert len(names) == 3


def test_ctrl_c_during_a_first_run_compile_is_said_at_once_and_stops_the_builds(tmp_path,
                                                                                ros_env):
    """A Ctrl-C while powertrain_sim built its kernels on a fresh machine took effect when
    all four builds had ended (39 - 51 s later: rclpy's handler only shuts the context down,
    and nothing looked at it inside the builds), and the node then ended without a word.
    Now it says at once that it stops once the build under way is compiled (numba's
    compiler cannot be cut), starts no further build, and ends saying it was stopped while
    compiling; nothing failed is noted in the cache, and the next run builds the rest and
    runs.  One cold compile and a bit: slow."""
    import signal
    import time

    import procs
    cache = tmp_path / 'numba'
    aot_dir = cache / 'dmf_cpva_aot'
    env = dict(ros_env, NUMBA_CACHE_DIR=str(cache))
    args = ['--ros-args', '-p', 'duration:=0.2', '-p', 'rate:=0.0']
    node = procs.Node('powertrain_sim', args, env)
    node.wait_line('compiling the model (first run only)', timeout=120)
    end = time.monotonic() + 120           # the first build under way: its lock taken
    while not (aot_dir.is_dir() and any(f.suffix == '.lock' for f in aot_dir.iterdir())):
        assert time.monotonic() < end and node.popen.poll() is None, node.text
        time.sleep(0.05)
    node.signal(signal.SIGINT)
    code, text = node.finish(timeout=300)
    assert code == 0 and 'Traceback' not in text, text
    ack = text.find('stopping once the kernel being built for the model is compiled')
    stop = text.find('stopped by a signal while compiling the model')
    assert 0 <= ack < stop, text
    built = {f.name for f in aot_dir.iterdir() if f.name.endswith(aot.EXT)}
    assert not any(f.name.endswith('.failed') for f in aot_dir.iterdir())
    again = procs.Node('powertrain_sim', args, env)
    code, text = again.finish(timeout=400)
    assert code == 0 and 'model ready' in text, text
    assert 'compiling the model (first run only)' in text, text
    full = {f.name for f in aot_dir.iterdir() if f.name.endswith(aot.EXT)}
    assert built < full, (built, full)          # the interrupted run built fewer

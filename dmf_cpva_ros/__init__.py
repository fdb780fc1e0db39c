"""dmf_cpva_ros: DMF + bifilar CPVA powertrain model, measurement chain and ROS 2 node suite.

Pure numerics live in ``model``, ``measure``, ``tracking`` and ``bag`` and never import rclpy;
the ROS 2 nodes in ``nodes`` are thin wrappers around them.  SI units inside; rpm only at the
edges (CLI flags, YAML keys ending in ``_rpm``, printed tables).
"""
import os as _os
import signal as _signal
import sys as _sys

# The package's programs: the console scripts of setup.py (also what `ros2 run` starts) and
# their `python -m` modules.
_NODES = ('powertrain_sim', 'order_tracker', 'bag_recorder', 'bag_player', 'order_dashboard')


def _program():
    """'cli' or 'node' when this process is one of the package's programs, else None (the
    package imported by another program: its signals are left alone)."""
    argv = getattr(_sys, 'orig_argv', None) or []
    own = getattr(_sys, 'argv', None) or ['']
    if own[:1] == ['-m']:                 # python [OPTIONS] -m MODULE: not set yet
        module = next((b if a == '-m' else a[2:] for a, b in zip(argv[1:], argv[2:] + [''])
                       if a == '-m' or (a.startswith('-m') and len(a) > 2)), '')
        if module == 'dmf_cpva_ros.cli':
            return 'cli'
        if module in {f'dmf_cpva_ros.nodes.{n}' for n in _NODES}:
            return 'node'
        return None
    name = _os.path.basename(own[0])
    return 'cli' if name == 'dmf-cpva' else 'node' if name in _NODES else None


def _early_signal(signum, frame):
    """SIGINT / SIGTERM / SIGHUP while the program starts (its imports, before the command
    or node installs its own handlers): nothing has been done yet.  dmf-cpva ends with 130 /
    143 / 129 and its interrupted line, a node with status 0 and quietly (the nodes' status
    at any moment)."""
    if _EARLY[0] == 'cli-finished':           # the command is done, its outputs complete
        _os._exit(128 + signum)
    if _EARLY[0] == 'cli':
        name = _signal.Signals(signum).name
        # on a line of its own after the '^C' a terminal echoed (as outputs.own_line)
        first = '\n' if signum == _signal.SIGINT and _os.isatty(2) else ''
        _os.write(2, f'{first}dmf-cpva: interrupted ({name}); no output was complete yet: '
                     f'none written (outputs of earlier runs left as they were)\n'.encode())
        _os._exit(128 + signum)
    _os._exit(0)


# First of all: a signal during the imports would otherwise end in a KeyboardInterrupt
# traceback (SIGINT) or kill the process without a word (SIGTERM).  A SIGINT ignored on entry
# (a background job of a shell without job control: `order_tracker &`, `dmf-cpva view BAG &`
# in a script) is taken from here on: by a node, as rclpy's handler takes it from its init on
# (a SIGINT 0.1 s into a node's start was lost and the node ran on, one 0.3 s in ended it),
# and by dmf-cpva, as its main() takes it (outputs.handle_signals; a SIGINT in the command's
# first ~0.15 s was lost).  SIGHUP (the terminal or ssh session closed) is taken as SIGTERM
# everywhere, except under nohup, where it stays ignored: by default it killed a recorder
# without its metadata.yaml, a simulator or a command without its line.
_EARLY = [_program()]
if _os.environ.get('DMF_CPVA_SWEEP_WORKER') == '1':
    # a worker process of a sweep's Dask LocalCluster (its nanny sets this): it has the
    # command's argv, and a Ctrl-C reaches the terminal's whole group, so each worker printed
    # "interrupted ...; none written" beside the sweep's own line.  As a local pool's workers
    # (outputs.worker_signals) it leaves SIGINT and SIGHUP to the sweep, which ends it.
    _EARLY[0] = None
    for _sig in (_signal.SIGINT, _signal.SIGHUP):
        try:
            _signal.signal(_sig, _signal.SIG_IGN)
        except ValueError:                      # not the main thread
            pass
if _EARLY[0] is not None:
    # SIGUSR1 prints every thread's Python stack to stderr and the program goes on: what a
    # process stuck before its first line is doing (the pipeline asks it so, then names it)
    import faulthandler as _faulthandler
    _faulthandler.register(_signal.SIGUSR1, all_threads=True, chain=False)
    for _sig in (_signal.SIGINT, _signal.SIGTERM, _signal.SIGHUP):
        try:
            if _signal.getsignal(_sig) is not _signal.SIG_IGN or \
                    (_sig == _signal.SIGINT and _EARLY[0] in ('node', 'cli')):
                _signal.signal(_sig, _early_signal)
        except ValueError:                      # not the main thread
            pass

__version__ = '0.1.0'

# numba's compiled kernels go to the user's cache, never into the source tree or the install
# (a read-only share/ or a clean clone stays clean).  An explicit NUMBA_CACHE_DIR wins.
_os.environ.setdefault('NUMBA_CACHE_DIR', _os.path.join(
    _os.environ.get('XDG_CACHE_HOME') or _os.path.join(_os.path.expanduser('~'), '.cache'),
    'dmf_cpva_ros', 'numba'))
# The matrices here are tiny (at most ~30 x 30) and the parallel work runs in processes: one
# BLAS thread per process (OpenBLAS' idle worker threads spun 3 % of a run-up's CPU), where
# numpy is not imported yet.  An explicit setting wins.
_os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

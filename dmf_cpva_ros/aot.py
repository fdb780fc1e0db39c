"""Ahead-of-time compiled kernels: numba's ``pycc`` builds an extension module of a kernel on
its first use; later processes load that module without importing numba.

Importing numba and loading a cached JIT kernel cost about 1.3 s of CPU per process here
(numba 0.4 s, the BLAS check's scipy.linalg 0.3 s, the typing and target registries 0.6 s),
more than a 1 s simulation.  An :class:`Entry` stands for one ``@njit`` function of a kernel
module.  Called, it describes its arguments' types in plain Python (dtype, dimensions,
layout, writability; tuples recursively) and looks for a module built for exactly those
types and that source:

- found (``<cache>/<entry>_<hash>.so``): loaded with importlib and called, no numba;
- not found: the kernel module is imported, ``numba.pycc`` compiles the function for the
  arguments' ``numba.typeof`` types (about as long as the JIT's cold compile; once per
  machine and source), and the module is moved into place atomically under a file lock, so
  concurrent first runs build it once;
- the build fails (no C compiler, no Python headers): a ``.failed`` note with the reason is
  left beside it (not retried for this source) and the function runs through numba's JIT,
  as it did before this module existed.  ``DMF_CPVA_AOT=0`` selects the JIT for every entry.

The hash covers the kernel's source files, numba's and Python's versions, the platform, the
processor (the module is built for its model and instruction-set features, as the JIT
compiles: :func:`cpu_identity`) and the argument types, so an edited kernel, another
processor or other arguments build a new module.  A compiled
module does not check the types it is given (a wrong one can crash the process): the type
description is therefore checked on every call, which costs about 20 us; the entries are
called once per integration or per 0.25 s chunk.

Where: ``$NUMBA_CACHE_DIR/dmf_cpva_aot`` when that is set (CI empties it for a cold start),
else ``__pycache__/aot`` beside the kernel's source when writable, else
``$XDG_CACHE_HOME/dmf_cpva_ros/aot`` (``~/.cache``).
"""
import contextlib
import hashlib
import importlib.util
import os
import sys
import sysconfig
import tempfile
import warnings

import numpy as np

ENV = 'DMF_CPVA_AOT'
EXT = sysconfig.get_config_var('EXT_SUFFIX') or '.so'
_loaded = {}                      # module name -> module (one load per process)
_checks = []                      # callables run before each build (while_building)


@contextlib.contextmanager
def while_building(check):
    """A block in which ``check()`` runs before each kernel build starts: what it raises (a
    node's ExternalShutdownException once a signal shut its context down) goes up instead of
    the next build.  A build under way is not cut (numba's compiler cannot be), and one
    stopped before it starts leaves nothing in the cache, no '.failed' note either."""
    _checks.append(check)
    try:
        yield
    finally:
        _checks.remove(check)


def enabled():
    return os.environ.get(ENV, '1').strip().lower() not in ('0', 'no', 'off', 'false')


def type_key(value):
    """A hashable description of ``value``'s numba type, or None where it has no AOT form."""
    if isinstance(value, np.ndarray):
        f = value.flags                  # the layout as numba's typeof maps it
        layout = 'C' if f.c_contiguous else 'F' if f.f_contiguous else 'A'
        return ('a', value.dtype.str, value.ndim, layout, f.writeable, f.aligned)
    if isinstance(value, bool):
        return 'b'
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return 'i' if isinstance(value, int) else ('s', value.dtype.str)
    if isinstance(value, (float, np.floating)):
        return 'f' if isinstance(value, float) else ('s', value.dtype.str)
    if isinstance(value, tuple):
        parts = tuple(type_key(v) for v in value)
        return None if None in parts else ('t',) + parts
    return None


def cache_dirs(source):
    """Directories searched for built modules, the first being where new ones go."""
    out = []
    numba_dir = os.environ.get('NUMBA_CACHE_DIR')
    if numba_dir:
        out.append(os.path.join(numba_dir, 'dmf_cpva_aot'))
    beside = os.path.join(os.path.dirname(os.path.abspath(source)), '__pycache__', 'aot')
    parent = os.path.dirname(beside)
    if os.access(parent if os.path.isdir(parent) else os.path.dirname(parent), os.W_OK):
        out.append(beside)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    out.append(os.path.join(base, 'dmf_cpva_ros', 'aot'))
    return out


def cpu_identity():
    """The processor the modules are built for, cheaply (no numba): the model name and the
    instruction-set flags of /proc/cpuinfo, or None where it cannot be read.  A module built
    for one processor's instruction set may crash on another (an illegal instruction), so
    the identity is part of every module's name, and without one the modules are built for
    the architecture's generic processor."""
    global _CPU
    if _CPU is False:
        _CPU = None
        try:
            with open('/proc/cpuinfo', 'rb') as fh:
                text = fh.read(65536).decode('ascii', 'replace')
            keep = {}
            for line in text.splitlines():
                key, _, value = line.partition(':')
                key = key.strip()
                if key in ('model name', 'flags', 'Features', 'CPU part') and key not in keep:
                    keep[key] = value.strip()
            if 'flags' in keep or 'Features' in keep:
                _CPU = hashlib.sha1(repr(sorted(keep.items())).encode()).hexdigest()[:16]
        except OSError:
            pass
    return _CPU


_CPU = False


def _numba_version():
    """The installed numba, without importing it (importlib.metadata took 0.2 s here): the
    path, size and time of its version file."""
    try:
        spec = importlib.util.find_spec('numba')
        path = os.path.join(os.path.dirname(spec.origin), '_version.py')
        st = os.stat(path)
        return f'{path}:{st.st_size}:{st.st_mtime_ns}'
    except Exception:            # noqa: BLE001 - any failure: a key that never matches a build
        return 'unknown'


class Entry:
    """One compiled function, called as the function itself.

    ``module``, ``name``: where the ``@njit`` dispatcher is (or, with ``factory``, a name for
    the modules and a callable returning the dispatcher); ``sources``: the files whose text
    the build depends on; ``restype``: the return type, evaluated in ``numba.types``
    (None: taken from a JIT compile of the same types first); ``flags``: numba compiler
    flags of the JIT decorator to keep (``error_model``, ``fastmath``)."""

    def __init__(self, module, name, sources, restype=None, factory=None, flags=None):
        self.module, self.name, self.restype = module, name, restype
        self.sources = list(sources)
        self.factory = factory
        self.flags = dict(flags or {})
        self._fns = {}
        self._stamp = None

    def __call__(self, *args):
        return self.resolve(*args)(*args)

    def resolve(self, *args):
        """The compiled function for these arguments' types.  For a caller that passes the
        same types on every call (arrays it owns, inputs it normalises) and so may skip the
        check per call; any other caller calls the entry itself."""
        key = tuple(type_key(a) for a in args)
        fn = self._fns.get(key)
        if fn is None:
            fn = self._fns[key] = self._resolve(key, args)
        return fn

    # -- finding, building, loading ----------------------------------------------------------
    def jit(self):
        """The numba dispatcher itself (imports numba)."""
        if self.factory is not None:
            return self.factory()
        return getattr(importlib.import_module(self.module), self.name)

    def stamp(self):
        if self._stamp is None:
            h = hashlib.sha1()
            for path in self.sources:
                with open(path, 'rb') as fh:
                    h.update(fh.read())
            h.update(f'{_numba_version()}|{sys.version}|{sys.platform}|{EXT}|'
                     f'{sorted(self.flags.items())}|{self.restype}|{cpu_identity()}|'
                     f'{os.environ.get("NUMBA_CPU_NAME")}|{os.environ.get("NUMBA_CPU_FEATURES")}'
                     .encode())
            self._stamp = h.hexdigest()
        return self._stamp

    def _prefix(self):
        """The start of every module name of this entry built from its current sources (a
        cache shared by several checkouts holds the other versions' modules too)."""
        return f'{self.name}_{self.stamp()[:8]}_'

    def module_name(self, key):
        digest = hashlib.sha1(f'{self.stamp()}|{self.module}.{self.name}|{key!r}'.encode())
        return f'{self._prefix()}{digest.hexdigest()[:16]}'

    def is_built(self):
        """Whether some module of this entry, from these sources, exists already (a cheap
        'warm cache' check: the argument types are not known yet)."""
        prefix = self._prefix()
        for d in cache_dirs(self.sources[0]):
            try:
                if any(f.startswith(prefix) and f.endswith(EXT) for f in os.listdir(d)):
                    return True
            except OSError:
                continue
        return False

    def _resolve(self, key, args):
        if None in key or not enabled():
            return self.jit()
        name = self.module_name(key)
        path = self._find(name)
        if path is None:
            for check in list(_checks):      # a node stopped meanwhile: no further build
                check()
            path = self._build(name, args)
        if path is None:
            return self.jit()
        mod = _loaded.get(name) or _load(name, path)
        return getattr(mod, self.name)

    def _find(self, name):
        for d in cache_dirs(self.sources[0]):
            path = os.path.join(d, name + EXT)
            if os.path.exists(path):
                return path
        return None

    def _build(self, name, args):
        for d in cache_dirs(self.sources[0]):
            try:
                os.makedirs(d, exist_ok=True)
                lock = open(os.path.join(d, name + '.lock'), 'w')
            except OSError:
                continue
            with lock:
                import fcntl
                fcntl.flock(lock, fcntl.LOCK_EX)
                path = os.path.join(d, name + EXT)
                if os.path.exists(path):             # built meanwhile by another process
                    return path
                failed = os.path.join(d, name + '.failed')
                if os.path.exists(failed):
                    return None
                try:
                    self._compile(name, args, d, path)
                    return path
                except Exception as exc:             # noqa: BLE001 - fall back to the JIT
                    reason = ' '.join(str(exc).split())[:300] or type(exc).__name__
                    with open(failed, 'w') as fh:
                        fh.write(reason + '\n')
                    print(f'dmf-cpva: ahead-of-time build of {self.name} failed ({reason}); '
                          f'using numba JIT', file=sys.stderr)
                    return None
        return None

    def _compile(self, name, args, d, path):
        import shutil

        import numba
        from numba import types
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            import numba.core.codegen
            from numba.pycc import CC
            import numba.pycc.compiler as pcc
            argtypes = [numba.typeof(a) for a in args]
            disp = self.jit()
            if self.restype is None:
                disp.compile(tuple(argtypes))
                restype = disp.overloads[tuple(argtypes)].signature.return_type
            else:
                restype = eval(self.restype, {}, vars(types))  # noqa: S307 - our constant
            cc = CC(name)
            cc.verbose = False
            host = cpu_identity() is not None
            if self.flags.get('nrt') is False:
                cc.use_nrt = False
            tmp = tempfile.mkdtemp(prefix='build-', dir=d)
            flags, base = self.flags, pcc.Flags
            codegen = numba.core.codegen.AOTCPUCodegen
            features = codegen._customize_tm_features

            class Flags(base):                 # pycc compiles with default flags otherwise
                def __init__(self, *a, **k):
                    super().__init__(*a, **k)
                    for key, value in flags.items():
                        setattr(self, key, value)
            try:
                cc.output_dir = tmp
                cc.export(self.name, restype(*argtypes))(disp.py_func)
                pcc.Flags = Flags
                if host:
                    # this processor's model and the features it reports, as the JIT
                    # compiles (pycc's default, the generic processor, has SSE2 only: the
                    # kernels' vector loops ran 10 - 15 % slower than under the JIT here)
                    cc.target_cpu = 'host'
                    codegen._customize_tm_features = codegen._get_host_cpu_features
                try:
                    cc.compile()
                finally:
                    pcc.Flags = base
                    codegen._customize_tm_features = features
                built = [f for f in os.listdir(tmp) if f.startswith(name) and f.endswith(EXT)]
                if not built:
                    raise RuntimeError('pycc wrote no module')
                os.replace(os.path.join(tmp, built[0]), path)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _loaded[name] = mod
    return mod

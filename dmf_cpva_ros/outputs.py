"""Output paths checked before any work is done: an ``--out`` that is a file where a directory
is wanted (or the reverse), under a file, empty, or not writable gets one line naming it, not
a traceback after minutes of computing.  Files are written atomically (:func:`atomic`: a
hidden temporary beside the target, renamed over it when complete), so an interrupted command
never leaves a half-written file under the final name; the command-line's signal handling
(:func:`handle_signals`) and what a command reports as kept on an interrupt (:data:`KEPT`)
live here too."""
import _thread
import contextlib
import errno
import os
import signal
import sys
import threading
import time

from .errors import BagError, DmfCpvaError, Interrupted


def _writable_parent(path, flag, shown=None):
    """The nearest existing ancestor of ``path`` must be a directory we can create files in;
    errors name ``shown`` (what the user gave), else ``path``."""
    shown = path if shown is None else shown
    # walked up on the path as given, so that a relative one is named relative (as shown)
    parent = os.path.dirname(path) or os.curdir
    while not os.path.exists(parent):
        parent = os.path.dirname(parent) or os.curdir
    if not os.path.isdir(parent):
        raise DmfCpvaError(f'{flag} {shown}: {parent} is a file, not a directory')
    probe = os.path.join(parent, f'.dmf_cpva_write_test_{os.getpid()}')
    try:
        with open(probe, 'w'):
            pass
        os.remove(probe)
    except OSError as err:
        raise DmfCpvaError(f'{flag} {shown}: cannot write into {parent} ({err.strerror})') \
            from None


def output_dir(path, flag='--out'):
    """Check (and create) an output directory; return it."""
    if not path or not str(path).strip():
        raise DmfCpvaError(f'{flag}: empty path; expected an output directory')
    if os.path.exists(path) and not os.path.isdir(path):
        raise DmfCpvaError(f'{flag} {path}: exists and is a file; expected a directory')
    _writable_parent(os.path.join(path, 'x'), flag, path)
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise DmfCpvaError(f'{flag} {path}: cannot create the directory ({err.strerror})') \
            from None
    return path


def output_file(path, flag='--out', suffixes=None):
    """Check an output file name (its suffix among ``suffixes`` if given); create its
    directory; return it."""
    if not path or not str(path).strip():
        raise DmfCpvaError(f'{flag}: empty path; expected an output file')
    if os.path.isdir(path):
        raise DmfCpvaError(f'{flag} {path}: is a directory; expected a file name')
    if suffixes and not str(path).lower().endswith(tuple(suffixes)):
        raise DmfCpvaError(f'{flag} {path}: expected a file name ending in '
                           f'{" or ".join(suffixes)}')
    _writable_parent(path, flag)
    parent = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(parent, exist_ok=True)
    except OSError as err:
        raise DmfCpvaError(f'{flag} {path}: cannot create {parent} ({err.strerror})') from None
    return path


def input_dir(path, flag):
    """A directory the user names as input (``--config-dir``) must exist."""
    if path is not None and not os.path.isdir(path):
        what = 'is a file' if os.path.exists(path) else 'does not exist'
        raise DmfCpvaError(f'{flag} {path}: {what}; expected a directory of chain configs')
    return path


def new_dir(path, flag='--out', force=False, inputs=()):
    """A directory to be created (a bag): not empty, not a file, not existing unless
    ``force`` (and then only a bag, see :func:`replaceable_bag`), in a writable place."""
    if not path or not str(path).strip():
        raise DmfCpvaError(f'{flag}: empty path; expected a directory to create')
    if os.path.exists(path) and not os.path.isdir(path):
        raise DmfCpvaError(f'{flag} {path}: exists and is a file; expected a directory to '
                           f'create')
    if os.path.isdir(path) and not force:
        raise DmfCpvaError(f'{flag} {path} exists already (--force to overwrite)')
    if os.path.isdir(path):
        replaceable_bag(path, flag, inputs)
    _writable_parent(os.path.join(path, 'x') if os.path.isdir(path) else path, flag, path)
    return path


# what a bag directory holds (rosbag2's files, their zstd, sqlite3's side files)
BAG_FILE_ENDINGS = ('.mcap', '.db3', '.zstd', '.db3-shm', '.db3-wal', '.db3-journal')


def _inside(path, folder):
    """Whether ``path`` is ``folder`` or lies under it (symbolic links resolved)."""
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def replaceable_bag(path, flag='--out', inputs=()):
    """An existing directory that ``--force`` may delete and replace: never one that holds an
    input of the command or the current directory, and only a bag (``metadata.yaml``,
    ``.mcap`` / ``.db3`` files) or an empty directory, never a directory of other files."""
    for src in inputs:
        if src and os.path.exists(src) and _inside(src, path):
            raise DmfCpvaError(f'{flag} {path}: holds the input {src}; --force would delete '
                               f'it: choose a new directory')
    if _inside(os.getcwd(), path):
        raise DmfCpvaError(f'{flag} {path}: holds the current directory; --force would '
                           f'delete it: choose a new directory')
    try:
        entries = sorted(os.listdir(path))
    except OSError as err:
        raise DmfCpvaError(f'{flag} {path}: cannot be read ({err.strerror})') from None
    other = [e for e in entries
             if not (os.path.isfile(os.path.join(path, e))
                     and (e == 'metadata.yaml' or e.endswith(BAG_FILE_ENDINGS)))]
    if other:
        shown = ', '.join(other[:3]) + (f', ... ({len(other) - 3} more)' if len(other) > 3
                                        else '')
        raise DmfCpvaError(f'{flag} {path}: not a bag (it holds {shown}); --force replaces '
                           f'only a bag directory: choose a new directory')
    return path


@contextlib.contextmanager
def staged_dir(path):
    """Write a directory (a bag) under a hidden temporary beside it, ``.NAME.partial-XXXX/NAME``
    (the same base name: a bag names its files after its directory), and put it in place of
    ``path`` only when the block ends without an error: a failed or interrupted write leaves
    the earlier ``path`` as it was and nothing else behind."""
    import shutil
    import tempfile
    shown, path = path, os.path.abspath(path)
    parent, base = os.path.split(path)
    os.makedirs(parent, exist_ok=True)
    try:
        tmp = tempfile.mkdtemp(prefix=f'.{base}.partial-', dir=parent)
    except OSError as err:
        raise DmfCpvaError(f'{shown}: cannot create a directory in {parent} '
                           f'({err.strerror})') from None
    try:
        staged = os.path.join(tmp, base)
        try:
            yield staged
        except (OSError, DmfCpvaError) as err:
            # a full disk while the bag was written: the writer's error named the temporary
            # and what it kept there ("the bag keeps the 509 of 636 messages ... readable as
            # it is"), which is removed below; said of the bag asked for instead
            cause = err if isinstance(err, OSError) else getattr(err, 'oserror', None)
            if cause is None or (isinstance(err, DmfCpvaError) and staged not in str(err)):
                raise
            earlier = '; the earlier one left as it was' if os.path.exists(path) else ''
            raise BagError(f'{shown}: writing failed ({cause.strerror or cause}); no bag '
                           f'was written under that name{earlier}') from None
        if os.path.exists(path):
            shutil.rmtree(path)
        os.rename(staged, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def not_an_input(path, inputs, flag='--out'):
    """An output file must not be one of the command's inputs (``track run.mf4 --out
    run.mf4`` would replace the recording by its results)."""
    for src in inputs:
        if src and os.path.isfile(src) and os.path.exists(path) and \
                os.path.samefile(src, path):
            raise DmfCpvaError(f'{flag} {path}: is the input {src}; the results would '
                               f'replace it: choose another file name')
    return path


# ---------------------------------------------------------------------------------------------
# atomic files
# ---------------------------------------------------------------------------------------------
def partial_name(path):
    """The temporary a file is written under: hidden, beside it, with its suffix (matplotlib
    and numpy pick the format by the suffix): ``out/.report.partial-PID.md``."""
    folder, base = os.path.split(path)
    stem, ext = os.path.splitext(base)
    return os.path.join(folder, f'.{stem}.partial-{os.getpid()}{ext}')


@contextlib.contextmanager
def atomic(path, report=True):
    """``with atomic(path) as tmp: write tmp`` - ``path`` appears only complete (renamed over
    any old one when the block ends without an exception); on an exception (an interrupt
    included) the temporary is removed and an old ``path`` stays as it was.  ``report``:
    named among what an interrupt kept (not for a file that only accompanies another)."""
    tmp = partial_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
        if report:
            kept(path)
    except OSError as err:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        if err.filename not in (None, tmp):
            raise
        # a write that failed without a name (a full disk, a file size limit: "File too
        # large") is named with the output it was for
        raise DmfCpvaError(f'{path}: writing failed ({err.strerror or err}); nothing was '
                           f'written under that name') from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


@contextlib.contextmanager
def atomic_set(paths):
    """``with atomic_set([result, figure]) as (tmp_result, tmp_figure): write them`` - files
    that belong together (a result and its figure) appear together: each written under its
    temporary, all renamed in one block a signal cannot cut (it takes effect after the last
    rename, and the line it prints names them kept); on an exception (an interrupt included)
    the temporaries are removed and the old files stay as they were, the old pair."""
    tmps = [partial_name(p) for p in paths]
    try:
        yield tmps
        with signals_deferred():
            for tmp, path in zip(tmps, paths):
                os.replace(tmp, path)
                kept(path)
    except BaseException as err:
        for tmp in tmps:
            with contextlib.suppress(OSError):
                os.remove(tmp)
        if isinstance(err, OSError) and err.filename is None:
            # a write that failed without a name (a full disk) named with its outputs
            raise DmfCpvaError(f'{", ".join(map(str, paths))}: writing failed '
                               f'({err.strerror or err}); nothing was written under those '
                               f'names') from None
        if isinstance(err, DmfCpvaError) and any(t in str(err) for t in tmps):
            text = str(err)                     # a writer's error names the output, not
            for tmp, path in zip(tmps, paths):  # its temporary
                text = text.replace(tmp, str(path))
            raise DmfCpvaError(text) from None
        raise


def atomic_open(path, mode='w', report=True, **kw):
    """``open`` for writing whose file appears under ``path`` only when closed complete."""
    @contextlib.contextmanager
    def opened():
        with atomic(path, report) as tmp, open(tmp, mode, **kw) as fh:
            yield fh
    return opened()


def savefig(fig, path, **kw):
    """``fig.savefig`` through a temporary (a figure interrupted while drawn is not left)."""
    with atomic(path) as tmp:
        fig.savefig(tmp, **kw)


# ---------------------------------------------------------------------------------------------
# signals
# ---------------------------------------------------------------------------------------------
KEPT = []            # what a command completed so far, for the interrupt's line ("kept: ...")
_state = {'stopping': None, 'deferred': 0, 'pending': None, 'told': False, 'watchdog': False,
          'finished': False, 'seen': 0, 'deliverer': None}
# A command still running this long after its interrupt has lost it: a library that made an
# ImportError of the KeyboardInterrupt raised in its C import, and caught that as an optional
# dependency missing, runs on (a second Ctrl-C only says "still stopping").  The cleanup of an
# interrupt takes at most about 10 s (children are killed after 10 s).
WATCHDOG_S = 30.0
# SIGHUP (the terminal or ssh session closed) is taken as SIGTERM
SIGNAL_NAMES = {signal.SIGINT: 'SIGINT', signal.SIGTERM: 'SIGTERM', signal.SIGHUP: 'SIGHUP'}
HANDLED = tuple(SIGNAL_NAMES)


def say(msg):
    """A progress line on stderr, written whole: print writes a line and its newline apart,
    and an interrupt between the two glued the interrupted line to it ("... about 24 s
    left)dmf-cpva: interrupted (SIGINT); ...", a loaded CI run).

    A reader that went away (`dmf-cpva sweep SPEC 2>&1 | less` quit, `| head`, the terminal
    closed: EPIPE, EIO) does not stop the work: the progress goes to /dev/null from then on.
    The BrokenPipeError had reached the CLI, which ends `modal | head` with status 0, and a
    sweep stopped after a screenful of cases as if it had finished (no sweep.csv)."""
    write_line(msg, sys.stderr)


def reader_gone(stream, err):
    """Whether ``err``, raised by a write to ``stream``, says nobody reads it any more: the
    terminal closed (EIO; its SIGHUP comes with it) or the pipe's reader ended (EPIPE).  Then
    the descriptor is pointed at /dev/null, so that what the process still writes (its closing
    line, the interpreter's last flush) goes nowhere instead of raising: a closed terminal
    ended ``dmf-cpva study`` with status 1 instead of 129, ``view`` with 1 instead of 0."""
    if getattr(err, 'errno', None) not in (errno.EIO, errno.EPIPE):
        return False
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, stream.fileno())
        os.close(null)
        stream.flush()                    # the text it held goes to /dev/null
    except (OSError, ValueError, AttributeError):
        pass
    return True


def write_line(text, stream):
    """A line on ``stream``, written whole, and dropped (with all that follows on it) if
    nobody can read it any more (:func:`reader_gone`): a progress line or a closing line."""
    try:
        stream.write(f'{text}\n')
        stream.flush()
    except OSError as err:
        if not reader_gone(stream, err):
            raise


def own_line(signum, stream):
    """'\n' before the line that ends a Ctrl-C in a terminal, which echoed '^C' and no newline
    ("^Cdmf-cpva: interrupted (SIGINT); ..."); '' for another signal or a pipe or file."""
    try:
        return '\n' if signum == signal.SIGINT and stream.isatty() else ''
    except (AttributeError, ValueError, OSError):      # closed, or no stream at all
        return ''


def kept(what):
    """Record a complete output (a file, a bag) for the line an interrupt prints."""
    KEPT.append(str(what))


def stopping():
    """The signal the command is stopping on (SIGINT / SIGTERM / SIGHUP), or None."""
    return _state['stopping']


def _on_signal(signum, frame):
    _state['seen'] += 1                           # for _deliver: this handler has run
    if _state['finished']:                        # the command is done, its outputs complete:
        os._exit(128 + signum)                    # its end, quietly (as the early handler's)
    if _state['stopping'] is not None:            # a second Ctrl-C while the first is handled
        if not _state['told']:
            _state['told'] = True
            os.write(2, b'dmf-cpva: still stopping (ending child processes, removing partial '
                        b'files; at most about 10 s) ...\n')
        return
    if _state['deferred']:                        # finishing a set of files: right after it
        _state['pending'] = signum
        return
    if _runs_in(frame, _unraisable):
        # the interrupt delivered again (_deliver) arrived while the unraisable hook still
        # runs (a loaded machine: the delivery fired while the hook started its thread):
        # raised here it is "Exception ignored in sys.unraisablehook" and lost, the command
        # running on to its watchdog.  The deliverer sends it once more, later (one started
        # here for a first signal that came while another tool's unraisable hook ran)
        if _state['deliverer'] is None:
            _start_deliverer(signum)
        return
    _stop(signum)


def _runs_in(frame, func):
    """Whether ``frame`` or one of its callers runs ``func``."""
    while frame is not None:
        if frame.f_code is func.__code__:
            return True
        frame = frame.f_back
    return False


REDELIVER_S = 0.001     # [s] between the tries of delivering an interrupt again
_delivery = threading.Lock()


def _start_deliverer(signum):
    deliverer = threading.Thread(target=_deliver, args=(signum,), name='dmf-cpva-interrupt',
                                 daemon=True)
    _state['deliverer'] = deliverer           # before start: a signal inside start() sees it
    deliverer.start()


def _deliver(signum):
    """The thread that delivers an interrupt lost in an unraisable place to the main
    thread again: it sends it, waits until the main thread's handler has run, and sends it
    again until that handler took it (not inside the unraisable hook).  One try at a time,
    so a delivery is never seen twice (a second Ctrl-C)."""
    while not _state['finished']:
        time.sleep(REDELIVER_S)
        with _delivery:
            if _state['stopping'] == signum:          # taken by the main thread
                _state['deliverer'] = None
                return
        seen = _state['seen']
        _thread.interrupt_main(signum)
        while _state['seen'] == seen and not _state['finished']:
            time.sleep(REDELIVER_S or 0.0001)         # the main thread in a long C call


def _stop(signum):
    _state['stopping'] = signum
    if _state['watchdog']:
        timer = threading.Timer(WATCHDOG_S, _lost, (signum,))
        timer.daemon = True
        timer.start()
        _state['timer'] = timer
    raise Interrupted(signum)


def _unraisable(info):
    """``sys.unraisablehook`` while the handlers are in.  The handler's Interrupted, raised
    where Python cannot propagate an exception (a weakref callback: a Ctrl-C 30 ms into
    dmf-cpva's imports landed in importlib's module-lock clean-up; a ``__del__``), was
    printed as "Exception ignored in ..." with its traceback and then lost: the command ran
    on until the watchdog ended it 30 s later.  It is delivered again instead, silently, to
    the main thread by :func:`_deliver`, once that callback and this hook have returned (if
    it lands in another such place, again).  Anything else goes to the hook that was there
    before."""
    exc = info.exc_value
    if isinstance(exc, Interrupted) and _state['stopping'] == exc.signum:
        timer = _state.pop('timer', None)
        if timer is not None:
            timer.cancel()
        with _delivery:
            _state['stopping'] = None
            if _state['deliverer'] is None:
                _start_deliverer(exc.signum)
        return
    _hooks['unraisable'](info)


_hooks = {'unraisable': sys.unraisablehook}


def finished():
    """The command itself (not a caller in Python) is done and is putting its handlers back:
    a signal now ends the process quietly with 128 + signum (its Interrupted, raised while the
    handlers were put back, was a traceback and status 1)."""
    _state['finished'] = True


def release_signals():
    """The end of a command: the unraisable hook that was there before is back (the caller
    restores its signal handlers)."""
    if sys.unraisablehook is _unraisable:
        sys.unraisablehook = _hooks['unraisable']


def _lost(signum):
    name = SIGNAL_NAMES.get(signum, f'signal {signum}')
    os.write(2, f'dmf-cpva: interrupted ({name}); still running {WATCHDOG_S:g} s after the '
                f'signal (the interrupt was lost inside a library): ended now\n'.encode())
    os._exit(128 + signum)


def handle_signals(watchdog=False):
    """SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread (once: a second
    signal while the command cleans up is noted, not acted on, so child processes are still
    ended and temporaries removed).  A SIGINT ignored on entry (a job started in the
    background by a shell without job control: `dmf-cpva view BAG &` in a script) is taken
    all the same, as the nodes take it: a script or supervisor that sends it means it; a
    SIGHUP ignored on entry (nohup) stays ignored.
    ``watchdog`` (the command itself, not a caller in Python): a command still running
    :data:`WATCHDOG_S` after the interrupt ends then."""
    _state.update(stopping=None, deferred=0, pending=None, told=False, watchdog=watchdog,
                  finished=False, seen=0, deliverer=None)
    KEPT.clear()
    if sys.unraisablehook is not _unraisable:
        _hooks['unraisable'] = sys.unraisablehook
        sys.unraisablehook = _unraisable
    for sig in HANDLED:
        if sig == signal.SIGHUP and signal.getsignal(sig) is signal.SIG_IGN:
            continue                                          # nohup: SIGHUP stays ignored
        signal.signal(sig, _on_signal)


@contextlib.contextmanager
def signals_deferred():
    """A block that must not be cut (renaming a set of files that belong together): a signal
    arriving inside takes effect when the block ends."""
    _state['deferred'] += 1
    try:
        yield
    finally:
        _state['deferred'] -= 1
    if not _state['deferred'] and _state['pending'] is not None:
        signum, _state['pending'] = _state['pending'], None
        _stop(signum)


def worker_signals():
    """Initializer of pool worker processes: they ignore SIGINT and SIGHUP (a Ctrl-C or a
    closed terminal reaches every process of the terminal's group; the parent alone decides,
    and ends them) and die on SIGTERM (what the parent sends them on an interrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def stop_pool(pool, procs=()):
    """End a ProcessPoolExecutor now: running cases terminated (SIGTERM, then SIGKILL), pending
    ones cancelled, the pool shut down without waiting for its manager thread.  ``procs``:
    worker processes the caller remembered that the pool may have dropped already, ended
    and joined too (their exit status then readable)."""
    import threading
    manager = getattr(pool, '_executor_manager_thread', None)
    hook = threading.excepthook

    def quiet(args):                  # the manager thread trips over the ended workers
        if args.thread is not manager:
            hook(args)
    threading.excepthook = quiet
    known = list((getattr(pool, '_processes', None) or {}).values())
    procs = known + [p for p in procs if p not in known]
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(10)
            if proc.is_alive():
                proc.kill()
                proc.join(5)
    # not joined: a worker ended while it sent a result leaves the pool's manager thread in a
    # read that never returns (the command exits through os._exit: cli.main)
    pool.shutdown(wait=False, cancel_futures=True)
    # the manager thread of a broken pool ends soon and closes its wake-up pipe; that close
    # raced with concurrent.futures' exit hook, which writes to the pipe unguarded (Python
    # 3.11: "OSError: [Errno 9] Bad file descriptor" printed after the one-line error, one
    # loaded run in four).  Waited for briefly, so the close comes first; one stuck in a read
    # (above) is left.  Not on an interrupt of the command itself: it ends through os._exit,
    # no exit hook runs, and the 5 s of a stuck thread were 5 s between Ctrl-C and the end
    # (study --workers 2, 2 interrupts in 12)
    interrupted = _state['stopping'] is not None and _state['watchdog']
    if manager is not None and manager.is_alive() and not interrupted:
        manager.join(5.0)

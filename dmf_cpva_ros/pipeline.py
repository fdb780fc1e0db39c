"""Launch-free orchestration: the nodes as separate processes from their console scripts.

Used by ``dmf-cpva vehicle-tests`` (the live demo: simulator, tracker and recorder as three
processes, the attenuation tables printed beside the paper's), ``dmf-cpva replay`` and the
process tests.  Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
and every run gets its own ``ROS_DOMAIN_ID``.
"""
import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from . import domains
from .errors import DmfCpvaError
from .outputs import kept, signals_deferred

VEHICLE_TESTS = (
    ('idle_dmf', 'idle_dmf.yaml', 'idle', 'dmf'),
    ('idle_bifilar', 'idle_bifilar.yaml', 'idle', 'bifilar'),
    ('runup_dmf', 'driving_dmf.yaml', 'runup', 'dmf'),
    ('runup_bifilar', 'driving_bifilar.yaml', 'runup', 'bifilar'),
)
BAG_TOPICS = ['/dmf/speeds', '/dmf/true_accel', '/clock']
PARTIAL = '.partial'      # an interrupted or failed vehicle test's recording: NAME.partial


def executable(name):
    """The console script next to this interpreter (venv or colcon install), else on PATH."""
    here = os.path.dirname(sys.executable)
    for cand in (os.path.join(here, name),
                 os.path.join(here, '..', 'lib', 'dmf_cpva_ros', name)):
        if os.path.isfile(cand):
            return [cand]
    found = shutil.which(name)
    if found:
        return [found]
    module = {'dmf-cpva': 'dmf_cpva_ros.cli'}.get(name, f'dmf_cpva_ros.nodes.{name}')
    return [sys.executable, '-m', module]


def ros_env(domain, log_dir=None):
    """The children's environment: localhost discovery, the given ROS_DOMAIN_ID."""
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(int(domain))
    env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['ROS_LOG_DIR'] = log_dir or os.path.join(tempfile.gettempdir(), 'dmf_cpva_ros_log')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def params(**kw):
    out = ['--ros-args']
    for k, v in kw.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        elif isinstance(v, (list, tuple)):
            v = '[' + ','.join(f'"{x}"' if isinstance(x, str) else repr(x) for x in v) + ']'
        elif isinstance(v, str):
            v = "'" + v.replace("'", "''") + "'"      # YAML: '' is the empty string
        out += ['-p', f'{k}:={v}']
    return out


class StuckStart(DmfCpvaError):
    """A node that printed nothing long after its start (stuck before its first line)."""


# [s] after its start by which a node that speaks at once (the simulator, the tracker, the
# player: a line before any wait or compilation) has said something.  Seen once, under a
# loaded CI run with other ROS jobs on the machine: a tracker silent for the whole 600 s
# of a vehicle test, its ROS log opened, no line (in its DDS participant's creation, as
# far as could be told), the simulator waiting for it
STUCK_S = 180.0


class Proc:
    """A node process with its output captured in a file.  ``prompt``: it prints a line soon
    after its start (a recorder says nothing until a publisher appears)."""

    def __init__(self, name, args, env, log_dir, prompt=True):
        self.name = name
        self.prompt = prompt
        self.started = time.monotonic()
        self.log = os.path.join(log_dir, f'{name}.log')
        self._fh = open(self.log, 'w')
        self._read = 0            # bytes of the log new_lines() has handed out
        self.spoke = False        # a line that is not blank seen by new_lines()
        # a signal inside Popen would leave the child running with nobody to stop it: it acts
        # once the process is known to the started() block that stops it
        with signals_deferred():
            self.popen = subprocess.Popen(executable(name) + args, env=env, stdout=self._fh,
                                          stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            if _STARTING:
                _STARTING[-1].append(self)

    def poll(self):
        return self.popen.poll()

    def wait(self, timeout):
        """The exit status; on the deadline the process is stopped and a DmfCpvaError says
        what it said last."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise DmfCpvaError(f'{self.name} did not finish within {timeout:.0f} s; last said: '
                               f'{self.last_line()} (see {self.log})') from None
        finally:
            self._fh.flush()

    def stop(self):
        """SIGINT, then SIGKILL if it does not end within 10 s."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._fh.flush()

    def stack(self):
        """The innermost frame of the main thread of a running process, from the stack it
        prints on SIGUSR1 (faulthandler, registered by the package's first lines), or ''."""
        if self.popen.poll() is not None:
            return ''
        before = len(self.output())
        try:
            self.popen.send_signal(signal.SIGUSR1)
        except OSError:
            return ''
        end = time.monotonic() + 3.0
        while time.monotonic() < end and len(self.output()) == before:
            time.sleep(0.05)
        dump = self.output()[before:].splitlines()
        current = next((k for k, ln in enumerate(dump) if ln.startswith('Current thread')),
                       None)
        if current is None:
            return ''
        frame = next((ln.strip() for ln in dump[current + 1:] if ln.strip().startswith('File')),
                     '')
        return frame

    def output(self):
        self._fh.flush()
        with open(self.log, encoding='utf-8', errors='replace') as fh:
            return fh.read()

    def new_lines(self):
        """The lines completed in the log since the last call (run_all scans each once; it
        read every child's whole log every 50 ms)."""
        self._fh.flush()
        with open(self.log, 'rb') as fh:
            fh.seek(self._read)
            data = fh.read()
        cut = data.rfind(b'\n') + 1
        self._read += cut
        lines = data[:cut].decode('utf-8', errors='replace').splitlines()
        self.spoke = self.spoke or any(ln.strip() for ln in lines)
        return lines

    def last_line(self):
        lines = [ln for ln in self.output().splitlines() if ln.strip()]
        return lines[-1][-300:] if lines else '(no output)'

    def failure_line(self):
        """Why a process failed: its last ``NAME: error: ...`` line (a node prints its
        closing summary after it, e.g. the player's count of what it replayed before a damaged
        chunk), else its last line."""
        mark = f'{self.name}: error:'
        errors = [ln for ln in self.output().splitlines() if ln.startswith(mark)]
        return errors[-1][-300:] if errors else self.last_line()


def run_all(procs, timeout, what, progress=None):
    """Wait until every process has ended, all within one overall deadline.  A process that
    fails ends the others; on the deadline all are stopped and the error says which were
    still running and what each said last.  Long silent steps of a child (compiling the
    model on a first run, waiting for subscribers) are passed on to ``progress``."""
    end = time.monotonic() + timeout
    told = set()
    try:
        while True:
            codes = [p.poll() for p in procs]    # before the reading: an end's last lines read
            for p in procs:                   # each line read once, as it is completed
                for line in p.new_lines():
                    if progress is None:
                        continue
                    said = line.split(']: ')[-1]
                    for needle in ('compiling the', 'waited '):
                        if (p.name, needle) not in told and needle in line:
                            told.add((p.name, needle))
                            progress(f'    {p.name}: {said}')
                    if ']: played ' in line:          # bag_player, every 5 s of a long play
                        progress(f'    {p.name}: {said}')
            for p, c in zip(procs, codes):
                if c not in (None, 0):
                    raise DmfCpvaError(f'{what}: {p.name} failed (exit {c}): '
                                       f'{p.failure_line()}'
                                       f'\n  (full log: {p.log})')
            if all(c == 0 for c in codes):
                return
            now = time.monotonic()
            for p, c in zip(procs, codes):
                if c is None and p.prompt and now - p.started > STUCK_S and not p.spoke:
                    frame = p.stack()
                    raise StuckStart(f'{what}: {p.name} printed nothing in {STUCK_S:.0f} s '
                                     f'after its start (stuck while starting'
                                     + (f', in {frame}' if frame else '')
                                     + f'; its log: {p.log})')
            if now > end:
                running = [p for p, c in zip(procs, codes) if c is None]
                said = '; '.join(f'{p.name} still running, last said: {p.last_line()}'
                                 + (f' (now in {frame})' if (frame := p.stack()) else '')
                                 for p in running)
                logs = os.path.dirname(procs[0].log)
                raise DmfCpvaError(f'{what}: not finished within {timeout:.0f} s: {said} '
                                   f'(logs: {logs})')
            time.sleep(0.05)
    finally:
        for p in procs:
            p.stop()


_STARTING = []          # the process lists of the started() blocks being run


@contextlib.contextmanager
def log_place(log_dir, prefix):
    """Where the processes write their logs: ``log_dir`` if given (made, and kept), else a
    temporary directory that is removed when the work succeeds and kept when it fails or
    is interrupted (the error names the logs in it).  (Every replay left one in /tmp.)"""
    if log_dir:
        os.makedirs(log_dir, exist_ok=True)
        yield log_dir
        return
    tmp = tempfile.mkdtemp(prefix=prefix)
    yield tmp
    shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def started():
    """``with started() as keep: a = keep(Proc(...)); ...`` - an interrupt (or a failure)
    while the processes are being started stops those already running."""
    procs = []
    _STARTING.append(procs)

    def keep(proc):                   # Proc registers itself (under deferred signals)
        return proc
    try:
        yield keep
    except BaseException:
        for p in procs:
            p.stop()
        raise
    finally:
        _STARTING.remove(procs)


def check(proc, code):
    if code != 0:
        raise DmfCpvaError(f'{proc.name} failed (exit {code}): {proc.failure_line()} '
                           f'(see {proc.log})')


def report_lines(text):
    """The tracker's closing summary and table (everything after its log lines)."""
    keep = [ln for ln in text.splitlines() if not ln.startswith('[')]
    return '\n'.join(ln for ln in keep if ln.strip())


def require_data(trk, what):
    """A run that produced no data is an error, naming what was missing."""
    text = trk.output()
    if 'order_tracker: 0 samples' in text or 'order_tracker:' not in text:
        # batches it dropped (another rate, a layout it cannot read): the first reason
        why = next((ln.split('dropped a message: ', 1)[1].strip() for ln in text.splitlines()
                    if 'dropped a message: ' in ln), '')
        raise DmfCpvaError(f'{what}: order_tracker received no speeds on /dmf/speeds'
                           + (f' it could use ({why})' if why else '') + f' (see {trk.log})')
    if ' 0 estimates' in text:
        raise DmfCpvaError(f'{what}: order_tracker made no estimate from the speeds it got '
                           f'(too short a run?) (see {trk.log})')


# Fallbacks only: a run ends when its source is done (exit_at_end), not on a timeout.
IDLE_FALLBACK = 60.0


def config_label(path):
    """A chain's name for a bag's metadata: its path below the nearest ``config`` directory
    (``calibrated/driving_dmf.yaml``, the identified chain, apart from the documented
    ``driving_dmf.yaml`` of the same name), else its file name."""
    parts = os.path.abspath(path).split(os.sep)
    if 'config' in parts[:-1]:
        k = len(parts) - 1 - parts[::-1].index('config')
        return '/'.join(parts[k + 1:])
    return os.path.basename(path)


def run_vehicle_test(config, profile, damper, bag, domain=None, rate=0.0, duration=0.0,
                     log_dir=None, timeout=600.0, extra_sim=None, progress=None):
    """Simulator + tracker + recorder as three processes; returns (tracker report, logs):
    the processes' logs and the tracker's orders.csv in ``log_dir``, ``{}`` without one
    (the temporary directory they were written to is gone then, as after every success).
    The recorder and the tracker start first; the simulator builds its model, waits until
    both are matched, runs the profile and waits for their acknowledgements; they end when
    its publishers are gone.  Everything within one deadline (``timeout`` s)."""
    keep = bool(log_dir)
    with log_place(log_dir, 'dmf_run_') as log_dir, \
            domains.lease() if domain is None else contextlib.nullcontext(domain) as held:
        env = ros_env(int(held), os.path.join(log_dir, 'ros'))
        what = f'vehicle test {os.path.basename(bag)}'
        custom = [f'damper={damper}', f'profile={profile}',
                  f'config={config_label(config)}']
        with started() as procs:
            rec = procs(Proc('bag_recorder', params(
                output=bag, topics=BAG_TOPICS, compression='zstd', chunk_size=262144,
                exit_on_idle=IDLE_FALLBACK, exit_at_end=True, custom_data=custom,
                use_sim_time=True), env, log_dir, prompt=False))
            trk = procs(Proc('order_tracker', params(
                damper=damper or 'none', report=profile, exit_on_idle=IDLE_FALLBACK,
                exit_at_end=True, report_csv=os.path.join(log_dir, 'orders.csv')),
                env, log_dir))
            sim = procs(Proc('powertrain_sim', params(
                config=config, profile=profile, rate=float(rate), duration=float(duration),
                wait_for=2, wait_timeout=timeout, **(extra_sim or {})), env, log_dir))
        run_all([sim, trk, rec], timeout, what, progress)
        require_data(trk, what)
        logs = {p.name: p.log for p in (sim, trk, rec)}
        logs['orders'] = os.path.join(log_dir, 'orders.csv')
        return report_lines(trk.output()), logs if keep else {}


def bag_labels(bag):
    """The damper and profile a bag was recorded with (its custom_data), else ('', 'auto')."""
    from .bag.reader import metadata_info
    try:
        info = metadata_info(bag)
    except UnicodeDecodeError:
        info = {}
    custom = (info.get('custom_data') if isinstance(info, dict) else None) or {}
    if not isinstance(custom, dict):
        custom = {}
    return custom.get('damper', ''), custom.get('profile', 'auto')


def _reliable_replay(bag, speeds_topic):
    """The player's override for a bag whose /dmf/speeds was recorded from best-effort
    publishers (a DAQ bridge with sensor-data QoS, another tool's recording): the player
    offers the recorded profile, as rosbag2 does, which the tracker's reliable request cannot
    match (the player waited 120 s, then named the RELIABILITY), and a best-effort stream at
    full speed loses batches (7200 of 36000 samples in a test).  The replay is offline, into
    our own tracker: the player offers reliable then, losing nothing."""
    from .bag.qos import adapt_offer_to_recorded_offers
    from .bag.reader import BagReader
    with BagReader(bag) as reader:
        info = reader.topic_info.get(speeds_topic)
    offer, _ = adapt_offer_to_recorded_offers(speeds_topic, info.qos if info else [])
    if offer and str(offer.get('reliability')).lower() == 'best_effort':
        return ['-p', f'qos_overrides.{BAG_TOPICS[0]}.publisher.reliability:=reliable']
    return []


def replay(bag, damper=None, profile=None, domain=None, rate=0.0, log_dir=None,
           timeout=600.0, record=None, speeds_topic=BAG_TOPICS[0], progress=None):
    """bag_player -> order_tracker (-> bag_recorder if ``record``); returns (the report,
    the processes' logs in ``log_dir``; ``{}`` without one: see ``log_place``).
    ``damper`` / ``profile`` default to what the bag's metadata says it was recorded with.
    ``rate`` 0 replays as fast as the tracker takes it (the player waits for acknowledgements).
    ``speeds_topic``: the bag's /dmf/speeds, e.g. /car1/dmf/speeds of a recording made in a
    namespace; the player publishes it remapped onto /dmf/speeds.  ``progress``: called with
    the player's lines of where the play is (every 5 s), and a first run's compilation."""
    if not os.path.exists(bag):
        raise DmfCpvaError(f'{bag}: no such bag (a bag directory or .mcap file)')
    rec_damper, rec_profile = bag_labels(bag) if os.path.isdir(bag) else ('', 'auto')
    damper = rec_damper if damper is None else damper
    profile = rec_profile if profile is None else profile

    def once(attempt):
        # the second attempt's logs beside the first's, which its error named
        logs = log_dir if attempt == 1 or not log_dir else os.path.join(log_dir, 'again')
        kept_logs = bool(logs)
        with log_place(logs, 'dmf_replay_') as logs, \
                domains.lease() if domain is None else contextlib.nullcontext(domain) as held:
            env = ros_env(int(held), os.path.join(logs, 'ros'))
            what = f'replay of {bag}'
            procs = []
            with started() as keep:
                if record:
                    procs.append(keep(Proc('bag_recorder', params(
                        output=record, topics=BAG_TOPICS, exit_on_idle=IDLE_FALLBACK,
                        exit_at_end=True), env, logs, prompt=False)))
                trk = keep(Proc('order_tracker', params(
                    damper=damper or 'none', report=profile, exit_on_idle=IDLE_FALLBACK,
                    exit_at_end=True, report_csv=os.path.join(logs, 'orders.csv')),
                    env, logs))
                remap = (['-r', f'{speeds_topic}:={BAG_TOPICS[0]}']
                         if speeds_topic != BAG_TOPICS[0] else [])
                ply = keep(Proc('bag_player', params(bag=bag, rate=float(rate),
                                                     topics=[speeds_topic],
                                                     wait_for=1 + bool(record)) + remap
                                + _reliable_replay(bag, speeds_topic),
                                env, logs))
            procs = [ply, trk] + procs
            run_all(procs, timeout, what, progress)
            require_data(trk, what)
            return (report_lines(trk.output()),
                    {p.name: p.log for p in procs} if kept_logs else {})

    def clear():
        if record and os.path.exists(record):
            shutil.rmtree(record)
    return again_if_stuck(once, 'replaying again', progress, clear)


def again_if_stuck(run, again, progress, clear):
    """``run(attempt)``, and once more if its first attempt raised StuckStart (a node that
    never came up: seen once in a loaded CI run); ``clear()`` first removes what the stuck
    attempt left, ``progress`` is told why (``again``: what is being done)."""
    from . import shm
    try:
        return run(1)
    except StuckStart as err:
        # a Fast DDS port file that a killed process left half-initialised hangs every
        # participant that opens it (the one cause found): gone once nobody holds it
        gone = shm.clean()
        if progress is not None:
            progress(f'    {err}; {again} (once'
                     + (f', {len(gone)} stale shared-memory file(s) of Fast DDS removed'
                        if gone else '') + ')')
        clear()
    return run(2)


def _set_aside(bag):
    """A vehicle test's recording cut by an interrupt or a failure: not the test's."""
    if os.path.exists(bag):
        os.rename(bag, bag + PARTIAL)
        kept(f'{bag}{PARTIAL} (the interrupted recording, incomplete)')


def vehicle_tests(out_dir, config_dir, rate=0.0, progress=print, domain=None):
    """The four recordings of the paper's vehicle test, made by the live pipeline."""
    import numpy as np

    from .paper.attenuation import estimates_from_rows, format_summary
    os.makedirs(out_dir, exist_ok=True)
    reports = {}
    estimates = {}
    for k, (name, cfg, profile, damper) in enumerate(VEHICLE_TESTS):
        bag = os.path.join(out_dir, name)
        for old in (bag, bag + PARTIAL):
            if os.path.exists(old):
                shutil.rmtree(old)
        progress(f'[{k + 1}/{len(VEHICLE_TESTS)}] {name}: powertrain_sim -> order_tracker + '
                 f'bag_recorder ...')
        t0 = time.monotonic()

        def once(attempt, cfg=cfg, profile=profile, damper=damper, bag=bag):
            # a failed attempt's logs stay where its error names them (log_place)
            with log_place(None, 'dmf_run_') as log_dir:
                text, logs = run_vehicle_test(os.path.join(config_dir, cfg), profile, damper,
                                              bag, domain=domain, rate=rate, log_dir=log_dir,
                                              progress=progress)
                rows = (np.loadtxt(logs['orders'], delimiter=',', skiprows=1, ndmin=2)
                        if os.path.isfile(logs['orders']) else None)
            return text, rows

        def clear(bag=bag):           # what the stuck attempt's recorder left
            if os.path.exists(bag):
                shutil.rmtree(bag)
        try:
            text, rows = again_if_stuck(once, f'running {name} again', progress, clear)
        except BaseException:         # interrupted or failed: the recording is not the test's
            _set_aside(bag)
            raise
        kept(bag)
        reports[name] = text
        if rows is not None:
            estimates[profile, damper] = estimates_from_rows(rows)
        progress(text)
        progress(f'    ({time.monotonic() - t0:.1f} s wall; bag {bag})')
    progress(format_summary(estimates))
    return reports

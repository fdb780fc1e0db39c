"""Run state of the dashboard: what the page shows, fed by estimates, speeds and diagnostics.

Pure Python + numpy, no rclpy: the ``order_dashboard`` node feeds it from its subscriptions,
``dmf-cpva view`` from a bag.  Thread-safe: producers call ``add_*`` from their thread, the
HTTP server's event streams wait on :attr:`State.cond` and take :meth:`State.payload`.

A *run* holds the estimates (one row of :func:`topics.order_fields` each, stamped with the
wall time the dashboard received it), the speed trace (one point per speed batch) and the
order map (amplitudes binned by rpm).  A new run starts when a stream's time goes back (or
jumps ahead past any window, :func:`..topics.run_break`), on
:meth:`State.reset` (the page's button) or when a run reaches ``max_points`` estimates or
speed points (its continuation); the previous run is kept for comparison.
"""
import math
import threading
import time

import numpy as np

from ..paper.attenuation import IDLE_RPM, PAPER_IDLE, PAPER_RUNUP, STEADY_SPAN_RPM
from ..topics import NEW_RUN_AHEAD, order_fields, run_break
from ..units import RAD_S_TO_RPM

DIAG_EXPIRE = 10.0     # [s] a diagnostic status not repeated for this long is dropped


def wall_ms():
    return time.time() * 1000.0


def monotonic_ms():
    return time.monotonic() * 1000.0


def finite(values):
    """A list of floats with NaN / inf as None (JSON has no NaN)."""
    return [float(v) if math.isfinite(v) else None for v in values]


class OrderMap:
    """Amplitude per order, averaged in rpm bins, for J8 and J10; bins carry a version so that
    only the changed ones are sent."""

    def __init__(self, orders, rpm_bin):
        self.orders = tuple(float(k) for k in orders)
        self.rpm_bin = float(rpm_bin)
        self.sums = {}       # bin -> [sum J8 (n), sum J10 (n), count]
        self.version = {}    # bin -> version of its last change
        self.count = 0

    def add(self, rpm, a8, a10, version):
        if not (math.isfinite(rpm) and rpm > 0):
            return
        b = int(rpm // self.rpm_bin)
        s = self.sums.get(b)
        if s is None:
            s = self.sums[b] = [np.zeros(len(self.orders)), np.zeros(len(self.orders)), 0]
        s[0] += a8
        s[1] += a10
        s[2] += 1
        self.version[b] = version
        self.count += 1

    def cells(self, since=-1):
        """[[rpm_lo, J8 means..., J10 means...], ...] of the bins changed after ``since``."""
        out = []
        for b in sorted(self.sums):
            if self.version[b] > since:
                s8, s10, n = self.sums[b]
                out.append([b * self.rpm_bin] + finite(s8 / n) + finite(s10 / n))
        return out


class Run:
    def __init__(self, run_id, label, orders, map_orders, rpm_bin, started):
        self.id = run_id
        self.label = label
        self.orders = tuple(orders)
        self.fields = order_fields(self.orders)
        self.started = started            # wall ms
        self.est = []                     # rows (lists, None for non-finite)
        self.recv = []                    # wall ms at which each row was received
        self.speed = []                   # [t_s, rpm primary, rpm gearbox]
        self.map = OrderMap(map_orders, rpm_bin)
        self.last_t = {}                  # stream -> last time stamp [s]

    def summary(self):
        return {'id': self.id, 'label': self.label, 'orders': list(self.orders),
                'fields': self.fields, 'started_ms': self.started,
                'map_orders': list(self.map.orders), 'rpm_bin': self.map.rpm_bin}

    def full(self):
        return dict(self.summary(), est=self.est, recv=self.recv, speed=self.speed,
                    map=self.map.cells())


def paper_points(damper):
    """The paper's vehicle-test values (paper/attenuation.py) for a named damper, else None;
    with the rule by which the tables tell a run-up from idle (``detect_condition``), so that
    the page marks the same points as ``dmf-cpva replay`` prints."""
    if damper not in PAPER_RUNUP:
        return None
    return {'damper': damper,
            'runup_attenuation_pct': [[rpm, pct] for rpm, pct in PAPER_RUNUP[damper].items()],
            'idle_attenuation_pct': dict(PAPER_IDLE[damper]),
            'steady_span_rpm': STEADY_SPAN_RPM, 'idle_rpm': list(IDLE_RPM)}


class State:
    """Everything the page shows; ``version`` counts changes."""

    def __init__(self, orders=(2.0,), damper='', map_orders=None, rpm_bin=50.0,
                 max_points=100000, stale_after=1.0, source='live', clock=wall_ms,
                 age_clock=None):
        self.orders = tuple(float(k) for k in orders)
        self.map_orders = tuple(float(k) for k in (map_orders or self.orders))
        self.rpm_bin = float(rpm_bin)
        self.max_points = int(max_points)
        self.stale_after = float(stale_after)
        self.damper = damper
        self.source = source
        self.clock = clock              # wall ms: the received stamps of the export
        # the streams' ages on a monotonic clock: with the wall clock a step back (NTP) showed
        # a stopped stream live again for as long as the step; a test's clock serves both
        self.age_clock = age_clock or (monotonic_ms if clock is wall_ms else clock)
        self.cond = threading.Condition()
        self.version = 0
        self.runs = []            # previous (kept for comparison) and current
        self.diagnostics = []     # the statuses shown: the latest of each name
        self._statuses = {}       # name -> (age-clock ms received, status)
        self.diag_version = 0
        self.last = {'orders': None, 'speeds': None, 'diagnostics': None}   # age-clock ms
        self.counts = {'estimates': 0, 'speed_batches': 0, 'diagnostics': 0, 'malformed': 0,
                       'runs': 0}
        self.errors = []          # last few problems with the input (shown on the page)
        self.finished = None      # what ended the input for good ('replay finished'), if so
        self._new_run('run 1')

    # -- runs -----------------------------------------------------------------------------
    def _new_run(self, label=None):
        self.counts['runs'] += 1
        run = Run(self.counts['runs'], label or f'run {self.counts["runs"]}', self.orders,
                  self.map_orders, self.rpm_bin, self.clock())
        self.runs = (self.runs[-1:] if self.runs else []) + [run]
        self.version += 1
        return run

    @property
    def current(self):
        return self.runs[-1]

    def reset(self, label=None):
        with self.cond:
            run = self._new_run(label)
            self.cond.notify_all()
            return run.id

    def _run_for(self, stream, t):
        """The run a sample of ``stream`` at time t belongs to: a new one if time went back
        or jumped ahead (:func:`..topics.run_break`; the map's tracker starts afresh with it)."""
        run = self.current
        how = run_break(run.last_t.get(stream), t)
        if how == 'jumped ahead' and any(abs(t - last) <= NEW_RUN_AHEAD for name, last in
                                         run.last_t.items() if name != stream):
            # another stream of the run went on through the hole (the speeds while the
            # tracker was restarted, 15 s down): this one was away, the run is the same one;
            # split there, the page's comparison run was the first half of the run-up
            how = None
        if how is not None:
            run = self._new_run()
        run.last_t[stream] = t
        return run

    def _error(self, text):
        self.counts['malformed'] += 1
        self.errors = (self.errors + [text])[-5:]

    # -- producers ------------------------------------------------------------------------
    def add_estimate(self, values, received=None):
        """One /dmf/orders estimate (a flat vector in the layout of topics.order_fields)."""
        values = list(np.asarray(values, dtype=float).ravel())
        with self.cond:
            now = self.clock() if received is None else received
            self.last['orders'] = self.age_clock()
            if len(values) != len(self.current.fields):
                self._error(f'/dmf/orders: {len(values)} fields, expected '
                            f'{len(self.current.fields)} for orders '
                            f"{list(self.orders)} (set the dashboard's orders parameter to "
                            f"the tracker's)")
                self.version += 1
                self.cond.notify_all()
                return
            run = self._run_for('orders', values[0])
            if len(run.est) >= self.max_points:
                last_t = run.last_t
                run = self._new_run(f'{run.label} (cont.)')
                run.last_t = dict(last_t)
            run.est.append(finite(values))
            run.recv.append(now)
            self.counts['estimates'] += 1
            self.version += 1
            self.cond.notify_all()

    def add_speeds(self, t, omega, received=None):
        """One speed batch: t (N,) [s], omega (2, N) [rad/s]; one trace point per batch."""
        t = np.asarray(t, dtype=float)
        omega = np.asarray(omega, dtype=float)
        if not len(t):
            return
        with self.cond:
            self.last['speeds'] = self.age_clock()
            run = self._run_for('speeds', float(t[0]))
            if len(run.speed) >= self.max_points:      # speeds without estimates: bounded too
                last_t = run.last_t
                run = self._new_run(f'{run.label} (cont.)')
                run.last_t = dict(last_t)
            run.last_t['speeds'] = float(t[-1])
            ok = np.isfinite(omega)        # a shaft without signal (a one-shaft bag): NaN, quietly
            rpm = np.where(ok.any(axis=1), np.where(ok, omega, 0.0).sum(axis=1) /
                           np.maximum(ok.sum(axis=1), 1), np.nan) * RAD_S_TO_RPM
            run.speed.append(finite([float(np.mean(t)), rpm[0], rpm[1]]))
            self.counts['speed_batches'] += 1
            self.version += 1
            self.cond.notify_all()
        return run

    def add_map_rows(self, run, rows):
        """Order-map estimates (rows of topics.order_fields for map_orders) of ``run``."""
        n = len(self.map_orders)
        with self.cond:
            if run not in self.runs:
                return
            for row in rows:
                if int(row[2]) != 0:
                    continue
                a8 = np.asarray(row[5::3][:n], dtype=float)
                a10 = np.asarray(row[6::3][:n], dtype=float)
                self.version += 1
                run.map.add(row[1], a8, a10, self.version)
            self.cond.notify_all()

    def finish(self, text):
        """The input has ended for good (a bag replayed to its end): the page says so instead
        of 'no data'."""
        with self.cond:
            self.finished = text
            self.version += 1
            self.cond.notify_all()

    def add_diagnostics(self, statuses, received=None):
        """statuses: [{'name', 'level', 'message', 'values': {key: text}}, ...]"""
        with self.cond:
            now = self.age_clock()
            self.last['diagnostics'] = now
            # every publisher's statuses (two trackers, in two namespaces, seen by a dashboard
            # in the root one), each replaced by its next; one silent for DIAG_EXPIRE is gone
            for st in statuses:
                self._statuses[st['name']] = (now, st)
            self._expire_diagnostics(now)
            self.diagnostics = [v[1] for v in self._statuses.values()]   # first seen first
            self.counts['diagnostics'] += 1
            self.version += 1
            self.diag_version = self.version
            self.cond.notify_all()

    def _expire_diagnostics(self, now=None):
        """Drop the statuses not repeated for DIAG_EXPIRE (cond held).  Also on every read:
        done on arrival only, the last statuses of the only tracker, killed, stayed in the
        table ('OK, receiving') for ever, since no other status ever came to drop them."""
        if self.finished:           # a bag replayed to its end: its last counters are its
            return                  # result, shown for as long as the page is
        now = self.age_clock() if now is None else now
        limit = max(DIAG_EXPIRE, 5.0 * self.stale_after) * 1000.0
        kept = {k: v for k, v in self._statuses.items() if now - v[0] <= limit}
        if len(kept) == len(self._statuses):
            return
        self._statuses = kept
        self.diagnostics = [v[1] for v in kept.values()]
        self.version += 1
        self.diag_version = self.version

    # -- consumers ------------------------------------------------------------------------
    def export_csv(self, which='current'):
        """(run label, CSV text) of the estimates of the current or the previous run, as
        plotted: one row per estimate in the layout of topics.order_fields (flagged ones
        too, with their flags), then the wall time the dashboard received it; NaN as
        'nan'.  None when there is no such run."""
        with self.cond:
            if which == 'previous':
                if len(self.runs) < 2:
                    return None
                run = self.runs[0]
            else:
                run = self.current
            rows = list(zip(run.est, run.recv))
            label, fields = run.label, list(run.fields)
        lines = [','.join(fields + ['received_unix_ms'])]
        for est, recv in rows:
            lines.append(','.join('nan' if v is None else repr(float(v)) for v in est)
                         + f',{recv!r}')
        return label, '\n'.join(lines) + '\n'

    def status(self):
        now = self.age_clock()
        streams = {}
        for name, last in self.last.items():
            age = None if last is None else (now - last) / 1000.0
            limit = self.stale_after * (3.0 if name == 'diagnostics' else 1.0)
            streams[name] = {'age_s': age,
                             'live': age is not None and age <= limit}
        # each status's age: the page marks one not repeated for as long as the diagnostics
        # stream takes to go stale as STALE (a killed tracker's last 'OK' is no news)
        ages = {name: (now - v[0]) / 1000.0 for name, v in self._statuses.items()}
        return {'now_ms': self.clock(), 'streams': streams, 'counts': dict(self.counts),
                'diag_age_s': ages,
                'errors': list(self.errors), 'source': self.source, 'damper': self.damper,
                'finished': self.finished,
                'stale_after_s': self.stale_after}

    def config(self):
        return {'orders': list(self.orders), 'map_orders': list(self.map_orders),
                'damper': self.damper, 'paper': paper_points(self.damper),
                'max_points': self.max_points, 'source': self.source,
                # a run whose clean estimates span less is at one speed: its order cuts are
                # drawn against time (as report.py draws idle), not piled up at one rpm
                'steady_span_rpm': STEADY_SPAN_RPM}

    def snapshot(self):
        with self.cond:
            return self._snapshot()

    def _snapshot(self):
        self._expire_diagnostics()
        return {'type': 'snapshot', 'config': self.config(),
                'runs': [r.full() for r in self.runs], 'diagnostics': self.diagnostics,
                'status': self.status(), 'version': self.version, 'sent_ms': self.clock()}

    def payload(self, cursor):
        """(event dict, new cursor): a snapshot for a new client or a new run, else the delta
        since ``cursor`` (a dict the caller keeps); call with :attr:`cond` held or not."""
        with self.cond:
            self._expire_diagnostics()
            run = self.current
            if not cursor or cursor.get('run') != run.id or \
                    cursor.get('prev') != self.runs[0].id:
                event = self._snapshot()
            else:
                event = {'type': 'delta', 'run': run.id,
                         'est': {'start': cursor['est'], 'rows': run.est[cursor['est']:],
                                 'recv': run.recv[cursor['est']:]},
                         'speed': {'start': cursor['speed'],
                                   'rows': run.speed[cursor['speed']:]},
                         'map': run.map.cells(cursor['map']),
                         'status': self.status(), 'version': self.version,
                         'sent_ms': self.clock()}
                if self.diag_version > cursor['diag']:
                    event['diagnostics'] = self.diagnostics
            new = {'run': run.id, 'prev': self.runs[0].id, 'est': len(run.est),
                   'speed': len(run.speed), 'map': self.version, 'diag': self.version}
            return event, new

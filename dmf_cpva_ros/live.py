"""The live simulator core: model + pickups + tacho, advanced chunk by chunk (no rclpy).

:class:`LiveSimulator` integrates the chain in short chunks, emulates the two magnetic pickups
(133 teeth on the primary flywheel, 60 on the gearbox input shaft, configurable) and the tacho
reconstruction, and hands out fixed-size batches of 2 kHz samples with exact time stamps, as
the vehicle test's SCADAS would record them, plus the model's true J8 / J10 accelerations on
the same grid for validation.  The ``powertrain_sim`` node only paces and publishes these.
"""
from dataclasses import dataclass
import math
import time

import numpy as np

from .errors import ConfigError, SignalError
from .measure.pickup import WheelSpec, edge_times
from .measure.tacho import TachoChannel
from .model.chain import Model, profile_table
from .units import RPM_TO_RAD_S


@dataclass
class Batch:
    t: np.ndarray          # [s], n samples at fs
    omega: np.ndarray      # (2, n) primary, gearbox [rad/s]
    flags: np.ndarray      # (2, n)
    accel_t: np.ndarray    # true accelerations' times [s]
    accel: np.ndarray      # (2, m) a_J8, a_J10 [rad/s^2]
    edges: tuple           # (primary edge times, gearbox edge times) since the last batch


TAIL = 0.05     # s the model runs beyond a finite profile's end (the tacho's look-ahead)


class _Fifo:
    """Parallel columns of pending samples: appended per chunk, taken per batch (views; one
    copy per append of what is left, no re-joining of pieces per batch)."""

    def __init__(self, ncols):
        self.cols = [np.zeros(0) for _ in range(ncols)]

    def __len__(self):
        return len(self.cols[0])

    def append(self, *new):
        if len(self.cols[0]):
            self.cols = [np.concatenate([c, x]) for c, x in zip(self.cols, new)]
        else:
            self.cols = list(new)

    def drop(self, m):
        if m:
            self.cols = [c[m:] for c in self.cols]

    def take(self, m):
        out = [c[:m] for c in self.cols]
        self.drop(m)
        return out


class LiveSimulator:
    """See module docstring.  ``profile``: idle | runup | steady | command."""

    def __init__(self, config, profile='runup', rpm=None, duration=None, wheels=None,
                 fs=2000.0, chunk=0.25, command_ramp_rpm_s=500.0):
        if profile not in ('idle', 'runup', 'steady', 'command'):
            raise ConfigError(f'profile {profile!r}: expected idle, runup, steady or command')
        self.config = config
        self.fs = float(fs)
        self.chunk = float(chunk)
        self.model = Model(config)
        self.eng = config.role('engine')
        self.gbx = config.role('gearbox')
        kind = 'steady' if profile == 'command' else profile
        times, speeds, amp, hz, default = profile_table(config, kind, rpm, duration)
        self.profile = profile
        self.duration = (duration if duration else (math.inf if profile in ('steady', 'command')
                                                    else default))
        # the published stream covers [0, duration): the model runs TAIL beyond it, so that
        # the tacho (edges to come, its filter's delay) delivers every sample before the end
        finite = math.isfinite(self.duration)
        self.end_index = int(round(self.duration * self.fs)) if finite else None
        self.t_end = self.duration + (TAIL if finite else 0.0)
        self.model.set_profile(times, speeds, amp, hz)
        self._prof = (times, speeds, amp, hz)
        self.model.reset(speeds[0])
        self.ramp = command_ramp_rpm_s * RPM_TO_RAD_S
        self.wheels = wheels or (WheelSpec(teeth=133, clock_hz=20e6, seed=1),
                                 WheelSpec(teeth=60, clock_hz=20e6, seed=2))
        self.tacho = [None, None]
        self._trigger = [{}, {}]
        self._rng = [np.random.default_rng(w.seed + 11) for w in self.wheels]
        self._last = None                    # last model sample (t, q8, w8, q10, w10)
        # pending output per channel (t, omega, flags, grid index) and true accelerations
        self._out = (_Fifo(4), _Fifo(4))
        self._acc = _Fifo(3)
        self._edges = [[], []]
        self.t_model = 0.0
        self.time_offset = 0.0      # added to every published time (repeated profiles)
        self.last_time = None       # time of the last sample handed out
        self.model_cpu = 0.0        # CPU [s] of this thread in the model's integration

    # -- run-time command -------------------------------------------------------------------
    def command(self, rpm):
        """Ramp the governed speed from where it is now to ``rpm`` at the command ramp rate."""
        if not (rpm > 0 and math.isfinite(rpm)):
            raise ConfigError(f'rpm {rpm!r}: expected a positive speed')
        w_now = float(np.interp(self.t_model, self._prof[0], self._prof[1]))
        w_new = rpm * RPM_TO_RAD_S
        t_ramp = max(abs(w_new - w_now) / self.ramp, 1e-3)
        t0 = self.t_model
        times = np.array([0.0, t0, t0 + t_ramp, t0 + t_ramp + 1.0]) if t0 > 0 else \
            np.array([0.0, t_ramp, t_ramp + 1.0])
        speeds = np.array([w_now, w_now, w_new, w_new]) if t0 > 0 else \
            np.array([w_now, w_new, w_new])
        self._prof = (times, speeds, 0.0, 0.0)
        self.model.set_profile(times, speeds)

    @property
    def finished(self):
        return self.t_model >= self.t_end

    # -- stepping -----------------------------------------------------------------------------
    def _advance(self):
        span = min(self.chunk, self.t_end - self.t_model)
        if span < 2.0 / self.config.solver['output_rate']:
            self.t_model = self.t_end
            return False
        c0 = time.thread_time()
        res = self.model.run(span)
        self.model_cpu += time.thread_time() - c0
        self.t_model = self.model.t
        if len(res.t) < 1:
            return False
        t = res.t
        cols = (res.q[:, self.eng], res.w[:, self.eng], res.q[:, self.gbx], res.w[:, self.gbx])
        if self._last is not None:
            t = np.concatenate([[self._last[0]], t])
            cols = tuple(np.concatenate([[self._last[k + 1]], c]) for k, c in enumerate(cols))
        self._last = (t[-1],) + tuple(c[-1] for c in cols)
        for ch, (q, w) in enumerate(((cols[0], cols[1]), (cols[2], cols[3]))):
            try:
                edges, tooth = edge_times(t, q, w, self.wheels[ch], rng=self._rng[ch],
                                          state=self._trigger[ch])
            except SignalError:
                if not np.any(np.diff(q) < 0):
                    raise
                raise SignalError(self._backwards(ch, t, q, w)) from None
            if not len(edges):
                continue
            self._edges[ch].append(edges)
            if self.tacho[ch] is None:
                self.tacho[ch] = TachoChannel(self.wheels[ch].teeth, fs=self.fs,
                                              tooth0=int(tooth[0]))
            self._out_channel(ch, *self.tacho[ch].push(edges))
        # true accelerations on the fs grid, stamped with the grid's times k / fs as the
        # speeds are (the solver's own times differ from them in the last bit: 1468 of a
        # run-up's 35983 /dmf/true_accel stamps were not those of their /dmf/speeds samples)
        x = res.t * self.fs
        on_grid = np.flatnonzero(np.abs(x - np.round(x)) < 1e-6)
        a = res.a[on_grid]
        self._acc.append(np.round(x[on_grid]) / self.fs, a[:, self.eng], a[:, self.gbx])
        return True

    SHAFTS = ('the primary flywheel (J8)', 'the gearbox input shaft (J10)')

    def _backwards(self, ch, t, q, w):
        """Which shaft turned backwards, when and how far: the pickup's bare 'the shaft turns
        backwards' named neither, and a user who gave ``rpm:=300`` (inside its range) to a
        driving chain, whose vibration there swings its shafts through zero, could not tell
        what to change."""
        k = int(np.argmax(np.diff(q) < 0))
        mean_rpm = (q[-1] - q[0]) / (t[-1] - t[0]) / RPM_TO_RAD_S
        return (f'{self.SHAFTS[ch]} turns backwards at t = {t[k]:.3f} s (speed down to '
                f'{w.min():.1f} rad/s, {mean_rpm:.0f} rpm on average over {t[0]:.3f} - '
                f'{t[-1]:.3f} s): its torsional '
                f'vibration exceeds its mean speed, which a tooth-wheel pickup cannot follow; '
                f'run {self.config.name} at a higher speed')

    def _out_channel(self, ch, t, w, f):
        if len(t):
            self._out[ch].append(t, w, f, np.round(t * self.fs).astype(np.int64))

    def next_batch(self, n):
        """Advance until ``n`` aligned samples of both channels exist; the last batch of a
        finite profile holds what is left before its end (fewer than ``n``); None after."""
        while True:
            usable, at_end = self._usable()
            if usable >= n or (at_end and usable > 0):
                return self._take(min(n, usable))
            if at_end:
                return None
            if not self._advance():
                usable, _ = self._usable()          # the model is done: the rest before the end
                return self._take(usable) if usable > 0 else None

    def next_batches(self, n):
        """:meth:`next_batch`, then every further batch of ``n`` the chunk it integrated
        already holds (no further integration): a list, empty after the end.  What a paced
        simulator prepares in one go, so that its wake-ups between only publish."""
        b = self.next_batch(n)
        out = [] if b is None else [b]
        while out:
            usable, at_end = self._usable()
            if not (usable >= n or (at_end and usable > 0)):
                break
            out.append(self._take(min(n, usable)))
        return out

    def _usable(self):
        """(aligned samples of both channels before the profile's end, whether the queue
        reaches the end already)."""
        q0, q1 = self._out
        if not (len(q0) and len(q1)):
            return 0, False
        # both channels from the same grid index on (the later start)
        k0, k1 = q0.cols[3][0], q1.cols[3][0]
        if k0 != k1:
            start = max(k0, k1)
            q0.drop(int(np.searchsorted(q0.cols[3], start)))
            q1.drop(int(np.searchsorted(q1.cols[3], start)))
            if not (len(q0) and len(q1)):
                return 0, False
        avail = min(len(q0), len(q1))
        if self.end_index is None:
            return avail, False
        before = int(np.searchsorted(q0.cols[3][:avail], self.end_index))
        return before, before < avail

    def _take(self, n):
        q0, q1 = self._out
        t0, w0, f0, k0 = q0.take(n)
        _, w1, f1, k1 = q1.take(n)
        assert np.array_equal(k0, k1), 'tacho grids out of step'
        batch_t = k0 / self.fs
        acc = self._acc
        # the true accelerations of this batch's samples: none from before its first one
        # (the model runs from t = 0, the tacho's first sample comes a few ms later)
        acc.drop(int(np.searchsorted(acc.cols[0], batch_t[0] - 0.5 / self.fs)))
        m = int(np.searchsorted(acc.cols[0], batch_t[-1] + 0.5 / self.fs, side='right'))
        acc_t, a8, a10 = acc.take(m)
        edges = tuple(e[0] if len(e) == 1 else
                      (np.concatenate(e) if e else np.zeros(0)) for e in self._edges)
        self._edges = [[], []]
        off = self.time_offset
        self.last_time = batch_t[-1] + off
        return Batch(batch_t + off, np.array((w0, w1)), np.array((f0, f1)),
                     acc_t + off, np.array((a8, a10)), tuple(e + off for e in edges))

"""Magnetic pickup on a toothed wheel: tooth edges from a simulated shaft angle.

A tooth edge fires wherever the shaft angle crosses a tooth angle
``theta_k = 2 pi k / z + e_k`` (k = 0 .. z-1, e_k the seeded spacing errors plus an eccentricity
term ``ecc * sin(2 pi k / z + ecc_phase)``).  The pickup's output amplitude grows with speed; a
trigger with hysteresis detects edges only while the speed is above ``on_speed`` after having
been below ``off_speed`` (so no edges below a minimum speed).  Edge times are quantised by the
counter clock (``clock_hz``), with optional timing noise and randomly missing edges.
"""
from dataclasses import dataclass, field
import math
import sys

import numpy as np

from .. import aot
from ..errors import SignalError


@dataclass(frozen=True)
class WheelSpec:
    """A toothed wheel and its pickup; angles [rad], speeds [rad/s], times [s]."""

    teeth: int
    spacing_error_rms: float = 0.0     # rms of the random tooth-angle errors [rad]
    eccentricity: float = 0.0          # amplitude of the once-per-rev angle error [rad]
    eccentricity_phase: float = 0.0
    harmonic_errors: tuple = ()        # ((order, amplitude [rad], phase [rad]), ...)
    seed: int = 0
    on_speed: float = 15.0             # trigger arms above this speed [rad/s] (~143 rpm)
    off_speed: float = 10.0            # and loses the signal below this one
    clock_hz: float = 0.0              # counter clock; 0 = no quantisation
    jitter_rms: float = 0.0            # timing noise [s]
    missing_probability: float = 0.0   # chance that an edge is lost
    tooth_angles: np.ndarray = field(default=None, compare=False)

    def __post_init__(self):
        if int(self.teeth) != self.teeth or self.teeth < 2:
            raise SignalError(f'teeth: {self.teeth!r}; expected an integer >= 2')
        if self.off_speed > self.on_speed or self.off_speed < 0:
            raise SignalError('pickup: need 0 <= off_speed <= on_speed')
        if not 0.0 <= self.missing_probability < 1.0:
            raise SignalError('pickup: missing_probability must lie in [0, 1)')
        if self.clock_hz < 0 or self.jitter_rms < 0 or self.spacing_error_rms < 0:
            raise SignalError('pickup: clock_hz, jitter_rms and spacing_error_rms must be >= 0')
        object.__setattr__(self, 'tooth_angles', self._angles())

    def _angles(self):
        z = int(self.teeth)
        k = np.arange(z)
        nominal = 2.0 * math.pi * k / z
        rng = np.random.default_rng(self.seed)
        err = rng.normal(0.0, self.spacing_error_rms, z) if self.spacing_error_rms else np.zeros(z)
        err += self.eccentricity * np.sin(nominal + self.eccentricity_phase)
        for order, amp, phase in self.harmonic_errors:
            err += amp * np.sin(order * nominal + phase)
        err -= err[0]                       # tooth 0 defines the angle origin
        return nominal + err

    def pitches(self):
        """Angle [rad] of each tooth interval k -> k+1 (the true, erroneous pitch)."""
        a = self.tooth_angles
        return np.diff(np.append(a, a[0] + 2.0 * math.pi))


def _edge_kernel(t, theta, omega, angles, clock_hz):
    """Compiled core of :func:`edge_times` (numba, see :func:`_jit`): the checks, the tooth
    crossings and their Newton solve on the Hermite cubic, then, if ``clock_hz`` > 0, the
    counter quantisation (the caller passes 0 when noise comes first).  Returns (status,
    times, tooth, speed, lowest speed, ordered); status 0 ok, 1 non-finite input, 2 times not
    increasing, 3 angle decreasing.  The arithmetic is the numpy reference's, operation for
    operation (bit-identical results)."""
    n = len(t)
    empty_f = np.zeros(0)
    empty_i = np.zeros(0, dtype=np.int64)
    fail = (empty_f, empty_i, empty_f, 0.0, True)
    for i in range(n):
        if not (math.isfinite(theta[i]) and math.isfinite(omega[i])):
            return (1,) + fail
    for i in range(n - 1):
        if not t[i + 1] - t[i] > 0:
            return (2,) + fail
    z = len(angles)
    two_pi = 2.0 * math.pi
    a_max = angles[0]
    for k in range(z):
        if angles[k] > a_max:
            a_max = angles[k]
    rev0 = math.floor((theta[0] - a_max) / two_pi)
    rev1 = math.floor(theta[-1] / two_pi) + 1
    for i in range(n - 1):
        if theta[i + 1] - theta[i] < 0:
            return (3,) + fail
    th_lo = theta[0]
    th_hi = theta[-1]
    m = 0
    for r in range(rev0, rev1 + 1):
        for k in range(z):
            x = r * two_pi + angles[k]
            if x > th_lo and x <= th_hi:
                m += 1
    times = np.empty(m)
    tooth = np.empty(m, dtype=np.int64)
    speed = np.empty(m)
    i = 0
    lo = 0
    last = -math.inf
    w_min = math.inf
    ordered = True
    for r in range(rev0, rev1 + 1):
        for k in range(z):
            tg = r * two_pi + angles[k]
            if not (tg > th_lo and tg <= th_hi):
                continue
            # lo = np.searchsorted(theta, tg) (side 'left'): walk on from the previous
            # target's position, bisect when the teeth are out of order
            if tg < last:
                lo, hi = 0, n
                while lo < hi:
                    mid = (lo + hi) // 2
                    if theta[mid] < tg:
                        lo = mid + 1
                    else:
                        hi = mid
            else:
                while lo < n and theta[lo] < tg:
                    lo += 1
            last = tg
            j = min(max(lo - 1, 0), n - 2)
            tooth[i] = k
            h = t[j + 1] - t[j]
            th0 = theta[j]
            th1 = theta[j + 1]
            m0 = omega[j] * h
            m1 = omega[j + 1] * h
            s = (tg - th0) / max(th1 - th0, 1e-300)
            for _ in range(4):
                s2 = s * s
                s3 = s * s * s
                f = ((2 * s3 - 3 * s2 + 1) * th0 + (s3 - 2 * s2 + s) * m0
                     + (-2 * s3 + 3 * s2) * th1 + (s3 - s2) * m1 - tg)
                df = ((6 * s2 - 6 * s) * th0 + (3 * s2 - 4 * s + 1) * m0
                      + (-6 * s2 + 6 * s) * th1 + (3 * s2 - 2 * s) * m1)
                s = min(max(s - f / (df if abs(df) > 1e-300 else 1e-300), 0.0), 1.0)
            x = t[j] + s * h
            if clock_hz > 0:
                x = math.floor(x * clock_hz) / clock_hz
            if i > 0 and x < times[i - 1]:
                ordered = False
            times[i] = x
            v = omega[j] + s * (omega[j + 1] - omega[j])
            speed[i] = v
            if v < w_min:
                w_min = v
            i += 1
    return 0, times, tooth, speed, w_min, ordered


_COMPILED = {}    # fn -> its aot.Entry
_JIT = {}         # fn -> its numba dispatcher (the fallback)


def _jit(fn):
    """``fn`` compiled on first use (importing this module stays free of numba): ahead of time
    (:mod:`dmf_cpva_ros.aot`: later processes load the built module without numba), or by
    numba's JIT (cache=True) where that cannot be built.  The first call on a fresh machine
    compiles (a few seconds)."""
    got = _COMPILED.get(fn)
    if got is None:
        got = _COMPILED[fn] = aot.Entry(fn.__module__, fn.__name__,
                                        [sys.modules[fn.__module__].__file__],
                                        factory=lambda: _numba_jit(fn),
                                        flags={'error_model': 'numpy'})
    return got


def _numba_jit(fn):
    import numba
    if fn not in _JIT:
        _JIT[fn] = numba.njit(cache=True, nogil=True, error_model='numpy')(fn)
    return _JIT[fn]


_EDGE_ERRORS = {
    1: 'edge_times: non-finite shaft angle or speed',
    2: 'edge_times: sample times must increase',
    3: 'edge_times: the shaft turns backwards; the pickup emulation needs a monotonic angle',
}


def edge_times(t, theta, omega, wheel, rng=None, armed=False, state=None):
    """Times [s] at which ``theta`` (unwrapped, increasing) crosses the wheel's teeth, and the
    tooth index of each edge.  ``theta``, ``omega`` sampled at ``t``; the crossing is solved on
    the cubic Hermite interpolant of (theta, omega), accurate to O(dt^4).

    Returns (times, tooth_index), edges the pickup did not see removed.  For chunked use pass
    ``state`` (a dict): the trigger's armed state is kept in it from chunk to chunk.
    """
    t = np.ascontiguousarray(t, dtype=float)
    theta = np.ascontiguousarray(theta, dtype=float)
    omega = np.ascontiguousarray(omega, dtype=float)
    if not (t.shape == theta.shape == omega.shape) or t.ndim != 1 or t.size < 2:
        raise SignalError('edge_times: t, theta and omega must be equal-length arrays')
    noisy = wheel.missing_probability > 0 or wheel.jitter_rms > 0
    status, times, tooth, speed, w_min, ordered = _jit(_edge_kernel)(
        t, theta, omega, wheel.tooth_angles, 0.0 if noisy else float(wheel.clock_hz))
    if status:
        raise SignalError(_EDGE_ERRORS[status])
    if state is not None:
        armed = state.get('armed', armed)
    if not len(times):
        return times, tooth
    if w_min >= wheel.on_speed or (armed and w_min >= wheel.off_speed):
        seen = None                           # the trigger sees every edge
        if state is not None:
            state['armed'] = True
    else:
        seen = pickup_detects(speed, wheel, armed)
        if state is not None:
            state['armed'] = bool(seen[-1])
    if noisy:
        if rng is None:
            rng = np.random.default_rng(wheel.seed + 1)
        if seen is None:
            seen = np.ones(len(times), dtype=bool)
        if wheel.missing_probability > 0:
            seen &= rng.random(len(times)) >= wheel.missing_probability
    if seen is not None:
        times, tooth = times[seen], tooth[seen]
    if noisy:
        if wheel.jitter_rms > 0:
            times = times + rng.normal(0.0, wheel.jitter_rms, len(times))
        if wheel.clock_hz > 0:
            times = np.floor(times * wheel.clock_hz) / wheel.clock_hz
        ordered = len(times) < 2 or bool(np.all(times[1:] >= times[:-1]))
    # noise or quantisation must never reorder edges (a stable sort of ordered edges is the
    # identity, so it only runs when something is out of order)
    if not ordered:
        order = np.argsort(times, kind='stable')
        times, tooth = times[order], tooth[order]
    return times, tooth


def pickup_detects(speed, wheel, armed=False):
    """Trigger with hysteresis: True where an edge at this speed is detected."""
    speed = np.asarray(speed, dtype=float)
    on, off = wheel.on_speed, wheel.off_speed
    if speed.size == 0 or (speed.min() >= on) or (armed and speed.min() >= off):
        return np.ones(len(speed), dtype=bool)
    out = np.empty(len(speed), dtype=bool)
    for k, w in enumerate(speed):
        if armed:
            armed = w >= off
        else:
            armed = w >= on
        out[k] = armed
    return out

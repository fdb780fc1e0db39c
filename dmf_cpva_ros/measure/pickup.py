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

import numpy as np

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


def edge_times(t, theta, omega, wheel, rng=None, armed=False, state=None):
    """Times [s] at which ``theta`` (unwrapped, increasing) crosses the wheel's teeth, and the
    tooth index of each edge.  ``theta``, ``omega`` sampled at ``t``; the crossing is solved on
    the cubic Hermite interpolant of (theta, omega), accurate to O(dt^4).

    Returns (times, tooth_index), edges the pickup did not see removed.  For chunked use pass
    ``state`` (a dict): the trigger's armed state is kept in it from chunk to chunk.
    """
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if not (t.shape == theta.shape == omega.shape) or t.size < 2:
        raise SignalError('edge_times: t, theta and omega must be equal-length arrays')
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(omega))):
        raise SignalError('edge_times: non-finite shaft angle or speed')
    if np.any(np.diff(t) <= 0):
        raise SignalError('edge_times: sample times must increase')
    z = wheel.teeth
    angles = wheel.tooth_angles
    two_pi = 2.0 * math.pi
    rev0 = math.floor((theta[0] - angles.max()) / two_pi)
    rev1 = math.floor(theta[-1] / two_pi) + 1
    revs = np.arange(rev0, rev1 + 1)
    targets = (revs[:, None] * two_pi + angles[None, :]).ravel()
    tooth = np.tile(np.arange(z), len(revs))
    # only the forward crossings of a monotonic stretch are emulated
    if np.any(np.diff(theta) < 0):
        raise SignalError('edge_times: the shaft turns backwards; the pickup emulation needs a '
                          'monotonic angle')
    keep = (targets > theta[0]) & (targets <= theta[-1])
    targets, tooth = targets[keep], tooth[keep]
    j = np.searchsorted(theta, targets) - 1
    j = np.clip(j, 0, len(t) - 2)
    h = t[j + 1] - t[j]
    th0, th1 = theta[j], theta[j + 1]
    m0, m1 = omega[j] * h, omega[j + 1] * h
    s = (targets - th0) / np.maximum(th1 - th0, 1e-300)      # linear first guess
    for _ in range(4):                                         # Newton on the Hermite cubic
        s2, s3 = s * s, s * s * s
        f = ((2 * s3 - 3 * s2 + 1) * th0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * th1
             + (s3 - s2) * m1 - targets)
        df = ((6 * s2 - 6 * s) * th0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * th1
              + (3 * s2 - 2 * s) * m1)
        s = np.clip(s - f / np.where(np.abs(df) > 1e-300, df, 1e-300), 0.0, 1.0)
    times = t[j] + s * h
    speed = omega[j] + s * (omega[j + 1] - omega[j])
    if state is not None:
        armed = state.get('armed', armed)
    seen = pickup_detects(speed, wheel, armed)
    if state is not None and len(seen):
        state['armed'] = bool(seen[-1])
    if rng is None:
        rng = np.random.default_rng(wheel.seed + 1)
    if wheel.missing_probability > 0:
        seen &= rng.random(len(times)) >= wheel.missing_probability
    times = times[seen]
    tooth = tooth[seen]
    if wheel.jitter_rms > 0:
        times = times + rng.normal(0.0, wheel.jitter_rms, len(times))
    if wheel.clock_hz > 0:
        times = np.floor(times * wheel.clock_hz) / wheel.clock_hz
    # noise or quantisation must never reorder edges
    order = np.argsort(times, kind='stable')
    return times[order], tooth[order]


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

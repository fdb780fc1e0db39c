"""Order tracking of angular acceleration from uniformly sampled speed (2 kHz tacho output).

One result type, three methods behind :func:`track`:

``angle``      offline computed order tracking: the acceleration is resampled onto a uniform
               grid of the reference angle and each block of ``revs`` revolutions is
               Fourier-transformed (order sections); blocks hop by ``hop_revs``.
``vold_kalman`` offline reference: synchronous demodulation by exp(-i k theta) followed by the
               zero-phase two-pole smoothing of the Vold-Kalman filter (banded least squares),
               bandwidth ``vk_bandwidth`` [Hz].
``streaming``  causal, constant memory (:class:`StreamingTracker`): a sliding DFT in the angle
               domain over exactly ``revs`` revolutions (2 cancels every integer and half order
               at steady speed), one estimate every ``hop`` seconds.

``window='hann'`` (unit-mean Hann weighting over the revolutions) trades the exact cancellation
of neighbouring orders for far less leakage from non-order tones: with ``revs`` = 8 a tone
more than 3 / T away from the order (T the window length) leaks under 1 %.

Acceleration is the time derivative of the speed by a 7-point, 6th-order central difference;
its gain (:func:`derivative_gain`: 0.9996 at 0.1 fs, 0.979 at 0.2 fs, 0.84 at 0.3 fs) is
divided out of every order amplitude at the order's frequency k rpm / 60, and an order above
0.3 fs (600 Hz on the 2 kHz tacho line, where its 800 Hz FIR starts to roll off) has no value
(NaN) in that estimate (:func:`band_limited`).  Amplitudes are half peak-to-peak of the order
component [rad/s^2].
Each estimate carries the centre time of its window, the mean speed over it [rpm] and a flag
word (bit 0 dropout, bit 1 no signal / gap, bit 2 bad input, bit 3 below minimum speed); an
estimate whose window touches a flagged sample is flagged, never silently bridged.

The package, one module a concern: :mod:`.core` (the result type, the signal checks and
clean-up, the derivative, the attenuation), :mod:`.offline` (:func:`track`: the angle-domain
and Vold-Kalman trackers), :mod:`.streaming` (the causal trackers the nodes run) and
:mod:`.kernel` (the streaming tracker's compiled core); no rclpy anywhere.
"""
from .core import (
    BAND_FRACTION,
    D7,
    TrackResult,
    angle_of,
    attenuation,
    band_limited,
    check_speed_signal,
    derivative_gain,
    differentiate,
    sanitize,
)
from .offline import track
from .streaming import PUSH, DualTracker, StreamingTracker, kernels_built, warm_kernel

__all__ = ['BAND_FRACTION', 'D7', 'PUSH', 'DualTracker', 'StreamingTracker', 'TrackResult',
           'angle_of', 'attenuation', 'band_limited', 'check_speed_signal', 'derivative_gain',
           'differentiate', 'kernels_built', 'sanitize', 'track', 'warm_kernel']

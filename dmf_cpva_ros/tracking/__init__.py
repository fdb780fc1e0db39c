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

Acceleration is the time derivative of the speed by a 7-point, 6th-order central difference:
gain sin-series error 0.08 % at 233 Hz (order 4 at 3500 rpm) with fs = 2 kHz, against 9 % for
a 2-point difference.  Amplitudes are half peak-to-peak of the order component [rad/s^2].
Each estimate carries the centre time of its window, the mean speed over it [rpm] and a flag
word (bit 0 dropout, bit 1 no signal / gap, bit 2 bad input, bit 3 below minimum speed); an
estimate whose window touches a flagged sample is flagged, never silently bridged.

The package, one module a concern: :mod:`.core` (the result type, the signal checks and
clean-up, the derivative, the attenuation), :mod:`.offline` (:func:`track`: the angle-domain
and Vold-Kalman trackers), :mod:`.streaming` (the causal trackers the nodes run) and
:mod:`.kernel` (the streaming tracker's compiled core); no rclpy anywhere.
"""
from .core import (
    D7,
    TrackResult,
    angle_of,
    attenuation,
    check_speed_signal,
    differentiate,
    sanitize,
)
from .offline import track
from .streaming import PUSH, DualTracker, StreamingTracker, warm_kernel

__all__ = ['D7', 'PUSH', 'DualTracker', 'StreamingTracker', 'TrackResult', 'angle_of',
           'attenuation', 'check_speed_signal', 'differentiate', 'sanitize', 'track',
           'warm_kernel']

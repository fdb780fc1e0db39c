"""Synthetic shaft motions whose order amplitudes are known analytically."""
import math

import numpy as np


def steady(rpm, duration, components, fs=2000.0, noise=0.0, seed=0, t0=0.0):
    """A steady shaft whose angular acceleration is exactly periodic in its own angle:
    a(theta) = sum A_k cos(k theta + p_k), so omega^2 = W^2 + 2 sum (A_k / k) sin(k theta + p_k)
    and t(theta) = integral dtheta / omega.  The order-k amplitude is A_k = k W b_k for the
    given speed amplitudes b_k.  Returns t, theta, omega (uniform in t), {k: A_k}."""
    W = rpm * math.pi / 30.0
    comps = [(k, k * W * b, p) for k, b, p in components]
    n_fine = int(duration * W / (2 * math.pi) * 2048) + 4096
    th = np.linspace(0.0, W * duration * 1.05 + 1.0, n_fine)

    def omega_of(x):
        w2 = np.full_like(x, W * W)
        for k, A, p in comps:
            w2 += 2.0 * A / k * np.sin(k * x + p)
        return np.sqrt(w2)

    inv = 1.0 / omega_of(th)
    t_th = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(th))])
    t = t0 + np.arange(int(round(duration * fs))) / fs
    theta = np.interp(t - t0, t_th, th)
    # one Newton step on t(theta) = t makes the inversion accurate to rounding
    theta += (t - t0 - np.interp(theta, th, t_th)) * omega_of(theta)
    omega = omega_of(theta)
    truth = {k: A for k, A, _ in comps}
    if noise:
        omega = omega + np.random.default_rng(seed).normal(0.0, noise, len(t))
    return t, theta, omega, truth


def runup(rpm0=1000.0, rpm1=3500.0, ramp=17.0, fs=2000.0, order=2.0, acc_amp=300.0,
          res_rpm=2200.0, zeta=0.05, tone_hz=0.0, tone_amp=0.0, lead=0.5):
    """Even run-up with an order-k acceleration of resonant amplitude
    A(W) = acc_amp / sqrt((1 - r^2)^2 + (2 zeta r)^2), r = W / W_res, riding on the mean angle,
    plus an optional fixed-frequency tone.  Returns t, theta, omega, A_true(t), rpm(t)."""
    t = np.arange(int(round((ramp + 2 * lead) * fs))) / fs
    W0, W1 = rpm0 * math.pi / 30, rpm1 * math.pi / 30
    s = np.clip(t - lead, 0.0, ramp)
    W = W0 + (W1 - W0) * s / ramp
    theta0 = np.concatenate([[0.0], np.cumsum(0.5 * (W[1:] + W[:-1]) * np.diff(t))])
    r = W / (res_rpm * math.pi / 30)
    A = acc_amp / np.sqrt((1 - r ** 2) ** 2 + (2 * zeta * r) ** 2)
    b = A / (order * W)                       # speed amplitude
    omega = W + b * np.cos(order * theta0)
    db = np.gradient(b, t)
    A_true = np.sqrt((order * W * b) ** 2 + db ** 2)
    if tone_amp:
        omega = omega + tone_amp / (2 * math.pi * tone_hz) * np.sin(2 * math.pi * tone_hz * t)
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))])
    return t, theta, omega, A_true, W * 30 / math.pi

"""Engine excitation: per-cylinder gas torque (parametric cycle or pressure table) and
reciprocating inertia torque, reduced to Fourier series over one working cycle.

One cylinder, local crank angle theta from its firing TDC, crank radius r, rod L,
lambda = r / L::

    s(theta)     = r (1 - cos theta) + L (1 - sqrt(1 - lambda^2 sin^2 theta))   piston travel
    V(theta)     = Vc + A s(theta),   dV/dtheta = A s'(theta)
    T_gas        = (p(theta) - p_intake) dV/dtheta                       (virtual work, exact)
    T_inertia    = -m_osc omega^2 s'(theta) s''(theta)
                 ~ m_osc r^2 omega^2 [(lambda/4) sin theta - 1/2 sin 2 theta
                                      - (3 lambda/4) sin 3 theta]
    p(theta)     = p_mot(theta) + IMEP * dp_unit(theta)

``p_mot`` is the polytropic motored pressure (no net work) and ``dp_unit`` the combustion
pressure rise (Wiebe heat release, or a measured table minus p_mot) scaled to 1 Pa IMEP, so the
mean torque of one cylinder is exactly IMEP * Vd_cyl / cycle_angle (4 pi for four-stroke) and the
governor can set IMEP directly.

Each of the three functions of theta (T_mot, T_unit per Pa IMEP, G = s' s'') is reduced to
Fourier coefficients in harmonics of the cycle frequency (half orders for a four-stroke), up to
``max_order`` engine orders; the integrator interpolates a fine table of that band-limited
series (relative error (order * h)^2 / 8, h the table step: 3e-5 at order 12).
"""
import math

import numpy as np

from ..errors import ConfigError

N_GRID = 8192
N_TABLE = 8192   # interpolation table points per cycle (error ~ (order h)^2 / 8)


class Excitation:
    """Fourier tables of one cylinder's torque; see module docstring."""

    def __init__(self, engine):
        self.engine = engine
        self.cycle_angle = engine.cycle_angle
        self.base = 2.0 * math.pi / self.cycle_angle       # harmonic k has order k * base
        self.n_harm = int(round(engine.cycle['max_order'] / self.base))
        theta = np.arange(N_GRID) * self.cycle_angle / N_GRID
        theta = np.where(theta >= self.cycle_angle / 2, theta - self.cycle_angle, theta)
        self.theta = theta                                   # [-cycle/2, cycle/2)
        self.r = engine.stroke / 2.0
        self.lam = self.r / engine.conrod
        self.area = math.pi / 4.0 * engine.bore ** 2
        self.v_swept = self.area * engine.stroke
        self.v_clear = self.v_swept / (engine.compression_ratio - 1.0)
        s, ds, dds = self.kinematics(theta)
        self.dvol = self.area * ds
        self.volume = self.v_clear + self.area * s
        p_int = engine.cycle['p_intake']
        self.p_mot = self.motored_pressure(theta)
        dp = self.combustion_rise(theta)
        imep_dp = self.imep(dp)
        if not imep_dp > 0.0:
            raise ConfigError('engine.cycle: the combustion model gives no positive work '
                              f'(IMEP of the pressure rise {imep_dp:g} Pa)')
        self.dp_unit = dp / imep_dp
        self.t_mot = (self.p_mot - p_int) * self.dvol
        self.t_unit = self.dp_unit * self.dvol
        self.g_inertia = ds * dds
        self.coef = np.stack([self._fourier(self.t_mot), self._fourier(self.t_unit),
                              self._fourier(self.g_inertia)])

    # -- kinematics and cycle --------------------------------------------------------------
    def kinematics(self, theta):
        """Piston travel s [m] and its derivatives s' [m/rad], s'' [m/rad^2]."""
        r, lam = self.r, self.lam
        sn, cs = np.sin(theta), np.cos(theta)
        root = np.sqrt(1.0 - lam ** 2 * sn ** 2)
        s = r * (1.0 - cs) + (r / lam) * (1.0 - root)
        ds = r * (sn + lam * sn * cs / root)
        dds = r * (cs + lam * (cs ** 2 - sn ** 2) / root
                   + lam ** 3 * sn ** 2 * cs ** 2 / root ** 3)
        return s, ds, dds

    def _closed(self, theta):
        """True where the valves are closed (compression and expansion strokes)."""
        if self.engine.strokes == 2:
            return np.ones_like(theta, dtype=bool)
        return np.abs(theta) < math.pi

    def motored_pressure(self, theta):
        cyc = self.engine.cycle
        v_bdc = self.v_clear + self.v_swept
        s, _, _ = self.kinematics(theta)
        vol = self.v_clear + self.area * s
        p = cyc['p_intake'] * (v_bdc / vol) ** cyc['kappa']
        return np.where(self._closed(theta), p, cyc['p_intake'])

    def combustion_rise(self, theta):
        cyc = self.engine.cycle
        if cyc['model'] == 'table':
            return self._table_pressure(theta) - self.p_mot
        x = (theta - cyc['combustion_start']) / cyc['combustion_duration']
        xb = np.where(x > 0.0, 1.0 - np.exp(-cyc['wiebe_a'] * np.clip(x, 0, None) **
                                             (cyc['wiebe_m'] + 1.0)), 0.0)
        return np.where(self._closed(theta), self.p_mot * xb, 0.0)

    def _table_pressure(self, theta):
        path = self.engine.cycle['table']
        try:
            data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
        except (OSError, ValueError) as err:
            raise ConfigError(f'engine.cycle.table: cannot read {path}: {err}') from None
        if data.shape[1] != 2 or len(data) < 8:
            raise ConfigError(f'engine.cycle.table: {path} needs columns crank_deg,p_Pa and at '
                              f'least 8 rows')
        deg, p = data[:, 0], data[:, 1]
        if np.any(np.diff(deg) <= 0) or not np.all(np.isfinite(data)) or np.any(p <= 0):
            raise ConfigError(f'engine.cycle.table: {path}: crank_deg must increase and p_Pa '
                              f'be finite and positive')
        period = math.degrees(self.cycle_angle)
        local = np.degrees(theta) % period
        return np.interp(local, deg, p, period=period)

    def imep(self, p):
        """Indicated mean effective pressure [Pa] of a pressure trace on the grid."""
        work = np.sum(p * self.dvol) * self.cycle_angle / N_GRID
        return work / self.v_swept

    def _fourier(self, f):
        """Coefficients (n_harm + 1, 2) of f = sum a_k cos(k b th) + b_k sin(k b th)."""
        # Grid point i holds theta = i h (mod the cycle), so the FFT phase reference is 0.
        spec = np.fft.rfft(f) / N_GRID
        out = np.zeros((self.n_harm + 1, 2))
        out[0, 0] = spec[0].real
        k = np.arange(1, self.n_harm + 1)
        out[1:, 0] = 2.0 * spec[k].real
        out[1:, 1] = -2.0 * spec[k].imag
        return out

    # -- evaluation (numpy reference; the integrator has its own numba copy) -----------------
    def torque(self, theta, imep, omega):
        """One cylinder's torque [N*m] at local crank angle theta [rad], IMEP [Pa], speed."""
        theta = np.asarray(theta, dtype=float)
        k = np.arange(self.n_harm + 1)
        arg = np.multiply.outer(theta, k * self.base)
        c, s = np.cos(arg), np.sin(arg)

        def series(j):
            return c @ self.coef[j, :, 0] + s @ self.coef[j, :, 1]

        return (series(0) + imep * series(1)
                - self.engine.m_osc * np.asarray(omega) ** 2 * series(2))

    def tables(self, n_points=N_TABLE):
        """(3, n_points + 1) samples of T_mot, T_unit and G over one cycle from theta = 0, the
        last column repeating the first; the integrator interpolates them linearly.

        The series on the uniform grid theta_i = i cycle / n_points is an inverse real DFT
        of the coefficients: sum_k a_k cos(2 pi k i / n) + b_k sin(2 pi k i / n) =
        n irfft(X)_i, X_0 = a_0, X_k = (a_k - i b_k) / 2 (0.4 ms; summing the cosines and
        sines of the 8193 x 25 angles took 20 ms of every model's set-up; the two agree to
        1e-14 of the table's peak)."""
        if n_points <= 2 * self.n_harm:
            raise ValueError(f'{n_points} table points cannot hold {self.n_harm} harmonics')
        spec = np.zeros((3, n_points // 2 + 1), dtype=complex)
        spec[:, :self.n_harm + 1] = self.coef[:, :, 0] - 1j * self.coef[:, :, 1]
        spec[:, 1:] *= 0.5
        tab = np.fft.irfft(spec, n_points, axis=1) * n_points
        return np.ascontiguousarray(np.concatenate([tab, tab[:, :1]], axis=1))

    @property
    def torque_per_imep(self):
        """Mean engine torque per Pa of IMEP [N*m/Pa]: n_cyl Vd_cyl / cycle_angle."""
        return self.engine.n_cyl * self.v_swept / self.cycle_angle

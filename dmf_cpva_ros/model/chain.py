"""The chain model: a validated config assembled into arrays for the compiled kernel,
initial conditions, chunked integration and the result object.

Contract of :meth:`Model.run`: integrate from ``t0`` for ``duration`` seconds with a fixed
step ``dt`` (chosen per method, :meth:`Model.default_dt`, unless given), store the state every
``1 / output_rate`` seconds, and raise :class:`SolverError` on a non-finite state or a runaway
speed, naming the time.  The model is stateful only through :attr:`Model.state` so that a live
node can integrate chunk after chunk.
"""
from dataclasses import dataclass
import math
import os

import numpy as np

from .. import aot
from ..config import SOLVER_METHODS
from ..errors import ConfigError, SolverError
from ..units import RPM_TO_RAD_S
from .engine import Excitation

EMPTY_I = np.zeros(0, dtype=np.int64)
METHODS = SOLVER_METHODS      # the kernels below, as the config schema lists them
EXP_POINTS = 16.0   # exp scheme: steps per period of the highest tracked frequency
ETD4_POINTS = 4.0   # etd4 scheme: the same, fourth order
N_AUX_FIXED = 2     # = kernel.N_AUX_FIXED: aux[0] IMEP, aux[1] reference speed, then T_dmf

# The integrators of kernel.py, ahead-of-time compiled on first use (dmf_cpva_ros/aot.py): a
# process with them built never imports numba.  Each returns (status, time reached).
_KERNEL_SOURCES = (os.path.join(os.path.dirname(os.path.abspath(__file__)), 'kernel.py'),)
KERNELS = {method: aot.Entry('dmf_cpva_ros.model.kernel', name, _KERNEL_SOURCES,
                             'Tuple((int64, float64))',
                             flags={'error_model': 'numpy', 'nrt': False})
           for method, name in (('etd4', 'integrate_etd4'), ('exp', 'integrate_exp'),
                                ('verlet', 'integrate_verlet'), ('rk4', 'integrate'))}
WORK_ROWS = 15      # rows of the integrators' work array (kernel.py)
CHUNK_STEPS = 1 << 20   # steps per kernel call of a long run (Model.run): 1-4 s of wall here
MAX_STEPS = 2.0e9       # steps of one run (an hour at 2 us)


@dataclass
class Result:
    """Time history of one integration.  Shapes: (n_samples,) or (n_samples, n_inertias)."""

    t: np.ndarray           # [s]
    q: np.ndarray           # angles [rad]
    w: np.ndarray           # speeds [rad/s]
    a: np.ndarray           # accelerations [rad/s^2]
    phi: np.ndarray         # pendulum swing [rad], (n_samples, n_absorbers)
    phid: np.ndarray        # swing rate [rad/s]
    z: np.ndarray           # Bouc-Wen state [rad], (n_samples, n_dmf)
    t_dmf: np.ndarray       # DMF transmitted torque [N*m], (n_samples, n_dmf)
    imep: np.ndarray        # governed IMEP [Pa]
    w_ref: np.ndarray       # profile reference speed [rad/s]
    names: tuple
    wall_time: float = 0.0  # integration wall time [s]

    @property
    def rate(self):
        return 1.0 / (self.t[1] - self.t[0]) if len(self.t) > 1 else float('nan')

    def channel(self, name):
        return self.names.index(name)

    def save(self, path):
        """An .npz (np.load reads it) of the arrays above and the wall time."""
        save_npz(path, t=self.t, q=self.q, w=self.w, a=self.a, phi=self.phi, phid=self.phid,
                 z=self.z, t_dmf=self.t_dmf, imep=self.imep, w_ref=self.w_ref,
                 names=np.array(self.names), wall_time=np.float64(self.wall_time))


def save_npz(path, **arrays):
    """np.savez, uncompressed (zlib on 72000 x 40 doubles took longer than the 18 s run-up's
    integration: float noise hardly compresses), each array written from its own buffer:
    np.savez copies every array through an iterator in chunks into the archive (q, w, ...
    are column views of one state array), about half its time on a run-up's 23 MB.  A view
    that is not contiguous goes out in blocks of rows through one small buffer: a C copy of
    it (23 MB of fresh pages for a run-up) cost more than the writing (32 against 23 ms)."""
    import zipfile

    from numpy.lib import format as npy
    buf = None
    with zipfile.ZipFile(path, mode='w', compression=zipfile.ZIP_STORED,
                         allowZip64=True) as zf:
        for key, val in arrays.items():
            arr = np.asarray(val)
            if arr.dtype.hasobject:
                raise TypeError(f'{key}: object arrays are not saved')
            with zf.open(key + '.npy', 'w', force_zip64=True) as fh:
                header = npy.header_data_from_array_1_0(arr)
                header['fortran_order'] = False         # written in C order below
                npy.write_array_header_1_0(fh, header)
                if not arr.size:
                    continue
                if arr.flags.c_contiguous:
                    fh.write(memoryview(arr.reshape(-1)).cast('B'))
                    continue
                row = arr[0].nbytes if arr.ndim > 1 else arr.itemsize
                per = max(1, (1 << 18) // max(row, 1))
                if buf is None or buf.nbytes < per * row:
                    buf = np.empty(per * row, dtype=np.uint8)
                for r0 in range(0, arr.shape[0], per):
                    part = arr[r0:r0 + per]
                    block = buf[:part.nbytes].view(arr.dtype).reshape(part.shape)
                    np.copyto(block, part)
                    fh.write(memoryview(block.reshape(-1)).cast('B'))



def saturation(p):
    """Largest Bouc-Wen state z_u = (A / (b + g))^(1/n) [rad] of DMF parameters ``p``."""
    return (p['A'] / (p['b'] + p['g'])) ** (1.0 / p['n'])


def hysteresis_speed_coefficient(p):
    """k_h2 [N*m*s^2/rad^3] of k_h(Omega) = k_h + k_h2 Omega^2 (docs/model.md section 3): the
    arc springs pressed on their guide by their centrifugal force m_arc r_arc Omega^2 slide
    with Coulomb friction mu_arc, a friction torque mu_arc m_arc r_arc^2 Omega^2 that the
    saturated Bouc-Wen state z_u carries: k_h2 = mu_arc m_arc r_arc^2 / z_u."""
    return p.get('mu_arc', 0.0) * p.get('m_arc', 0.0) * p.get('r_arc', 0.0) ** 2 / saturation(p)


def torque_friction_ratio(p):
    """Friction torque per unit spring torque (docs/model.md section 3): an arc spring
    compressed by the force F lies on its guide of radius r like a belt on a drum, pressed
    on it by F / r per unit length; Coulomb friction mu_arc along the wrap angle theta lets
    the force fall as F exp(-mu_arc s / r) (the capstan equation), so the springs carry
    (1 - exp(-mu_arc theta)) of the spring torque as friction.  0 without ``wrap_angle``."""
    theta = p.get('wrap_angle', 0.0)
    if theta <= 0.0:
        return 0.0
    return 1.0 - math.exp(-p.get('mu_arc', 0.0) * theta)


def hysteresis_torque_coefficient(p):
    """k_t [1/rad] of k_h += k_t |T_spring|: the torque ratio carried by z_u."""
    return torque_friction_ratio(p) / saturation(p)


def friction_torque(p, omega, spring_torque=0.0):
    """Saturated hysteresis (friction) torque [N*m] of the DMF at primary speed omega and
    spring torque ``spring_torque`` [N*m]."""
    return ((p['k_h'] + hysteresis_speed_coefficient(p) * omega ** 2) * saturation(p)
            + torque_friction_ratio(p) * abs(spring_torque))


def profile_table(config, kind, rpm=None, duration=None):
    """Reference profile for the governor: (times [s], speeds [rad/s], wander amp, wander Hz,
    default duration [s])."""
    if kind == 'idle':
        p = config.profiles['idle']
        w = p['rpm'] * RPM_TO_RAD_S
        return (np.array([0.0, 1.0]), np.array([w, w]), p['wander_rpm'] * RPM_TO_RAD_S,
                p['wander_hz'], duration or p['duration'])
    if kind == 'runup':
        p = config.profiles['runup']
        w0, w1 = p['start_rpm'] * RPM_TO_RAD_S, p['end_rpm'] * RPM_TO_RAD_S
        t1 = p['settle']
        t2 = t1 + p['ramp_time']
        total = t2 + p['hold_end']
        return (np.array([0.0, t1, t2, t2 + 1.0]), np.array([w0, w0, w1, w1]), 0.0, 0.0,
                duration or total)
    if kind == 'steady':
        p = config.profiles['steady']
        w = (rpm if rpm is not None else p['rpm']) * RPM_TO_RAD_S
        return np.array([0.0, 1.0]), np.array([w, w]), 0.0, 0.0, duration or p['duration']
    raise ConfigError(f'profile {kind!r}: expected idle, steady or runup')


class Model:
    """A chain config assembled for integration.  See module docstring."""

    def __init__(self, config):
        self.config = config
        self.n = config.n
        self.names = tuple(x.name for x in config.inertias)
        self.na = len(config.absorbers)
        self.dmfs = [c for c in config.couplings if c.kind == 'dmf']
        self.nd = len(self.dmfs)
        self.n_state = 2 * self.n + 2 * self.na + self.nd + 2
        self.n_aux = N_AUX_FIXED + self.nd
        self.excitation = Excitation(config.engine) if config.engine else None
        self._arrays = self._assemble()
        self.set_profile(np.array([0.0, 1.0]), np.zeros(2))
        self.state = None
        self.t = 0.0
        self.engine_cubic = True    # exp scheme: the engine torque as a cubic over the step

    # -- assembly ---------------------------------------------------------------------------
    def _assemble(self):
        cfg = self.config
        J = np.array([x.J for x in cfg.inertias])
        cabs = np.array([x.c_abs for x in cfg.inertias])
        shafts = [c for c in cfg.couplings if c.kind == 'shaft']
        s_i = np.array([c.i for c in shafts], dtype=np.int64)
        s_j = np.array([c.j for c in shafts], dtype=np.int64)
        s_k = np.array([c.params['K'] for c in shafts], dtype=float)
        s_c = np.array([c.params['c'] for c in shafts], dtype=float)
        keys = ('K1', 'K2', 'knee_angle', 'K_centrifugal', 'stop_angle', 'K_stop', 'c', 'k_h',
                'A', 'b', 'g', 'n')
        d_i = np.array([c.i for c in self.dmfs], dtype=np.int64)
        d_j = np.array([c.j for c in self.dmfs], dtype=np.int64)
        d_p = np.array([[c.params[k] for k in keys] + [hysteresis_speed_coefficient(c.params),
                                                       hysteresis_torque_coefficient(c.params)]
                        for c in self.dmfs], dtype=float).reshape(self.nd, len(keys) + 2)
        a_c = np.array([a.carrier for a in cfg.absorbers], dtype=np.int64)
        a_p = np.array([[a.m, a.R, a.l, a.I, a.Ca, 1.0 if a.body_turns else 0.0, a.Ca_speed,
                         a.pin_friction * a.m * (a.R + a.l), 1.0 / a.pin_slip_speed]
                        for a in cfg.absorbers], dtype=float).reshape(self.na, 9)
        e_par = np.zeros(6)
        g_par = np.zeros(9)
        if self.excitation is not None:
            eng = cfg.engine
            e_cyl = np.array(eng.cylinders, dtype=np.int64)
            e_phase = np.array(eng.firing_phases())
            e_tab = self.excitation.tables()
            gain = eng.excitation_gain
            if gain != 1.0:                 # scale the oscillating part, keep the mean torque
                mean_unit = self.excitation.torque_per_imep / eng.n_cyl
                e_tab[0] *= gain
                e_tab[1] = mean_unit + gain * (e_tab[1] - mean_unit)
            e_par[:] = (1.0, gain * eng.m_osc, eng.friction,
                        (e_tab.shape[1] - 1) / eng.cycle_angle, eng.imep_min, eng.imep_max)
            # point-major for the kernel: the three values of a grid point and of the next
            # one in one or two cache lines (the table, 200 kB, is not held in L1)
            e_tab = np.ascontiguousarray(e_tab.T)
        else:
            e_cyl, e_phase, e_tab = EMPTY_I, np.zeros(0), np.zeros((2, 3))
        j_total = J.sum() + sum(a.I + a.m * (a.R + a.l) ** 2 for a in cfg.absorbers)
        self.j_total = j_total
        if cfg.governor is not None:
            gov = cfg.governor
            fric = cfg.engine.friction * cfg.engine.n_cyl
            g_par[:] = (1.0, gov.inertia, gov.kp, gov.ki, gov.tau, j_total,
                        self.excitation.torque_per_imep, cabs.sum(), fric)
        l_i = np.array([x.inertia for x in cfg.loads], dtype=np.int64)
        l_p = np.array([[x.T0, x.c1, x.c2] for x in cfg.loads],
                       dtype=float).reshape(len(cfg.loads), 3)
        x_i = np.array([x.inertia for x in cfg.torques], dtype=np.int64)
        x_p = np.array([[x.mean, x.amplitude, x.order, x.frequency, x.phase]
                        for x in cfg.torques], dtype=float).reshape(len(cfg.torques), 5)
        # the kernels index with these as known non-negative (kernel._nn: no wrap-around and
        # no bounds check), so one out of range would read another array's memory
        for what, idx in (('shaft', s_i), ('shaft', s_j), ('dmf', d_i), ('dmf', d_j),
                          ('absorber carrier', a_c), ('engine cylinder', e_cyl),
                          ('load', l_i), ('torque', x_i),
                          ('governor', np.array([int(g_par[1])]))):
            if len(idx) and not (idx.min() >= 0 and idx.max() < self.n):
                raise ConfigError(f'{what} inertia index {idx.tolist()} outside 0..{self.n - 1}')
        return [J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab,
                e_par, g_par, l_i, l_p, x_i, x_p]

    def set_profile(self, times, speeds, wander_amp=0.0, wander_hz=0.0):
        """Replace the governor's reference: piecewise linear (times [s], speeds [rad/s])."""
        times = np.asarray(times, dtype=float)
        speeds = np.asarray(speeds, dtype=float)
        if times.ndim != 1 or len(times) < 2 or np.any(np.diff(times) <= 0):
            raise ConfigError('profile: times must increase, at least two points')
        if not (np.all(np.isfinite(speeds)) and len(speeds) == len(times)):
            raise ConfigError('profile: speeds must be finite, one per time')
        self._profile = (times, speeds, np.array([wander_amp, wander_hz], dtype=float))

    def params(self):
        return tuple(self._arrays) + self._profile

    # -- linearisation ------------------------------------------------------------------------
    def linear_matrices(self, omega=0.0, stick=False):
        """Mass, stiffness and damping matrices linearised at mean speed ``omega`` [rad/s].

        DOFs: the N inertias, then one swing per absorber.  DMF: K1 + K_centrifugal omega^2,
        plus k_h A when ``stick`` (friction not slipping, small amplitude; k_h with its
        speed-dependent part, not the spring-force friction of ``wrap_angle``, whose stuck
        stiffness would follow the load's torque through the springs).  A pendulum
        contributes stiffness m R l omega^2 on its swing.
        """
        n, na = self.n, self.na
        dof = n + na
        M = np.zeros((dof, dof))
        K = np.zeros((dof, dof))
        C = np.zeros((dof, dof))
        for k, x in enumerate(self.config.inertias):
            M[k, k] = x.J
            C[k, k] = x.c_abs
        for c in self.config.couplings:
            if c.kind == 'shaft':
                kk, cc = c.params['K'], c.params['c']
            else:
                p = c.params
                kh = p['k_h'] + hysteresis_speed_coefficient(p) * omega ** 2
                kk = p['K1'] + p['K_centrifugal'] * omega ** 2 + (kh * p['A'] if stick else 0.0)
                cc = p['c']
            for mat, val in ((K, kk), (C, cc)):
                mat[c.i, c.i] += val
                mat[c.j, c.j] += val
                mat[c.i, c.j] -= val
                mat[c.j, c.i] -= val
        for k, a in enumerate(self.config.absorbers):
            c, p = a.carrier, n + k
            s = 1.0 if a.body_turns else 0.0
            M[c, c] += a.I + a.m * (a.R + a.l) ** 2
            M[c, p] += a.m * (a.l ** 2 + a.R * a.l) + s * a.I
            M[p, c] = M[c, p]
            M[p, p] = a.m * a.l ** 2 + s * a.I
            K[p, p] = a.m * a.R * a.l * omega ** 2
            C[p, p] = a.Ca
        for name, mat in (('mass', M), ('stiffness', K), ('damping', C)):
            if not np.all(np.isfinite(mat)):
                raise ConfigError(self.overflow_line(f'its {name} matrix is not finite'))
        return M, K, C

    def _finite_generator(self, m0, K, C, dt):
        """:func:`block_generator` of a shaft subsystem, refused when it (times the step)
        overflows: expm's int(log2(inf)) was an OverflowError traceback."""
        with np.errstate(over='ignore', invalid='ignore'):
            L = block_generator(m0, K, C)
            scale = np.linalg.norm(L, 1) * dt
        if not math.isfinite(scale):
            raise ConfigError(self.overflow_line('the shaft subsystem is not finite'))
        return L

    def overflow_line(self, what):
        """The line for a chain whose matrices overflow (a value typed as 1e308 is in range
        for the schema, > 0, and its sum on a diagonal is inf; the eigenvalue routines' own
        LinAlgError was a traceback): the config's largest value named as the likely typo."""
        values = [(f'inertias[{k}].J', x.J) for k, x in enumerate(self.config.inertias)]
        values += [(f'couplings[{k}].{key}', v) for k, c in enumerate(self.config.couplings)
                   for key, v in c.params.items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)]
        key, value = max(values, key=lambda kv: abs(kv[1]))
        return (f'{self.config.path}: the linearised chain overflows ({what}); its largest '
                f'value is {key} = {value:g}: a typing error?')

    def stable_step(self, method):
        """Largest stable fixed step [s] of ``method`` for the linearised chain.

        verlet (linear damping trapezoidal): 2 / omega_max, the undamped leapfrog limit;
        rk4: 2.78 / omega_n (imaginary-axis limit); exp, etd4: the linear shaft subsystem is
        exact, so 2 (exp) or 2.78 (etd4) / omega of the fastest explicit (nonlinear) part,
        :meth:`explicit_frequency`.
        """
        if method in ('exp', 'etd4'):
            f = self.explicit_frequency()
            limit = 2.0 if method == 'exp' else 2.78
            return limit / (2.0 * math.pi * f) if f > 0 else math.inf
        M, K, C = self.linear_matrices(omega=0.0, stick=True)
        d = M.shape[0]
        with np.errstate(over='ignore', invalid='ignore'):
            A = np.block([[np.zeros((d, d)), np.eye(d)],
                          [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        if not np.all(np.isfinite(A)):
            raise ConfigError(self.overflow_line('M^-1 K or M^-1 C is not finite'))
        lam = np.linalg.eigvals(A)
        wn = np.abs(lam)
        keep = wn > 1e-6
        wn = wn[keep]
        if not len(wn):
            return math.inf
        # the pin friction's slope at the top speed (zero in the standstill linearisation)
        rate = max((self.pin_friction_rate(a, self.top_speed())
                    for a in self.config.absorbers), default=0.0)
        bound = 2.78 if method == 'rk4' else 2.0      # the scheme's stability interval
        step = float(np.min(bound / wn))
        return min(step, bound / rate) if rate > 0.0 else step

    def top_speed(self):
        """Highest reference speed of the current profile [rad/s] (its wander included)."""
        times, speeds, par = self._profile
        return float(np.max(np.abs(speeds)) + abs(par[0]))

    def explicit_frequency(self, omega=None):
        """Highest frequency [Hz] of what the exponential scheme integrates explicitly, at
        speed ``omega`` [rad/s] (default :meth:`top_speed`): each DMF as a spring between its
        two inertias alone (K1 + K2 + K_centrifugal Omega^2, the stuck friction
        k_h(Omega) A, the stop), each pendulum at its tuning order."""
        omega = self.top_speed() if omega is None else omega
        m0 = self._effective_m0()
        w2 = [0.0]
        for c in self.dmfs:
            p = c.params
            kh = p['k_h'] + hysteresis_speed_coefficient(p) * omega ** 2
            k = (p['K1'] + p['K2'] + p['K_centrifugal'] * omega ** 2 + kh * p['A']
                 + p['K_stop'])
            w2.append(k * (1.0 / m0[c.i] + 1.0 / m0[c.j]))
        for a in self.config.absorbers:
            w2.append((a.tuning_order * omega) ** 2)
            w2.append(self.pin_friction_rate(a, omega) ** 2)
        return math.sqrt(max(w2)) / (2.0 * math.pi)

    @staticmethod
    def pin_friction_rate(a, omega):
        """Rate [1/s] of the pin friction's regularisation at swing speed 0 and carrier speed
        ``omega``: its slope pin_friction m (R + l) Omega^2 / pin_slip_speed over the swing's
        inertia m l^2 + s I (a real eigenvalue the explicit schemes must resolve)."""
        if a.pin_friction <= 0.0:
            return 0.0
        m22 = a.m * a.l ** 2 + (a.I if a.body_turns else 0.0)
        return a.pin_friction * a.m * (a.R + a.l) * omega ** 2 / (a.pin_slip_speed * m22)

    def tracked_frequency(self, omega=None):
        """Highest frequency [Hz] that must come out right: the excitation's highest order
        (engine.cycle.max_order; external torques' orders and frequencies) at speed ``omega``
        [rad/s] (default :meth:`top_speed`)."""
        omega = self.top_speed() if omega is None else omega
        f_rot = omega / (2.0 * math.pi)
        f = [0.0]
        if self.config.engine is not None:
            f.append(self.config.engine.cycle['max_order'] * f_rot)
        for x in self.config.torques:
            f.append(x.order * f_rot if x.order > 0 else x.frequency)
        return max(f)

    def default_dt(self, method=None):
        """Step [s]: a whole fraction of the output period, at most ``solver.dt_max``.

        verlet, rk4: within the stability limit, ``stability_factor`` x :meth:`stable_step`.
        exp, etd4 (docs/model.md section 10): the shaft subsystem sets no limit; the step
        resolves the fastest thing integrated explicitly or tracked:
        dt <= min(stability_factor x limit / omega_explicit, 1 / (POINTS f_tracked)),
        i.e. 16 (exp) or 4 (etd4) steps per period of the highest excitation order at the
        top speed of the profile."""
        s = self.config.solver
        method = method or s['method']
        if method in ('exp', 'etd4'):
            dt = min(s['dt_max'], s['stability_factor'] * self.stable_step(method))
            f = self.tracked_frequency()
            if f > 0:
                dt = min(dt, 1.0 / ((EXP_POINTS if method == 'exp' else ETD4_POINTS) * f))
        else:
            cache = self.__dict__.setdefault('_stable_cache', {})
            if method not in cache:                      # an eigenproblem: once per method
                cache[method] = self.stable_step(method)
            dt = min(s['dt_max'], s['stability_factor'] * cache[method])
        per = 1.0 / s['output_rate']
        # 1e-308 Hz: math.ceil(inf), an OverflowError traceback.  A rate that is fine beside a
        # step that is not (a tiny inertia) is left to the step count's message, which names
        # solver.dt_max and the stiffest mode
        if not math.isfinite(per / dt) or (per / dt > 2e9 and per > 1.0):
            raise ConfigError(f'{self.config.path}: solver.output_rate: '
                              f'{s["output_rate"]:g} Hz stores one sample every {per:.3g} s, '
                              f'more than 2e9 time steps of {dt:.3g} s apart')
        steps = max(1, math.ceil(per / dt - 1e-9))
        return per / steps

    def _damping_propagator(self, dt):
        """(B, 1/M0) for the Verlet kernel: B = (I + dt/2 M0^-1 C)^-1 with C the linear
        dampers (shafts, absolute) and M0 each inertia plus its absorbers at phi = 0."""
        cache = self.__dict__.setdefault('_prop_cache', {})
        if dt not in cache:
            n = self.n
            m0 = self._effective_m0()
            C = np.diag([x.c_abs for x in self.config.inertias])
            for c in self.config.couplings:
                if c.kind == 'shaft':
                    v = c.params['c']
                    C[c.i, c.i] += v
                    C[c.j, c.j] += v
                    C[c.i, c.j] -= v
                    C[c.j, c.i] -= v
            inv_m0 = 1.0 / m0
            B = np.linalg.inv(np.eye(n) + 0.5 * dt * inv_m0[:, None] * C)
            cache[dt] = (np.ascontiguousarray(B), inv_m0)
        return cache[dt]

    def _effective_m0(self):
        """Each inertia plus its absorbers' effective inertia at phi = 0 [kg*m^2]."""
        m0 = np.array([x.J for x in self.config.inertias])
        for a in self.config.absorbers:
            s = 1.0 if a.body_turns else 0.0
            m12 = a.m * (a.l ** 2 + a.R * a.l) + s * a.I
            m22 = a.m * a.l ** 2 + s * a.I
            m0[a.carrier] += a.I + a.m * (a.R + a.l) ** 2 - m12 ** 2 / m22
        return m0

    def linear_couplings(self):
        """(i, j, K, c) arrays of the shafts: the couplings of the exp scheme's linear
        subsystem."""
        shafts = [c for c in self.config.couplings if c.kind == 'shaft']
        return (np.array([c.i for c in shafts], dtype=np.int64),
                np.array([c.j for c in shafts], dtype=np.int64),
                np.array([c.params['K'] for c in shafts], dtype=float),
                np.array([c.params['c'] for c in shafts], dtype=float))

    def shaft_matrices(self):
        """(K, C) of the exp scheme's linear subsystem: shafts and absolute dampers."""
        n = self.n
        K = np.zeros((n, n))
        C = np.diag([x.c_abs for x in self.config.inertias])
        for c in self.config.couplings:
            if c.kind == 'shaft':
                for mat, val in ((K, c.params['K']), (C, c.params['c'])):
                    mat[c.i, c.i] += val
                    mat[c.j, c.j] += val
                    mat[c.i, c.j] -= val
                    mat[c.j, c.i] -= val
        return K, C

    def shaft_components(self):
        """Connected components of the inertias joined by shafts (lists of indices)."""
        parent = list(range(self.n))

        def root(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i
        for c in self.config.couplings:
            if c.kind == 'shaft':
                parent[root(c.i)] = root(c.j)
        comps = {}
        for i in range(self.n):
            comps.setdefault(root(i), []).append(i)
        return sorted(comps.values())

    def active_inertias(self):
        """Inertias with anything but shafts and absolute dampers acting on them (engine
        cylinders, DMF ends, absorber carriers, loads, external torques): where the exp
        schemes' remainder acceleration can be non-zero."""
        cfg = self.config
        act = set(cfg.engine.cylinders) if cfg.engine is not None else set()
        for c in cfg.couplings:
            if c.kind != 'shaft':
                act |= {c.i, c.j}
        act |= {a.carrier for a in cfg.absorbers}
        act |= {ld.inertia for ld in cfg.loads}
        act |= {x.inertia for x in cfg.torques}
        return act

    def _etd4_propagator(self, dt):
        """Arrays for :func:`kernel.integrate_etd4` over the step ``dt``: 1/M0; per shaft
        component (c_ptr, c_idx), its active inertias (a_ptr, a_idx) and its matrices
        (m_ptr, mats; docs/model.md section 10); the shafts' (i, j, K, c); the absorber
        carriers (cr_i), their positions in a_idx (cr_pos) and their shafts (cs_ptr, cs_o,
        cs_k, cs_c)."""
        cache = self.__dict__.setdefault('_etd4_cache', {})
        if dt in cache:
            return cache[dt]
        m0 = self._effective_m0()
        K, C = self.shaft_matrices()
        active = self.active_inertias()
        c_ptr, c_idx, a_ptr, a_idx, m_ptr, blocks = [0], [], [0], [], [], []
        off = 0
        for comp in self.shaft_components():
            ix = np.array(comp)
            m = len(comp)
            act = [j for j, i in enumerate(comp) if i in active]
            p = len(act)
            L = self._finite_generator(m0[ix], K[np.ix_(ix, ix)], C[np.ix_(ix, ix)], dt)
            E2, (Q,) = phi_matrices(L, 0.5 * dt, p=1)
            E, (P1, P2, P3) = phi_matrices(L, dt, p=3)
            Q = Q[:, act]
            R = E2 @ Q - Q
            F = [(P1 - 3.0 * P2 + 4.0 * P3)[:, act], (2.0 * (P2 - 2.0 * P3))[:, act],
                 (4.0 * P3 - P2)[:, act]]
            for mat in (np.vstack([E2, E]), Q, np.hstack([R, 2.0 * Q]), np.hstack(F)):
                blocks.append(mat.ravel(order='F'))
            m_ptr.append(off)
            off += 8 * m * m + 12 * m * p
            c_idx.extend(comp)
            c_ptr.append(len(c_idx))
            a_idx.extend(comp[j] for j in act)
            a_ptr.append(len(a_idx))
        # the absorber carriers (kernel.rem_a): their place among the active inertias, and
        # their shafts (the other end, K, c)
        carriers = sorted({a.carrier for a in self.config.absorbers})
        cs_ptr, cs_o, cs_k, cs_c = [0], [], [], []
        for c in carriers:
            for sh in self.config.couplings:
                if sh.kind == 'shaft' and c in (sh.i, sh.j):
                    cs_o.append(sh.j if sh.i == c else sh.i)
                    cs_k.append(sh.params['K'])
                    cs_c.append(sh.params['c'])
            cs_ptr.append(len(cs_o))
        i64 = lambda x: np.array(x, dtype=np.int64)  # noqa: E731
        cache[dt] = ((1.0 / m0, i64(c_ptr), i64(c_idx), i64(a_ptr), i64(a_idx), i64(m_ptr),
                      np.ascontiguousarray(np.concatenate(blocks))) + self.linear_couplings()
                     + (i64(carriers), i64([a_idx.index(c) for c in carriers]), i64(cs_ptr),
                        i64(cs_o), np.array(cs_k, dtype=float), np.array(cs_c, dtype=float)))
        return cache[dt]

    def _exp_propagator(self, dt):
        """Arrays for :func:`kernel.integrate_exp` over the step ``dt``: 1/M0; per shaft
        component (c_ptr, c_idx, m_ptr, mats) [E | P1] and P2 of x' = L x + B g (exact);
        per cylinder (cy_comp, r_ptr, w_ptr, cmats) its sub-point rows and cubic weights."""
        cache = self.__dict__.setdefault('_exp_cache', {})
        if dt in cache:
            return cache[dt]
        m0 = self._effective_m0()
        K, C = self.shaft_matrices()
        comps = self.shaft_components()
        where = {i: (k, j) for k, comp in enumerate(comps) for j, i in enumerate(comp)}
        cyls = list(self.config.engine.cylinders) if self.config.engine is not None else []
        # Lagrange basis on the nodes 0, 1/3, 2/3, 1 of the step: l_s(u) = sum_k c[s, k] u^k
        nodes = np.array([0.0, 1.0, 2.0, 3.0]) / 3.0
        coef = np.array([np.polyfit(nodes, np.eye(4)[s], 3)[::-1] for s in range(4)])
        c_ptr, c_idx, m_ptr, blocks = [0], [], [], []
        cy_comp = np.zeros(len(cyls), dtype=np.int64)
        r_ptr = np.zeros(len(cyls), dtype=np.int64)
        w_ptr = np.zeros(len(cyls), dtype=np.int64)
        cblocks = []
        off = coff = 0
        for k, comp in enumerate(comps):
            ix = np.array(comp)
            m = len(comp)
            L = self._finite_generator(m0[ix], K[np.ix_(ix, ix)], C[np.ix_(ix, ix)], dt)
            E, Ps = phi_matrices(L, dt, p=4)
            blocks.append(np.hstack([E, Ps[0]]).ravel())
            blocks.append(Ps[1].ravel())
            m_ptr.append(off)
            off += 8 * m * m
            c_idx.extend(comp)
            c_ptr.append(len(c_idx))
            subs = [phi_matrices(L, dt * s / 3.0, p=1) for s in (1, 2, 3)]
            for c, i in enumerate(cyls):
                if where[i][0] != k:
                    continue
                j = where[i][1]
                cy_comp[c] = k
                rows = []
                for Es, (P1s,) in subs:
                    rows.append(np.concatenate([Es[j], P1s[j]]))
                    rows.append(np.concatenate([Es[m + j], P1s[m + j]]))
                r_ptr[c] = coff
                cblocks.append(np.concatenate(rows))
                coff += 6 * 3 * m
                W = [sum(coef[s, q] * math.factorial(q) * Ps[q][:, j] for q in range(4))
                     for s in (1, 2, 3)]
                w_ptr[c] = coff
                cblocks.append(np.concatenate(W))
                coff += 3 * 2 * m
        cmats = np.concatenate(cblocks) if cblocks and self.engine_cubic else np.zeros(1)
        cache[dt] = (1.0 / m0, np.array(c_ptr, dtype=np.int64),
                     np.array(c_idx, dtype=np.int64), np.array(m_ptr, dtype=np.int64),
                     np.ascontiguousarray(np.concatenate(blocks)), cy_comp, r_ptr, w_ptr,
                     np.ascontiguousarray(cmats)) + self.linear_couplings()
        return cache[dt]

    # -- initial state ------------------------------------------------------------------------
    def initial_state(self, omega0):
        """All inertias at ``omega0`` [rad/s], shafts pre-wound by the steady mean torques."""
        y = np.zeros(self.n_state)
        n = self.n
        y[n:2 * n] = omega0
        cfg = self.config
        drag = np.array([x.c_abs * omega0 for x in cfg.inertias])
        for ld in cfg.loads:
            drag[ld.inertia] += ld.T0 + ld.c1 * omega0 + ld.c2 * omega0 * abs(omega0)
        if cfg.engine is not None:
            for c in cfg.engine.cylinders:
                drag[c] += cfg.engine.friction * math.tanh(omega0)
        if cfg.engine is not None and cfg.governor is not None:
            drive = np.zeros(n)
            cyl = list(cfg.engine.cylinders)
            drive[cyl] = drag.sum() / len(cyl)
            _, K, _ = self.linear_matrices(omega0)
            # the static problem is singular (free chain): least squares, first angle at 0
            q = np.linalg.lstsq(K[:n, :n], drive - drag, rcond=None)[0]
            y[:n] = q - q[0]
        y[-2] = omega0          # governor: filtered speed starts at the speed, integral at 0
        return y

    # -- integration --------------------------------------------------------------------------
    def reset(self, omega0, t0=0.0):
        self.state = self.initial_state(omega0)
        self.t = t0

    def run(self, duration, dt=None, output_rate=None, method=None, max_steps=None):
        """Integrate ``duration`` seconds from the current state; return a :class:`Result`.

        ``method``: 'etd4' (exponential RK4: the linear shaft subsystem exact, four
        right-hand sides per step, the step set by the highest engine order), 'exp'
        (exponential trapezoid, one right-hand side per step, 2nd order), 'verlet'
        (Stormer-Verlet, one per step, bound by the crank modes) or 'rk4' (classic RK4, four
        per step, bound by the crank modes); all fixed-step.  The default is
        ``solver.method`` of the config.  ``max_steps``: refuse a run of more steps (default
        MAX_STEPS)."""
        import time
        if self.state is None:
            raise SolverError('model has no state: call reset(omega0) first')
        if not (duration > 0 and math.isfinite(duration)):
            raise SolverError(f'duration {duration!r} s must be positive')
        method = method or self.config.solver['method']
        if method not in METHODS:
            raise SolverError(f'method {method!r}: expected one of {", ".join(METHODS)}')
        rate = output_rate or self.config.solver['output_rate']
        dt = dt or self.default_dt(method)
        if not (dt > 0 and math.isfinite(dt)):
            raise SolverError(f'time step {dt!r} s must be positive')
        stride = max(1, int(round(1.0 / (rate * dt))))
        limit = MAX_STEPS if max_steps is None else max_steps
        if duration / dt > limit:
            raise SolverError(
                f'{duration:g} s at a time step of {dt:.3g} s would take {duration / dt:.3g} '
                f'steps (at most {limit:.0e}): check solver.dt_max and the stiffest '
                'coupling against the smallest inertia')
        n_steps = int(round(duration / dt))
        n_steps -= n_steps % stride
        n_out = n_steps // stride
        if n_out < 1:
            raise SolverError(f'duration {duration:g} s is shorter than one output sample '
                              f'({stride * dt:.3g} s at {rate:g} Hz)')
        out_t = np.empty(n_out)
        out_y = np.empty((n_out, self.n_state))
        out_a = np.empty((n_out, self.n))
        out_aux = np.empty((n_out, self.n_aux))
        w_max = self.config.solver['max_speed_rpm'] * RPM_TO_RAD_S
        work = np.zeros((WORK_ROWS, self.n_state + 3 * self.n + 3 * self.na + self.n_aux + 1))
        if method == 'etd4':
            extra = self._etd4_propagator(dt)
        elif method == 'exp':
            extra = self._exp_propagator(dt)
        elif method == 'verlet':
            extra = self._damping_propagator(dt)
        else:
            extra = ()
        kernel, params = KERNELS[method], self.params()
        # in pieces of about CHUNK_STEPS steps (whole output samples): the compiled kernel
        # holds the interpreter, so a signal (Ctrl-C) is acted on between pieces; the
        # pieces continue each other (docs/model.md section 10)
        per = max(1, CHUNK_STEPS // stride) * stride
        t_wall = time.perf_counter()
        done, status, t_end = 0, 0, self.t
        while done < n_steps and status == 0:
            steps = min(per, n_steps - done)
            r0, r1 = done // stride, (done + steps) // stride
            status, t_end = kernel(self.state, self.t + done * dt, dt, steps, stride, w_max,
                                   out_t[r0:r1], out_y[r0:r1], out_a[r0:r1], out_aux[r0:r1],
                                   params, *extra, work)
            done += steps
        wall = time.perf_counter() - t_wall
        if status == 1:
            raise SolverError(f'integration diverged: non-finite state at t = {t_end:.6f} s '
                              f'(dt = {dt:.3g} s); check stiffness, inertias and the profile')
        if status == 2:
            raise SolverError(f'integration diverged: a speed passed '
                              f'{self.config.solver["max_speed_rpm"]:g} rpm at t = {t_end:.6f} s')
        self.t = self.t + n_steps * dt
        return self._result(out_t, out_y, out_a, out_aux, wall)

    def _result(self, t, y, a, aux, wall):
        n, na, nd = self.n, self.na, self.nd
        return Result(t=t, q=y[:, :n], w=y[:, n:2 * n], a=a, phi=y[:, 2 * n:2 * n + na],
                      phid=y[:, 2 * n + na:2 * n + 2 * na],
                      z=y[:, 2 * n + 2 * na:2 * n + 2 * na + nd],
                      t_dmf=aux[:, N_AUX_FIXED:], imep=aux[:, 0], w_ref=aux[:, 1],
                      names=self.names, wall_time=wall)


def expm(A):
    """Matrix exponential by scaling and squaring of a Taylor series (numpy only; the
    series is summed to machine precision on ||A / 2^s|| <= 1/2)."""
    A = np.asarray(A, dtype=float)
    norm = np.linalg.norm(A, 1)
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = A / 2.0 ** s
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for k in range(1, 30):
        term = term @ X / k
        E = E + term
        if np.abs(term).max() <= 1e-18 * np.abs(E).max():
            break
    for _ in range(s):
        E = E @ E
    return E


def block_generator(m0, K, C):
    """L = [[0, I], [-M0^-1 K, -M0^-1 C]] of one shaft component (inertias ``m0``, its
    stiffness and damping blocks): x' = L x + B g for x = (q, w)."""
    m = len(m0)
    inv = 1.0 / np.asarray(m0, dtype=float)
    L = np.zeros((2 * m, 2 * m))
    L[:m, m:] = np.eye(m)
    L[m:, :m] = -inv[:, None] * K
    L[m:, m:] = -inv[:, None] * C
    return L


def phi_matrices(L, h, p=2):
    """(E, [P1, ..., Pp]) for x' = L x + B g, B = [0; I] (L is 2m x 2m, g has m entries):
    E = exp(hL), Pk = h phi_k(hL) B, so that over one step x(h) = E x + P1 g0 + P2 (g1 - g0)
    for g linear in t from g0 to g1, and generally int_0^h exp(L (h - s)) B (s / h)^k ds =
    k! P(k+1).  From one exponential of the augmented matrix
    [[hL, hB, 0 ..], [0, 0, I, ..], .., [0 .. 0]] (first block row [E, P1, ..., Pp])."""
    d = L.shape[0]
    m = d // 2
    A = np.zeros((d + p * m, d + p * m))
    A[:d, :d] = h * L
    A[m:d, d:d + m] = h * np.eye(m)
    for k in range(1, p):
        A[d + (k - 1) * m:d + k * m, d + k * m:d + (k + 1) * m] = np.eye(m)
    X = expm(A)
    return X[:d, :d], [X[:d, d + k * m:d + (k + 1) * m] for k in range(p)]


def simulate(config, profile, rpm=None, duration=None, output_rate=None, dt=None, method=None,
             max_steps=None):
    """Build a model, run one profile from its start speed and return the Result."""
    model = Model(config)
    times, speeds, amp, hz, default_duration = profile_table(config, profile, rpm, duration)
    model.set_profile(times, speeds, amp, hz)
    model.reset(speeds[0])
    return model.run(duration or default_duration, dt=dt, output_rate=output_rate,
                     method=method, max_steps=max_steps)


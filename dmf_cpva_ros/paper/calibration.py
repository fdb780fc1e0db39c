"""Identification of the unknown chain parameters from the paper's own published results,
judged on held-out points (docs/model.md section 9).

Data (every number the paper published, docs/model.md section 8):

* the simulation study, Table 4: overall J8 and J10 at idle (800 rpm) and 1000-3000 rpm for
  the DMF, DMF + simple CPVA and DMF + bifilar CPVA, used as the ratios J10 / J8 (the paper's
  absolute levels rest on its estimated torques) and the level of J8 (the excitation);
* the vehicle tests, Tables 6-11: attenuation J8 -> J10 at idle (overall and 2nd order) and of
  the 2nd order in the run-up, DMF and DMF + bifilar.

Fit subset: Table 4 at 800, 1000, 2000, 3000 rpm; the vehicle tests at idle and 1000, 2000,
3000 rpm.  Held out (never enter the fit): Table 4 at 1500 and 2500 rpm, the vehicle tests at
1500, 2500 and 3400 rpm.

Two kinds of chain (docs/model.md section 9): the study chains (``calibrated/study/``) are the
paper's simulated 11-DOF chain with its DMF model (its ref. [24]: speed-dependent stiffness,
Bouc-Wen friction, no speed-dependent friction) and a fitted ``engine.excitation_gain`` (the
paper's estimated torques); the vehicle-test chains are the test car: the driving ones on its
driveline (``car_driving_*.yaml``: CVT input side, halfshafts, wheels, tyres), all with the
tested DMF's own arc-spring friction, on the parametric engine (gain 1).  The elastic DMF, the
absorbers and the clutch are shared; each parameter's scope says which chains it acts on.

Residuals, each scaled by the tolerance of its goal: log(J10/J8 model / paper) / log 1.25 and
log(J8 model / paper) / log 1.25 for Table 4, (model - paper) / 5 %-points for the tests.
Bounded least squares in log-parameter space (scipy, trust region reflective); the parameter
uncertainty is the Gauss-Newton covariance s^2 (J^T J)^-1 of the final Jacobian.  The steady
simulations of one evaluation run in parallel worker processes.
"""
from concurrent.futures import ProcessPoolExecutor
import copy
import csv
import math
import os
import time

import numpy as np
import yaml

from ..config import build_config, read_raw
from ..errors import ConfigError
from ..outputs import atomic_open, say, stop_pool, worker_signals
from ..sweep import eta_text
from .attenuation import PAPER_IDLE, PAPER_RUNUP

FIT_RPM = (1000, 2000, 3000)               # vehicle-test run-up points in the fit
HELD_OUT_RPM = (1500, 2500, 3400)          # vehicle-test run-up points held out
T4_FIT_RPM = (800, 1000, 2000, 3000)       # Table 4 speeds in the fit (800: idle chain)
T4_HELD_OUT_RPM = (1500, 2500)             # Table 4 speeds held out
IDLE_RPM = 750.0                           # vehicle-test idle speed
TEST_CHAINS = ('idle_dmf', 'idle_bifilar', 'driving_dmf', 'driving_bifilar')
# the source file of each vehicle-test chain: idle as in the paper's chain (clutch open,
# neutral); driving with the test car's driveline (car_driving_*.yaml, docs/model.md section 4)
TEST_SOURCES = {'idle_dmf': 'idle_dmf', 'idle_bifilar': 'idle_bifilar',
                'driving_dmf': 'car_driving_dmf', 'driving_bifilar': 'car_driving_bifilar'}
STUDY_DAMPERS = ('dmf', 'simple', 'bifilar')
STUDY_CHAINS = tuple(f'{c}_{d}' for c in ('idle', 'driving') for d in STUDY_DAMPERS)
CHAINS = TEST_CHAINS                       # the vehicle-test chains (config/calibrated/)
STUDY_SUBDIR = 'study'                     # config/calibrated/study/: the study chains
T4_TOL = math.log(1.25)                    # Table 4 goal: within 25 %
TEST_TOL = 5.0                             # vehicle-test goal: within 5 %-points
DURATION, SETTLE = 2.2, 1.5                # steady runs [s]

# the paper's Table 4 (overall, rad/s^2): rpm -> (J8, J10 DMF, J10 simple, J10 bifilar)
PAPER_TABLE4 = {
    800: (210, 90, 53, 30), 1000: (1350, 800, 495, 152), 1500: (1065, 250, 165, 80),
    2000: (1030, 115, 92, 31), 2500: (1030, 95, 85, 23), 3000: (1030, 96, 85, 21),
}


def _dmf(raw):
    return ('couplings', next(k for k, c in enumerate(raw['couplings'])
                              if c.get('type') == 'dmf'))


def _input(raw):
    return ('couplings', next(k for k, c in enumerate(raw['couplings'])
                              if c.get('between') == ['secondary', 'input_shaft']))


def _between(a, b):
    def path(raw):
        return ('couplings', next(k for k, c in enumerate(raw['couplings'])
                                  if c.get('between') == [a, b]))
    return path


def _inertia(name):
    def path(raw):
        return ('inertias', next(k for k, i in enumerate(raw['inertias'])
                                 if i.get('name') == name))
    return path


def _absorber(kind):
    def path(raw):
        absorbers = raw.get('absorbers') or []
        k = next(k for k, a in enumerate(absorbers) if a.get('type') == kind)
        return ('absorbers', k)
    return path


# name, unit, key path on a raw chain, lower, upper, chains ('all'; 'study': the paper's
# simulated chains; 'car': the vehicle-test chains, the tested DMF in the test car), bound source
PARAMS = (
    ('dmf_K1', 'N*m/rad', lambda r: _dmf(r) + ('K1',), 100.0, 3000.0, 'all',
     'arc-spring rates of production DMFs, ~2-50 N*m/deg'),
    ('dmf_K_centrifugal', 'N*m*s^2/rad^3', lambda r: _dmf(r) + ('K_centrifugal',), 1.0e-5,
     0.05, 'all', 'speed-dependent arc-spring stiffness (ref. [24]): at most +4900 N*m/rad '
     'at 3000 rpm'),
    ('dmf_k_h', 'N*m/rad', lambda r: _dmf(r) + ('k_h',), 1.0, 5000.0, 'study',
     "the paper's simulated DMF (its ref. [24]: Bouc-Wen friction, no speed-dependent "
     'friction): k_h z_u of 0.02-100 N*m'),
    ('dmf_c', 'N*m*s/rad', lambda r: _dmf(r) + ('c',), 0.02, 20.0, 'all',
     'grease drag in the spring channel'),
    ('bifilar_Ca', 'N*m*s/rad', lambda r: _absorber('bifilar')(r) + ('Ca',), 1.0e-4, 1.0,
     'all', 'rolling pendulum damping, damping ratio Ca / (2 m l^2 n Omega) 7e-5 .. 0.7 at '
     '3500 rpm, 3e-4 .. 3.4 at 750 rpm'),
    ('simple_Ca', 'N*m*s/rad', lambda r: _absorber('simple')(r) + ('Ca',), 1.0e-4, 20.0,
     'study', 'single-pin pendulum: damping ratio 1e-4 at 3000 rpm up to a pendulum held by '
     'its pin friction / stops (damping ratio ~100 at 1000 rpm)'),
    ('simple_pin', 'm', lambda r: _absorber('simple')(r) + ('pin_friction',), 1.0e-6, 1.0e-3,
     'study', 'sliding friction at the single pin, pressed by the centrifugal force: friction '
     'coefficient 0.002 (needle bearing) .. 0.2 (dry plain bushing) x pin radius 0.5 .. 5 mm'),
    ('input_K', 'N*m/rad', lambda r: _input(r) + ('K',), 1.0e3, 1.0e5, 'all',
     'clutch disc + input shaft, 1e3 .. 1e5 N*m/rad'),
    ('input_c', 'N*m*s/rad', lambda r: _input(r) + ('c',), 0.01, 20.0, 'all',
     'clutch-damper hysteresis and gear drag: damping ratio ~0.001 .. 0.5 of the clutch mode '
     '(K_in up to 2e4 N*m/rad against ~0.04 kg*m^2)'),
    ('sim_gain', '-', lambda r: ('engine', 'excitation_gain'), 0.2, 5.0, 'study',
     "the paper's estimated torques against the parametric engine"),
    ('car_k_h', 'N*m/rad', lambda r: _dmf(r) + ('k_h',), 1.0, 5000.0, 'car',
     "the tested DMF's arc springs at standstill: friction k_h z_u of 0.02-100 N*m"),
    ('car_mu_arc', '-', lambda r: _dmf(r) + ('mu_arc',), 0.02, 0.6, 'car',
     'greased steel coils on the steel guide shell of the tested DMF'),
    ('car_wrap_angle', 'rad', lambda r: _dmf(r) + ('wrap_angle',), 0.2, 3.0, 'car',
     'angle an arc spring of the tested DMF lies on its guide (capstan friction '
     '(1 - exp(-mu_arc theta)) x the spring torque): up to ~170 deg, two springs of about '
     'half the circumference each'),
    ('car_bifilar_l', 'm', lambda r: _absorber('bifilar')(r) + ('l',), 0.0212, 0.0310, 'car',
     "the tested sample bifilar's effective pendulum length: tuning order sqrt(R / l) "
     '2.3 .. 1.9 about the nominal 2 (R = 112 mm); CPVAs are detuned on purpose, mostly '
     'overtuned by a few percent (Haddow and Shaw 2003; Shaw, Schmitz and Haddow 2006), and '
     "a sample part's roller paths carry their manufacturing tolerance"),
    # the paper's simulated chain's own clutch and swing damping (structure T, docs/model.md
    # section 9): its Fig. 5 chain has a clutch where the test car has a CVT's input, and
    # its bifilar is a design, the tested one a sample.  Tied to the shared value (TIES)
    # until the stage that frees them; set after the shared ones, so they win on the study
    # chains.
    ('study_input_K', 'N*m/rad', lambda r: _input(r) + ('K',), 1.0e3, 1.0e5, 'study',
     "the paper's simulated clutch disc + input shaft, 1e3 .. 1e5 N*m/rad"),
    ('study_input_c', 'N*m*s/rad', lambda r: _input(r) + ('c',), 0.01, 20.0, 'study',
     "the paper's simulated clutch: damping ratio ~0.001 .. 0.5 of its clutch mode"),
    ('study_bifilar_Ca', 'N*m*s/rad', lambda r: _absorber('bifilar')(r) + ('Ca',), 1.0e-4,
     1.0, 'study', "the paper's simulated bifilar: rolling pendulum damping (as bifilar_Ca)"),
)
# a study-only parameter -> the shared one whose value it keeps while no stage has freed it
TIES = {'study_input_K': 'input_K', 'study_input_c': 'input_c',
        'study_bifilar_Ca': 'bifilar_Ca'}
# Tried and not shipped (docs/model.md section 9, structure I): the tested bifilar's swing
# damping growing with the speed, a row
#   ('car_bifilar_Ca_speed', 'N*m*s^2/rad^2', lambda r: _absorber('bifilar')(r) + ('Ca_speed',),
#    1.0e-6, 2.0e-3, 'car', 'damping ratio 3e-4 .. 0.5'), cold start 2e-4.
# cold-start values of parameters whose key the documented chains do not carry (the term
# is off in the documented defaults, docs/model.md section 3)
START = {'car_wrap_angle': 1.0, 'simple_pin': 3.0e-5}
SCOPES = {'all': lambda name: True, 'study': lambda name: name.startswith('study/'),
          'car': lambda name: not name.startswith('study/')}
NAMES = tuple(p[0] for p in PARAMS)
UNITS = {p[0]: p[1] for p in PARAMS}
BOUNDS = {p[0]: (p[3], p[4]) for p in PARAMS}


def _get(raw, path):
    node = raw
    for key in path:
        node = node[key]
    return float(node)


def _set(raw, path, value):
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = float(value)


def load_raws(config_dir):
    """The raw chains: vehicle tests under their names, the study chains as 'study/<name>'."""
    out = {name: read_raw(os.path.join(config_dir, f'{TEST_SOURCES[name]}.yaml'))
           for name in TEST_CHAINS}
    for name in STUDY_CHAINS:
        raw = read_raw(os.path.join(config_dir, f'{name}.yaml'))
        # the paper's simulated DMF (its ref. [24]) has a speed-dependent stiffness and a
        # Bouc-Wen friction, no speed-dependent friction (docs/model.md section 9)
        raw['couplings'][_dmf(raw)[1]]['mu_arc'] = 0.0
        out[f'{STUDY_SUBDIR}/{name}'] = raw
    return out


def apply(raws, values):
    """Copies of the raw chains with the parameter values set where the chain has them
    (study-only parameters on the study chains only)."""
    out = {}
    for name, raw in raws.items():
        r = copy.deepcopy(raw)
        for pname, _, path_of, _, _, scope, _ in PARAMS:
            if pname not in values or not SCOPES[scope](name):
                continue
            try:
                path = path_of(r)
                node = r
                for key in path[:-1]:
                    node = node[key]
            except (KeyError, IndexError, StopIteration, TypeError):
                continue                          # e.g. no absorber of that kind in this chain
            _set(r, path, values[pname])
        out[name] = r
    return out


def defaults(raws):
    vals = {}
    for pname, _, path_of, _, _, scope, _ in PARAMS:
        for name, raw in raws.items():
            if not SCOPES[scope](name):
                continue
            try:
                vals[pname] = _get(raw, path_of(raw))
                break
            except (KeyError, IndexError, StopIteration, TypeError):
                continue
        vals.setdefault(pname, START.get(pname, 1.0))   # excitation_gain: schema default 1
    return vals


# -- the cases: one steady simulation each -----------------------------------------------------
def cases(t4_rpm=T4_FIT_RPM, test_rpm=FIT_RPM):
    """(chain key, rpm) of every steady simulation the points at these speeds need."""
    out = []
    for rpm in t4_rpm:
        cond = 'idle' if rpm < 900 else 'driving'
        out += [(f'{STUDY_SUBDIR}/{cond}_{d}', rpm) for d in STUDY_DAMPERS]
    for d in ('dmf', 'bifilar'):
        out.append((f'idle_{d}', IDLE_RPM))
        out += [(f'driving_{d}', rpm) for rpm in test_rpm]
    return out


RUNUP_TORQUE = False    # True: driving test points carry the run-up's drive torque (structure K)


def runup_torque(cfg):
    """Mean torque [N*m] through the DMF in the vehicle test's run-up beyond the road load:
    the inertias behind the DMF (secondary side, driveline, vehicle, absorbers on them)
    accelerated at the run-up's rate (profiles.runup: end - start speed over ramp_time)."""
    from ..units import RPM_TO_RAD_S
    p = cfg.profiles['runup']
    rate = (p['end_rpm'] - p['start_rpm']) * RPM_TO_RAD_S / p['ramp_time']
    j0 = next(c.j for c in cfg.couplings if c.kind == 'dmf')
    j_down = sum(x.J for k, x in enumerate(cfg.inertias) if k >= j0)
    j_down += sum(a.I + a.m * (a.R + a.l) ** 2 for a in cfg.absorbers if a.carrier >= j0)
    return j_down * rate


def as_runup(raw, cfg):
    """A copy of a driving test chain whose first road load carries :func:`runup_torque` too,
    so that a steady run sees the drive torque of the run-up (docs/model.md section 9)."""
    out = copy.deepcopy(raw)
    out['loads'][0]['T0'] = float(out['loads'][0].get('T0', 0.0)) + runup_torque(cfg)
    return out


def _run_case(args):
    """Worker: (raw, name, rpm) -> (J8 overall, J8 2nd, J10 overall, J10 2nd).  The driving
    test chains run steady with the run-up's drive torque (:func:`as_runup`)."""
    from .study import steady_point
    raw, name, rpm = args
    try:
        cfg = build_config(raw, name)
        if RUNUP_TORQUE and name in ('driving_dmf', 'driving_bifilar') and raw.get('loads'):
            cfg = build_config(as_runup(raw, cfg), name)
        return tuple(float(v) for v in steady_point(cfg, rpm, duration=DURATION,
                                                    settle=SETTLE))
    except Exception as err:  # noqa: BLE001 - a diverging trial point is reported, not fatal
        return str(err)


class Evaluator:
    """Runs the cases of a parameter set in parallel worker processes."""

    def __init__(self, raws, workers=None):
        self.raws = raws
        self.workers = workers or max(1, min(2, os.cpu_count() or 1))
        self.pool = ProcessPoolExecutor(self.workers, initializer=worker_signals) \
            if self.workers > 1 else None

    def close(self, now=False):
        """Shut the pool down; ``now`` (an interrupt): end the running cases at once."""
        if self.pool is not None:
            if now:
                stop_pool(self.pool)
            else:
                self.pool.shutdown()

    def run(self, values, case_list):
        chains = apply(self.raws, values)
        jobs = [(chains[name], name, rpm) for name, rpm in case_list]
        if self.pool is None:
            res = [_run_case(j) for j in jobs]
        else:
            res = list(self.pool.map(_run_case, jobs))
        bad = [(c, r) for c, r in zip(case_list, res) if isinstance(r, str)]
        if bad:
            raise ConfigError(f'{bad[0][0][0]} at {bad[0][0][1]:g} rpm: {bad[0][1]}')
        return dict(zip(case_list, res))


def predictions(sims, t4_rpm=T4_FIT_RPM, test_rpm=FIT_RPM):
    """Model values of the points from the simulations: Table 4 ratios and J8 levels, test
    attenuations [%].  Keys: ('t4_ratio', rpm, damper), ('t4_j8', rpm, 'dmf'),
    ('idle_overall' | 'idle_order2', 750, damper), ('runup_order2', rpm, damper)."""
    out = {}
    for rpm in t4_rpm:
        cond = 'idle' if rpm < 900 else 'driving'
        for d in STUDY_DAMPERS:
            j8o, _, j10o, _ = sims[f'{STUDY_SUBDIR}/{cond}_{d}', rpm]
            out['t4_ratio', rpm, d] = j10o / j8o
        out['t4_j8', rpm, 'dmf'] = sims[f'{STUDY_SUBDIR}/{cond}_dmf', rpm][0]
        # what the simple absorber adds to the DMF chain: its transmissibility over the DMF's
        out['t4_simple_dmf', rpm, 'simple'] = (out['t4_ratio', rpm, 'simple']
                                               / out['t4_ratio', rpm, 'dmf'])
    for d in ('dmf', 'bifilar'):
        j8o, j8, j10o, j10 = sims[f'idle_{d}', IDLE_RPM]
        out['idle_overall', 750, d] = 100 * (1 - j10o / j8o)
        out['idle_order2', 750, d] = 100 * (1 - j10 / j8)
        for rpm in test_rpm:
            _, j8, _, j10 = sims[f'driving_{d}', rpm]
            out['runup_order2', rpm, d] = 100 * (1 - j10 / j8)
    return out


def paper_value(key):
    kind, rpm, d = key
    if kind == 't4_ratio':
        p = PAPER_TABLE4[rpm]
        return p[1 + STUDY_DAMPERS.index(d)] / p[0]
    if kind == 't4_simple_dmf':
        p = PAPER_TABLE4[rpm]
        return p[2] / p[1]
    if kind == 't4_j8':
        return float(PAPER_TABLE4[rpm][0])
    if kind == 'idle_overall':
        return PAPER_IDLE[d]['overall']
    if kind == 'idle_order2':
        return PAPER_IDLE[d]['order2']
    return PAPER_RUNUP[d][rpm]


def scaled_error(key, model):
    """Error in units of the goal's tolerance (1.0 = at the tolerance)."""
    if key[0].startswith('t4'):
        return math.log(model / paper_value(key)) / T4_TOL
    return (model - paper_value(key)) / TEST_TOL


def in_fit(key):
    """Whether a point enters the fit's residuals.  The simple absorber enters by its
    transmissibility over the DMF chain's at the same speed (``t4_simple_dmf``), not by its
    own J10 / J8: its parameters act on its chain only, so that fitted on its own ratio they
    would make up for the DMF chain's miss at the same speed (the DMF's 1000 rpm ratio is
    half the paper's) by holding the pendulum still (docs/model.md section 9).  Its own
    J10 / J8 is still reported, and judged at the held-out speeds."""
    return not (key[0] == 't4_ratio' and key[2] == 'simple')


def paper_targets(t4_rpm=T4_FIT_RPM, test_rpm=FIT_RPM):
    """The paper's values of the fit's points at these speeds."""
    keys = predictions(_dummy_sims(t4_rpm, test_rpm), t4_rpm, test_rpm)
    return {k: paper_value(k) for k in keys if in_fit(k)}


def _dummy_sims(t4_rpm, test_rpm):
    return {c: (1.0, 1.0, 0.5, 0.5) for c in cases(t4_rpm, test_rpm)}


def is_held_out(key):
    kind, rpm, _ = key
    if kind.startswith('t4'):
        return rpm in T4_HELD_OUT_RPM
    return kind == 'runup_order2' and rpm in HELD_OUT_RPM


# -- the fit ------------------------------------------------------------------------------------
def tie(values, ties):
    """``values`` with every name of ``ties`` set to its shared parameter's value (TIES)."""
    out = dict(values)
    for name in ties:
        if TIES[name] in out:
            out[name] = out[TIES[name]]
    return out


def fit(config_dir, max_evals=100, progress=None, workers=None, names=NAMES, start=None,
        jac_names=None, ties=()):
    """Bounded least squares on the fit points from ``start`` (default: the documented
    defaults of the chains), ``names`` free, the others held at ``start``.  The Jacobian of
    the uncertainty is taken over ``jac_names`` (default ``names``: after a fit of a few
    parameters, all of them, so that every std accounts for the others).  Returns a dict:
    values, std (per parameter), history [(values, rms)], raws, jac (scaled residuals per
    log-parameter), residuals, rms.  ``ties``: study-only parameters (TIES) that follow their
    shared parameter throughout (neither free nor held)."""
    from scipy.optimize import least_squares
    progress = progress or say
    raws = load_raws(config_dir)
    start = dict(defaults(raws), **(start or {}))
    names = tuple(names)
    ties = tuple(n for n in ties if n not in names)
    fixed = {k: v for k, v in start.items() if k not in names}
    lo = np.log([BOUNDS[n][0] for n in names])
    hi = np.log([BOUNDS[n][1] for n in names])
    x0 = np.clip(np.log([start[n] for n in names]), lo + 0.02, hi - 0.02)
    case_list = cases()
    history = []
    t0 = time.perf_counter()
    phase = {'jac': None, 't': 0.0}        # progress: the fit, then the Jacobian's count
    ev = Evaluator(raws, workers)

    def residual(x, over=names, base=fixed):
        vals = tie(dict(base, **dict(zip(over, np.exp(x)))), ties)
        try:
            pred = predictions(ev.run(vals, case_list))
        except ConfigError as err:
            progress(f'  trial rejected: {err}')
            return np.full(len(keys), 20.0)
        r = np.array([scaled_error(k, pred[k]) for k in keys])
        history.append((vals, float(np.sqrt(np.mean(r ** 2)))))
        spent = time.perf_counter() - t0
        if phase['jac'] is None:            # the fit: its budget bounds what is left
            where = f'evaluation {len(history):3d} of at most {max_evals}'
            left = (max_evals - len(history)) * spent / len(history)
            more = f'; at most about {eta_text(left)} more' if len(history) < max_evals else ''
        else:                               # the Jacobian: a known count
            phase['jac'] += 1
            where = f'Jacobian {phase["jac"]:2d} of {len(jac_names)}'
            per = (spent - phase['t']) / phase['jac']
            more = (f'; about {eta_text(per * (len(jac_names) - phase["jac"]))} more'
                    if phase['jac'] < len(jac_names) else '')
        progress(f'  {where}: rms {history[-1][1]:6.3f} tolerances  ({spent:.0f} s{more})')
        return r

    keys = sorted(k for k in predictions(_dummy_sims(T4_FIT_RPM, FIT_RPM)) if in_fit(k))
    best = {'x': x0, 'r': None}

    def tracked(x):
        if len(history) >= max_evals:
            raise _Budget
        r = residual(x)
        if best['r'] is None or np.sum(r ** 2) < np.sum(best['r'] ** 2):
            best.update(x=np.array(x), r=r)
        return r

    try:
        try:
            least_squares(tracked, x0, bounds=(lo, hi), diff_step=0.03, x_scale=1.0,
                          method='trf', ftol=1e-3, xtol=1e-3)
        except _Budget:
            progress(f'  evaluation budget ({max_evals}) reached: best point kept')
        x, r = best['x'], best['r']
        if r is None:                    # a budget of 0: the start point, evaluated once
            r = residual(x)
        values = tie(dict(fixed, **dict(zip(names, np.exp(x)))), ties)
        jac_names = tuple(names if jac_names is None else jac_names)
        if jac_names:
            progress(f'  Jacobian of {len(jac_names)} parameters at the best point '
                     f'(uncertainty) ...')
        phase.update(jac=0, t=time.perf_counter() - t0)
        xj = np.log([values[n] for n in jac_names])
        hij = np.log([BOUNDS[n][1] for n in jac_names])
        jac = np.empty((len(r), len(xj)))
        for k in range(len(xj)):
            h = 0.03 if xj[k] + 0.03 <= hij[k] else -0.03
            xk = np.array(xj)
            xk[k] += h
            jac[:, k] = (residual(xk, jac_names, values) - r) / h
    except BaseException:      # an interrupt: end the running cases now
        ev.close(now=True)
        raise
    ev.close()
    std = uncertainty(jac, r, values, jac_names) if jac_names else {}
    return {'values': values, 'std': std, 'history': history, 'raws': raws, 'jac': jac,
            'residuals': dict(zip(keys, r)), 'names': names, 'jac_names': jac_names,
            'rms': float(np.sqrt(np.mean(r ** 2))), 'wall': time.perf_counter() - t0}


class _Budget(Exception):
    """The evaluation budget of the fit is spent."""


def uncertainty(jac, res, values, names):
    """1-sigma std of each parameter from the Gauss-Newton covariance s^2 (J^T J)^-1 of the
    log-parameters (J: scaled residuals per log-parameter), mapped by d value = value d log."""
    m, p = jac.shape
    s2 = float(np.sum(res ** 2)) / max(1, m - p)
    cov = np.linalg.pinv(jac.T @ jac) * s2
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return {n: values[n] * float(sd[k]) for k, n in enumerate(names)}


def evaluate_points(raws, values, workers=None, t4_rpm=T4_FIT_RPM + T4_HELD_OUT_RPM,
                    test_rpm=FIT_RPM + HELD_OUT_RPM):
    """Model values at every point (fit and held out) for one parameter set."""
    ev = Evaluator(raws, workers)
    try:
        sims = ev.run(values, cases(t4_rpm, test_rpm))
    except BaseException:      # an interrupt: end the running cases now
        ev.close(now=True)
        raise
    ev.close()
    return predictions(sims, t4_rpm, test_rpm)


def ablation_overrides(raws, values):
    """(label, raw chains) of the ablations: hysteresis removed, its speed dependence removed
    (constant friction torque equal to the identified one at 2000 rpm), pendulum inertia
    removed (I = 0 on every absorber), the simple pendulum's pin friction removed."""
    from ..model.chain import friction_torque, saturation
    from ..units import RPM_TO_RAD_S
    full = apply(raws, values)
    out = [('full model', full)]

    def modified(fn):
        chains = copy.deepcopy(full)
        for raw in chains.values():
            fn(raw)
        return chains

    def no_hyst(raw):
        p = raw['couplings'][_dmf(raw)[1]]
        p['k_h'] = 0.0
        p['mu_arc'] = 0.0

    def no_speed(raw):
        # the centrifugal part frozen at 2000 rpm (m_arc = 0); the spring-force part, if any,
        # keeps its mu_arc
        p = raw['couplings'][_dmf(raw)[1]]
        full_p = dict(A=p['A'], b=p['b'], g=p['g'], n=p['n'], k_h=p['k_h'],
                      mu_arc=p.get('mu_arc', 0.0), m_arc=p.get('m_arc', 0.0),
                      r_arc=p.get('r_arc', 0.0))
        t_f = friction_torque(full_p, 2000.0 * RPM_TO_RAD_S)
        p['k_h'] = t_f / saturation(full_p)
        p['m_arc'] = 0.0

    def no_torque(raw):
        raw['couplings'][_dmf(raw)[1]]['wrap_angle'] = 0.0

    def no_speed_damping(raw):
        for a in raw.get('absorbers') or []:
            a['Ca_speed'] = 0.0

    def no_inertia(raw):
        for a in raw.get('absorbers') or []:
            a['I'] = 0.0

    def no_pin(raw):
        for a in raw.get('absorbers') or []:
            a['pin_friction'] = 0.0

    out.append(('hysteresis removed', modified(no_hyst)))
    out.append(('speed dependence removed (friction fixed at its 2000 rpm value)',
                modified(no_speed)))
    out.append(('pendulum inertia removed (I = 0)', modified(no_inertia)))
    if any(a.get('pin_friction', 0.0) > 0
           for r in full.values() for a in r.get('absorbers') or []):
        out.append(("the simple pendulum's pin friction removed", modified(no_pin)))
    nominal = copy.deepcopy(full)           # the tested bifilar back at the design's tuning
    for name, raw in nominal.items():
        for a, a0 in zip(raw.get('absorbers') or [], raws[name].get('absorbers') or []):
            a['l'] = a0['l']
    if any(a['l'] != a0['l'] for name, r in full.items()
           for a, a0 in zip(r.get('absorbers') or [], raws[name].get('absorbers') or [])):
        out.append(("tested bifilar at the design tuning (the source chain's l)", nominal))
    if any(r['couplings'][_dmf(r)[1]].get('wrap_angle', 0.0) > 0 for r in full.values()):
        out.append(('spring-force friction removed (wrap_angle = 0)', modified(no_torque)))
    if any(a.get('Ca_speed', 0.0) > 0 for r in full.values() for a in r.get('absorbers') or []):
        out.append(('speed-proportional swing damping removed (Ca_speed = 0)',
                    modified(no_speed_damping)))
    return out


def run_ablation(raws, values, workers=None, progress=None):
    """Held-out errors (steady simulations) of every ablation: list of (label, {key: model})."""
    progress = progress or (lambda m: None)
    held = [c for c in cases(T4_HELD_OUT_RPM, HELD_OUT_RPM) if not c[0].startswith('idle')]
    rows = []
    for label, chains in ablation_overrides(raws, values):
        ev = Evaluator(chains, workers)
        try:
            sims = ev.run({}, held)
        except BaseException:      # an interrupt: end the running cases now
            ev.close(now=True)
            raise
        ev.close()
        pred = {}
        for rpm in T4_HELD_OUT_RPM:
            for d in STUDY_DAMPERS:
                j8o, _, j10o, _ = sims[f'{STUDY_SUBDIR}/driving_{d}', rpm]
                pred['t4_ratio', rpm, d] = j10o / j8o
        for d in ('dmf', 'bifilar'):
            for rpm in HELD_OUT_RPM:
                _, j8, _, j10 = sims[f'driving_{d}', rpm]
                pred['runup_order2', rpm, d] = 100 * (1 - j10 / j8)
        rows.append((label, pred))
        progress(f'  ablation: {label} done')
    return rows


# -- files --------------------------------------------------------------------------------------
# The identification's stages (docs/model.md section 9): the chain - every parameter but the
# tested bifilar's tuning, which is held at the design's - then that tuning alone, on the same
# fit points, the chain held.  Fitted jointly (structure L) the tuning and the shared clutch
# trade against each other: the clutch moves to the bifilar test points, the DMF test chain
# then isolates too well at high speed, and dmf_K1 runs onto its bound.
# (label, parameters free, parameters reset to the source chains' values at the stage's start)
# Then the paper's simulated chain's own clutch and swing damping (structure T), the rest
# held: until then they follow the shared clutch and swing damping (TIES), so that the chain
# is identified on every point first and the study chain only then parts from the test car.
STAGES = (
    ('the chain, the tested bifilar at its design tuning',
     tuple(p[0] for p in PARAMS if p[0] != 'car_bifilar_l' and p[0] not in TIES),
     ('car_bifilar_l',)),
    ("the tested bifilar's tuning, the chain held", ('car_bifilar_l',), ()),
    ("the paper's simulated chain's own clutch and swing damping, the rest held",
     tuple(TIES), ()),
)


def check_free(names):
    """Refuse names that are not parameters of the fit (``--free``), listing those that are."""
    unknown = [n for n in names if n not in NAMES]
    if unknown:
        raise ConfigError(f'--free {",".join(unknown)}: not a parameter of the fit; expected '
                          f'some of {", ".join(NAMES)}')


def run_calibration(config_dir, out_dir, max_evals=40, workers=None, progress=None, warm=True,
                    free=None):
    """The whole ``dmf-cpva calibrate``: fit, every point (fit and held out), ablation;
    writes the chains, calibration.csv, fit_points.csv and ablation.csv into ``out_dir``.
    ``warm``: start from the values of an existing ``out_dir/calibration.csv`` (a continuation
    of the previous fit on the same fit points), else from the documented defaults.
    ``free``: the parameters the fit moves (default all); the others stay at the start, and
    the uncertainty is still that of all of them."""
    names = tuple(free) if free else NAMES
    check_free(names)
    progress = progress or say
    start = None
    prev = os.path.join(out_dir, 'calibration.csv')
    if warm and os.path.isfile(prev):
        start = {k: v for k, v in read_values(prev).items() if k in NAMES}
        # a calibration.csv from before the study's own parameters: they start tied
        start.update({n: start[TIES[n]] for n in TIES if n not in start and TIES[n] in start})
        progress(f'warm start from {prev}')
    else:
        progress('cold start from the documented defaults of the chains')
    progress(f'{len(cases())} steady simulations per evaluation '
             f'({workers or min(2, os.cpu_count() or 1)} worker processes); fit: '
             f'Table 4 at {", ".join(map(str, T4_FIT_RPM))} rpm, tests at idle and '
             f'{", ".join(map(str, FIT_RPM))} rpm; held out: Table 4 at '
             f'{", ".join(map(str, T4_HELD_OUT_RPM))}, tests at '
             f'{", ".join(map(str, HELD_OUT_RPM))} rpm')
    stages = ([('the parameters named by --free', names, ())] if free else
              [(label, tuple(n for n in stage if n in NAMES), reset)
               for label, stage, reset in STAGES])
    design = defaults(load_raws(config_dir))
    values, history, wall = dict(start or {}), [], 0.0
    freed = set()
    for k, (label, stage, reset) in enumerate(stages):
        freed |= set(stage)
        # the staged fit: a study-only parameter follows its shared one until its stage;
        # --free: the named ones move, every other stays at its start
        ties = () if free else tuple(n for n in TIES if n not in freed)
        last = k == len(stages) - 1
        progress(f'stage {k + 1} of {len(stages)}: {label}: {len(stage)} '
                 f'parameter{"s" if len(stage) != 1 else ""} free, '
                 f'{len(NAMES) - len(stage) - len(ties)} held'
                 + (f', {len(ties)} tied to the shared ones' if ties else '')
                 + (', then the Jacobian of all (uncertainty)' if last else ''))
        res = fit(config_dir, max_evals=max_evals, progress=progress, workers=workers,
                  start=dict(values, **{n: design[n] for n in reset}), names=stage,
                  jac_names=NAMES if last else (), ties=ties)
        values = res['values']
        history += res['history']
        wall += res['wall']
    res.update(history=history, wall=wall)
    raws = res['raws']
    progress('evaluating every point (fit and held out) ...')
    pred = evaluate_points(raws, values, workers)
    progress('ablation (held-out points) ...')
    abl = run_ablation(raws, values, workers, progress)
    os.makedirs(out_dir, exist_ok=True)
    note = (f'{len(res["history"])} evaluations, rms {res["rms"]:.3f} tolerances at the fit '
            f'points')
    paths = write_results(raws, values, res['std'], pred, abl, out_dir, note=note)
    res.update(pred=pred, ablation=abl, paths=paths)
    return res


def write_results(raws, values, std, pred, abl, out_dir, note=''):
    """The calibrated chains and calibration.csv, fit_points.csv, ablation.csv: a set, written
    under temporaries and renamed together (:func:`..outputs.atomic_set`), so that a full disk
    half-way leaves the earlier fit's set whole (each file was atomic, the set was not: the
    chains written before the disk filled were new, the rest and calibration.csv old, a mix
    of two fits that read as one).  Returns the chains' paths."""
    from ..outputs import atomic_set
    chains = write_calibrated(raws, values, out_dir, note=note, write=False)
    csvs = [os.path.join(out_dir, n) for n in ('calibration.csv', 'fit_points.csv',
                                               'ablation.csv')]
    with atomic_set(list(chains) + csvs) as tmps:
        for tmp, text in zip(tmps, chains.values()):
            with open(tmp, 'w', encoding='utf-8') as fh:
                fh.write(text)
        cal, points, ablation = tmps[len(chains):]
        write_calibration_csv(cal, values, std)
        write_points_csv(points, pred)
        write_ablation_csv(ablation, abl)
    return list(chains)


def write_calibrated(raws, values, out_dir, note='', write=True):
    """The calibrated chains as full config files: the vehicle-test chains in ``out_dir``, the
    study chains in ``out_dir/study``.  ``write`` False: {path: text}, nothing written."""
    os.makedirs(os.path.join(out_dir, STUDY_SUBDIR), exist_ok=True)
    texts = {}
    for name, raw in apply(raws, values).items():
        raw = dict(raw)
        raw['name'] = f'{name.replace("/", "_")}_calibrated'
        raw.pop('base', None)
        texts[os.path.join(out_dir, f'{name}.yaml')] = (
            f'# Calibrated chain (dmf-cpva calibrate; docs/model.md section 9): {note}\n'
            f'# fitted values: ' + ', '.join(f'{k} = {v:.6g}' for k, v in values.items())
            + '\n' + yaml.safe_dump(raw, sort_keys=False, default_flow_style=None))
    if not write:
        return texts
    for path, text in texts.items():
        with atomic_open(path, 'w', encoding='utf-8') as fh:
            fh.write(text)
    return list(texts)


CSV_HEADER = ['parameter', 'value', 'lower', 'upper', 'unit', 'std']


def write_calibration_csv(path, values, std, names=NAMES):
    with atomic_open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(CSV_HEADER)
        for n in names:
            lo, hi = BOUNDS[n]
            w.writerow([n, f'{values[n]:.6g}', f'{lo:g}', f'{hi:g}', UNITS[n],
                        f'{std.get(n, float("nan")):.3g}'])


def read_calibration_csv(path):
    """parameter -> dict(value, lower, upper, unit, std)."""
    try:
        with open(path, newline='') as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise ConfigError(f'{path}: cannot read: {err.strerror}') from None
    if not rows or rows[0] != CSV_HEADER:
        raise ConfigError(f'{path}: expected the header {",".join(CSV_HEADER)}')
    out = {}
    for r in rows[1:]:
        out[r[0]] = {'value': float(r[1]), 'lower': float(r[2]), 'upper': float(r[3]),
                     'unit': r[4], 'std': float(r[5])}
    return out


def write_points_csv(path, pred):
    with atomic_open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(['point', 'rpm', 'damper', 'role', 'paper', 'model', 'error_tolerances'])
        for key in sorted(pred):
            role = ('held out' if is_held_out(key) else 'fit' if in_fit(key)
                    else 'not fitted')
            w.writerow([key[0], key[1], key[2], role,
                        f'{paper_value(key):.5g}', f'{pred[key]:.5g}',
                        f'{scaled_error(key, pred[key]):+.3f}'])


def read_points_csv(path):
    with open(path, newline='') as fh:
        return list(csv.DictReader(fh))


def write_ablation_csv(path, rows):
    with atomic_open(path, 'w', newline='') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(['ablation', 'point', 'rpm', 'damper', 'paper', 'model', 'error'])
        for label, pred in rows:
            for key in sorted(pred):
                err = (pred[key] - paper_value(key) if key[0].startswith('runup')
                       else 100 * (pred[key] / paper_value(key) - 1))
                w.writerow([label, key[0], key[1], key[2], f'{paper_value(key):.5g}',
                            f'{pred[key]:.5g}', f'{err:+.2f}'])


def read_values(path):
    """Fitted values: from calibration.csv, or the header of a calibrated config."""
    if path.endswith('.csv'):
        return {k: v['value'] for k, v in read_calibration_csv(path).items()}
    with open(path, encoding='utf-8') as fh:
        for line in fh:
            if line.startswith('# fitted values: '):
                pairs = line[len('# fitted values: '):].strip().split(', ')
                return {k: float(v) for k, v in (p.split(' = ') for p in pairs)}
    raise ConfigError(f'{path}: no "# fitted values" header; not written by dmf-cpva calibrate')


def near_bounds(values, margin=0.01):
    """Lines naming every value within ``margin`` (relative) of a bound of its range: a
    parameter the fit points do not hold, drifting along a flat direction of the misfit."""
    out = []
    for name, v in values.items():
        if name not in BOUNDS:
            continue
        lo, hi = BOUNDS[name]
        if v < lo * (1 + margin) or v > hi * (1 - margin):
            side, b = ('lower', lo) if v < lo * (1 + margin) else ('upper', hi)
            out.append(f'{name} = {v:.6g} {UNITS[name]} lies within {100 * margin:g} % of its '
                       f'{side} bound {b:g}: the fit points do not hold it there')
    return out


def describe(values, std=None):
    std = std or {}
    return '\n'.join(f'  {k:12s} {v:12.5g} +- {std.get(k, float("nan")):<10.3g} {UNITS[k]}'
                     for k, v in values.items() if k in UNITS)


def rms(d):
    return math.sqrt(sum(v * v for v in d) / len(d)) if d else float('nan')

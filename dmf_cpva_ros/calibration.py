"""Calibration of the unknown chain parameters against the vehicle test, judged on held-out
speeds.

The paper's chain data and excitation were lost, so a few parameters are fitted to the
published test attenuations J8 -> J10 at the *fit* points only - idle (overall and 2nd order)
and the run-up at 1000, 2000 and 3000 rpm, DMF and DMF + bifilar - by bounded least squares in
log-parameter space (steady-state simulations at those speeds).  The run-up points 1500, 2500
and 3400 rpm are never seen by the fit; the report predicts them through the measurement chain.

Fitted (the same values in every chain): DMF arc-spring stiffness K1, Bouc-Wen hysteretic
stiffness k_h, DMF viscous damping c, CPVA swing damping Ca, stiffness and damping of the
secondary -> gearbox-input coupling, and the combustion level (the Wiebe-cycle 2nd-order
torque scales with the IMEP the load asks for: the driving load T0).
"""
import copy
import math
import os
import sys
import time

import numpy as np
import yaml

from .config import build_config, read_raw
from .errors import ConfigError
from .report import PAPER_IDLE, PAPER_RUNUP
from .study import steady_point

FIT_RPM = (1000, 2000, 3000)
HELD_OUT_RPM = (1500, 2500, 3400)
IDLE_RPM = 750.0
CHAINS = ('idle_dmf', 'idle_bifilar', 'driving_dmf', 'driving_bifilar')


def _dmf_index(raw):
    return next(k for k, c in enumerate(raw['couplings']) if c.get('type') == 'dmf')


def _input_index(raw):
    return next(k for k, c in enumerate(raw['couplings'])
                if c.get('between') == ['secondary', 'input_shaft'])


# name, unit, getter/setter on a raw chain mapping, lower, upper bound
PARAMS = (
    ('dmf_K1', 'N*m/rad', lambda r: ('couplings', _dmf_index(r), 'K1'), 200.0, 5000.0),
    ('dmf_k_h', 'N*m/rad', lambda r: ('couplings', _dmf_index(r), 'k_h'), 5.0, 3000.0),
    ('dmf_c', 'N*m*s/rad', lambda r: ('couplings', _dmf_index(r), 'c'), 0.02, 20.0),
    ('cpva_Ca', 'N*m*s/rad', lambda r: ('absorbers', 0, 'Ca'), 1.0e-4, 2.0),
    ('input_K', 'N*m/rad', lambda r: ('couplings', _input_index(r), 'K'), 1.0e3, 1.0e5),
    ('input_c', 'N*m*s/rad', lambda r: ('couplings', _input_index(r), 'c'), 0.01, 10.0),
    ('load_T0', 'N*m', lambda r: ('loads', 0, 'T0'), 5.0, 150.0),
)
NAMES = tuple(p[0] for p in PARAMS)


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
    return {name: read_raw(os.path.join(config_dir, f'{name}.yaml')) for name in CHAINS}


def apply(raws, values):
    """Copies of the raw chains with the parameter values set (where the chain has them)."""
    out = {}
    for name, raw in raws.items():
        r = copy.deepcopy(raw)
        for pname, _, path_of, _, _ in PARAMS:
            if pname not in values:
                continue
            try:
                path = path_of(r)
                _get(r, path)
            except (KeyError, IndexError, StopIteration, TypeError):
                continue                          # e.g. no absorber or no load in this chain
            _set(r, path, values[pname])
        out[name] = r
    return out


def defaults(raws):
    vals = {}
    for pname, _, path_of, _, _ in PARAMS:
        for raw in raws.values():
            try:
                vals[pname] = _get(raw, path_of(raw))
                break
            except (KeyError, IndexError, StopIteration, TypeError):
                continue
    return vals


def steady_attenuations(raws, speeds=FIT_RPM):
    """Attenuation J8 -> J10 [%] from steady simulations: idle (overall, 2nd order) and the
    driving chains at ``speeds``, for DMF and DMF + bifilar."""
    out = {}
    for damper in ('dmf', 'bifilar'):
        cfg = build_config(raws[f'idle_{damper}'], f'idle_{damper}')
        a8o, a8, a10o, a10 = steady_point(cfg, IDLE_RPM, duration=2.6, settle=1.8)
        out['idle_overall', damper] = 100 * (1 - a10o / a8o)
        out['idle_order2', damper] = 100 * (1 - a10 / a8)
        cfg = build_config(raws[f'driving_{damper}'], f'driving_{damper}')
        for rpm in speeds:
            _, a8, _, a10 = steady_point(cfg, rpm, duration=2.6, settle=1.8)
            out[f'runup_{rpm}', damper] = 100 * (1 - a10 / a8)
    return out


def paper_targets(speeds=FIT_RPM):
    t = {}
    for damper in ('dmf', 'bifilar'):
        t['idle_overall', damper] = PAPER_IDLE[damper]['overall']
        t['idle_order2', damper] = PAPER_IDLE[damper]['order2']
        for rpm in speeds:
            t[f'runup_{rpm}', damper] = PAPER_RUNUP[damper][rpm]
    return t


def fit(config_dir, max_evals=60, progress=None):
    """Bounded least squares on the fit points; returns (values, history, targets, model)."""
    from scipy.optimize import least_squares
    progress = progress or (lambda m: print(m, file=sys.stderr, flush=True))
    raws = load_raws(config_dir)
    x0_vals = defaults(raws)
    targets = paper_targets()
    keys = sorted(targets)
    lo = np.log([p[3] for p in PARAMS])
    hi = np.log([p[4] for p in PARAMS])
    x0 = np.clip(np.log([x0_vals[n] for n in NAMES]), lo + 1e-9, hi - 1e-9)
    history = []
    t0 = time.perf_counter()

    def residual(x):
        vals = dict(zip(NAMES, np.exp(x)))
        try:
            pred = steady_attenuations(apply(raws, vals))
        except Exception as err:  # noqa: BLE001 - a diverging trial point is penalised
            progress(f'  trial rejected: {err}')
            return np.full(len(keys), 100.0)
        r = np.array([pred[k] - targets[k] for k in keys])
        history.append((vals, float(np.sqrt(np.mean(r ** 2)))))
        progress(f'  [{len(history):3d}] rms {history[-1][1]:6.2f} %-points  '
                 f'({time.perf_counter() - t0:.0f} s)')
        return r

    sol = least_squares(residual, x0, bounds=(lo, hi), diff_step=0.05, max_nfev=max_evals,
                        x_scale=1.0)
    values = dict(zip(NAMES, np.exp(sol.x)))
    return values, history, targets, raws


def sensitivity(raws, values, keys=None, step=0.1):
    """d(attenuation) [%-points] for +10 % of each parameter, at the fit and held-out points."""
    speeds = FIT_RPM + HELD_OUT_RPM
    base = steady_attenuations(apply(raws, values), speeds)
    keys = keys or sorted(base)
    table = {}
    for name in NAMES:
        bumped = dict(values, **{name: values[name] * (1 + step)})
        pred = steady_attenuations(apply(raws, bumped), speeds)
        table[name] = {k: pred[k] - base[k] for k in keys}
    return base, table


def write_calibrated(raws, values, out_dir, note=''):
    """The calibrated chains as full config files (with a header naming the fit)."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, raw in apply(raws, values).items():
        raw = dict(raw)
        raw['name'] = f'{name}_calibrated'
        raw.pop('base', None)
        path = os.path.join(out_dir, f'{name}.yaml')
        with open(path, 'w', encoding='utf-8') as fh:
            fh.write(f'# Calibrated chain (dmf-cpva calibrate): {note}\n# fitted values: ' +
                     ', '.join(f'{k} = {v:.5g}' for k, v in values.items()) + '\n')
            yaml.safe_dump(raw, fh, sort_keys=False, default_flow_style=None)
        paths.append(path)
    return paths


def read_values(path):
    """Fitted values recorded in a calibrated config's header."""
    with open(path, encoding='utf-8') as fh:
        for line in fh:
            if line.startswith('# fitted values: '):
                pairs = line[len('# fitted values: '):].strip().split(', ')
                return {k: float(v) for k, v in (p.split(' = ') for p in pairs)}
    raise ConfigError(f'{path}: no "# fitted values" header; not written by dmf-cpva calibrate')


def describe(values):
    units = {p[0]: p[1] for p in PARAMS}
    return '\n'.join(f'  {k:10s} {v:12.5g} {units[k]}' for k, v in values.items())


def rms(d):
    return math.sqrt(sum(v * v for v in d) / len(d)) if d else float('nan')

"""Parameter sweeps: a grid or a Monte Carlo sample over any chain-config key, one steady run
per case (:func:`dmf_cpva_ros.paper.study.steady_point`, as the study), the cases on every core.

A spec (YAML; docs/sweeps.md)::

    config: ../driving_bifilar.yaml     # chain, relative to the spec file
    rpm: 1500                           # steady speed of every case (or a swept parameter)
    mode: grid                          # grid (cartesian product) | monte_carlo
    set:                                # fixed overrides of every case (null: the default)
      absorbers[0].target_order: null
    parameters:
      absorbers[0].R: {range: [0.100, 0.120], points: 5}
      absorbers[0].l: [0.026, 0.028, 0.030]
    responses: [j10_order, attenuation]

Keys are addressed as in the config's own error messages: ``absorbers[0].R``,
``couplings[7].K1``, ``engine.cycle.p_intake``, ``profiles.steady.settle``; ``dmf.K1`` is the
first DMF coupling; ``rpm`` the case's steady speed.  Two derived keys act on an absorber at its
current R: ``absorbers[i].order`` sets l for that linear tuning order (and its target_order),
``absorbers[i].mistuning`` splits it into two pendulum groups of half the mass tuned to
n (1 + d / 2) and n (1 - d / 2).  Every case is validated before the first one runs; a bad spec
gets one line naming the key (:class:`SweepError`).

Engines (:func:`run_cases`): in-process (1 worker), a local process pool (``workers``, default
every core), Dask distributed (``dask=True``: a LocalCluster of ``workers`` processes, or a
running scheduler at ``scheduler``).  Cases are fixed in the parent (Monte Carlo draws from
``seed``) and each is a pure function of its inputs, so the numbers do not depend on the
engine, the worker count or the completion order.
"""
import contextlib
import copy
import csv
import hashlib
import io
import itertools
import logging
import math
import os
import re
import sys
import time

import numpy as np
import yaml

from . import config as cfgmod
from .errors import DmfCpvaError, did_you_mean
from .outputs import atomic_open, savefig
from .outputs import kept as kept_output

MAX_CASES = 100000                 # cases in one sweep (days of work here)
CHECK_NOTICE = 5000                # cases whose checking (2 s here) is announced
PARTIAL_CSV = 'sweep.partial.csv'  # the finished cases of a sweep that was interrupted
PARTIAL_ID = 'sweep.partial.id'    # beside it: the fingerprint of the spec and config it ran
FAILED_CSV = 'sweep.failed.csv'    # a run whose every case failed, beside an earlier sweep.csv
SPEC_KEYS = ('name', 'config', 'rpm', 'duration', 'settle', 'mode', 'samples', 'seed', 'set',
             'parameters', 'responses', 'plots', 'max_steps')
# spec keys that change no number of sweep.csv: a partial file survives their edit (--resume)
PRESENTATION_KEYS = ('name', 'responses', 'plots')
# integration steps of one case at most: 70 s here (1.4 M steps/s); a normal case takes 5e4.
# A tiny inertia makes the step tiny (inertias[9].J = 1e-9: 1.1e9 steps, 13 min a case) and
# the chain's own bound (an hour) let such a case hold its worker in silence
CASE_MAX_STEPS = int(1e8)
RESPONSES = {
    'j8_overall': ('J8 overall amplitude', 'rad/s^2'),
    'j8_order': ('J8 main-order amplitude', 'rad/s^2'),
    'j10_overall': ('J10 overall amplitude', 'rad/s^2'),
    'j10_order': ('J10 main-order amplitude', 'rad/s^2'),
    'attenuation': ('attenuation J8 -> J10 of the main order', '%'),
}
PSEUDO = ('order', 'mistuning')
POOL_AHEAD = 4                     # cases submitted to a local pool per worker at a time
LEGEND_GROUPS = 12                 # plot groups a legend lists; more: a colour scale
_TOKEN = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]|(\.)')


class SweepError(DmfCpvaError):
    """A sweep spec is malformed: unknown key, bad range, a case the config refuses."""


# ---------------------------------------------------------------------------------------------
# keys
# ---------------------------------------------------------------------------------------------
def parse_key(key):
    """'absorbers[0].R' -> ('absorbers', 0, 'R'); raises SweepError on a malformed key."""
    if not isinstance(key, str) or not key:
        raise SweepError(f'parameter key {key!r}: expected a config key like absorbers[0].R')
    tokens, pos, want_name = [], 0, True
    while pos < len(key):
        m = _TOKEN.match(key, pos)
        if not m or (m.group(1) and not want_name) or (m.group(3) and want_name):
            raise SweepError(f'parameter key {key!r}: malformed at {key[pos:]!r}; expected '
                             'names joined by dots with [index] after lists, e.g. '
                             'absorbers[0].R')
        if m.group(1):
            tokens.append(m.group(1))
            want_name = False
        elif m.group(2):
            if want_name:
                raise SweepError(f'parameter key {key!r}: an index must follow a name')
            tokens.append(int(m.group(2)))
        else:
            want_name = True
        pos = m.end()
    if want_name:
        raise SweepError(f'parameter key {key!r}: ends with a dot')
    return tuple(tokens)


def _resolve_alias(tokens, raw, key):
    if tokens[0] != 'dmf':
        return tokens
    for k, c in enumerate(raw.get('couplings') or []):
        if isinstance(c, dict) and c.get('type') == 'dmf':
            return ('couplings', k) + tokens[1:]
    raise SweepError(f'{key}: the chain has no dmf coupling')


def _container(raw, tokens, key):
    """The mapping that holds the last token (created for missing sections)."""
    node = raw
    for depth, tok in enumerate(tokens[:-1]):
        nxt = tokens[depth + 1]
        where = _fmt_key(tokens[:depth + 1])
        if isinstance(tok, int):
            if not isinstance(node, list):
                raise SweepError(f'{key}: {_fmt_key(tokens[:depth])} is not a list')
            if tok >= len(node):
                raise SweepError(f'{key}: {_fmt_key(tokens[:depth])} has {len(node)} '
                                 f'entries; index {tok} does not exist')
            node = node[tok]
        else:
            if not isinstance(node, dict):
                raise SweepError(f'{key}: {_fmt_key(tokens[:depth])} is not a mapping')
            if depth == 0 and tok not in cfgmod.TOP_KEYS:
                raise SweepError(f'{key}: unknown config section {tok!r}; expected one of '
                                 f'{", ".join(cfgmod.TOP_KEYS)}, dmf or rpm'
                                 f'{did_you_mean(tok, cfgmod.TOP_KEYS + ("dmf", "rpm"))}')
            if tok not in node or node[tok] is None:
                if isinstance(nxt, int):
                    raise SweepError(f'{key}: the chain has no {where}')
                node[tok] = {}
            node = node[tok]
    if isinstance(tokens[-1], int):
        raise SweepError(f'{key}: ends with an index; expected a key such as {key}.R')
    if not isinstance(node, dict):
        raise SweepError(f'{key}: {_fmt_key(tokens[:-1])} is not a mapping')
    return node


def _fmt_key(tokens):
    out = ''
    for tok in tokens:
        out += f'[{tok}]' if isinstance(tok, int) else (f'.{tok}' if out else tok)
    return out


def _absorber_order(ab, n, key):
    """l that gives the linear tuning order n at the absorber's R (pendulum inertia included
    for a simple pendulum whose body turns)."""
    try:
        R, m, inertia = float(ab['R']), float(ab['m']), float(ab.get('I', 0.0))
    except (KeyError, TypeError, ValueError):
        raise SweepError(f'{key}: the absorber needs numeric R, m and I') from None
    if not (isinstance(n, (int, float)) and n > 0 and math.isfinite(n)):
        raise SweepError(f'{key}: {n!r} is not a positive tuning order')
    turns = ab.get('type') == 'simple' and ab.get('include_body_inertia', True)
    if not turns or inertia == 0.0:
        return R / n ** 2
    # n^2 (m l^2 + I) = m R l  ->  m n^2 l^2 - m R l + n^2 I = 0, the larger root
    disc = (m * R) ** 2 - 4.0 * m * n ** 4 * inertia
    if disc < 0:
        raise SweepError(f'{key}: a simple pendulum with I = {inertia:g} kg*m^2, m = {m:g} kg '
                         f'on R = {R:g} m cannot reach order {n:g}')
    return (m * R + math.sqrt(disc)) / (2.0 * m * n ** 2)


def _tuning(ab):
    R, l_, m = (float(ab['R']), float(ab['l']), float(ab['m']))
    inertia = float(ab.get('I', 0.0))
    turns = ab.get('type') == 'simple' and ab.get('include_body_inertia', True)
    return math.sqrt(m * R * l_ / (m * l_ ** 2 + (inertia if turns else 0.0)))


def apply_values(raw, values, spec_name='spec'):
    """A deep copy of ``raw`` with ``values`` ({key: value}) applied; plain keys first, then
    the derived absorber keys (order, then mistuning, last absorber first)."""
    raw = copy.deepcopy(raw)
    plain, derived = [], []
    for key, value in values.items():
        if key == 'rpm':
            continue
        tokens = _resolve_alias(parse_key(key), raw, key)
        if (len(tokens) == 3 and tokens[0] == 'absorbers' and isinstance(tokens[1], int)
                and tokens[2] in PSEUDO):
            derived.append((tokens[1], tokens[2], value, key))
        else:
            plain.append((tokens, value, key))
    for tokens, value, key in plain:
        if len(tokens) == 1 and tokens[0] not in cfgmod.TOP_KEYS:
            # a config key of no section: the config named its own keys only (Rpm: not rpm?)
            raise SweepError(f'{key}: unknown key; expected rpm, dmf.KEY or a config key '
                             f'SECTION.KEY{did_you_mean(tokens[0], ("rpm",) + cfgmod.TOP_KEYS)}')
        if (len(tokens) == 3 and tokens[0] == 'absorbers' and
                tokens[2] not in cfgmod.ABSORBER_SCHEMA and did_you_mean(tokens[2], PSEUDO)):
            # near a derived key (mistunning): the config's list of keys has none of them
            raise SweepError(f'{key}: unknown key {tokens[2]!r}; expected one of '
                             f'{", ".join(sorted(cfgmod.ABSORBER_SCHEMA))} or the derived '
                             f'{" and ".join(PSEUDO)}{did_you_mean(tokens[2], PSEUDO)}')
        node = _container(raw, tokens, key)
        if value is None:
            schema = _schema(tokens, raw)
            if tokens[-1] not in node and schema and tokens[-1] not in schema:
                # a typo here would remove nothing, silently: the config never sees it
                raise SweepError(f'{key}: unknown key {tokens[-1]!r}; expected one of '
                                 f'{", ".join(sorted(schema))}'
                                 f'{did_you_mean(tokens[-1], schema)}')
            node.pop(tokens[-1], None)          # null: back to the schema's default
        else:
            node[tokens[-1]] = value
    absorbers = raw.get('absorbers') or []
    for idx, kind, value, key in sorted(derived, key=lambda d: (d[1] == 'mistuning', -d[0])):
        if idx >= len(absorbers) or not isinstance(absorbers[idx], dict):
            raise SweepError(f'{key}: the chain has {len(absorbers)} absorber(s); index {idx} '
                             'does not exist')
        ab = absorbers[idx]
        if kind == 'order':
            ab['l'] = _absorber_order(ab, value, key)
            if ab.get('target_order') is not None:
                ab['target_order'] = float(value)
        else:
            if not (isinstance(value, (int, float)) and 0 <= value < 2 and math.isfinite(value)):
                raise SweepError(f'{key}: {value!r} is not a relative mistuning in [0, 2)')
            n = _tuning(ab)
            halves = []
            for sign in (1.0, -1.0):
                half = dict(ab)
                for x in ('m', 'I', 'Ca'):
                    if x in half:
                        half[x] = float(half[x]) / 2.0
                half['l'] = _absorber_order(half, n * (1.0 + sign * value / 2.0), key)
                if half.get('target_order') is not None:
                    # the groups are detuned on purpose: the check is against their mean
                    half['tuning_tolerance'] = min(1.0, max(
                        float(half.get('tuning_tolerance', 0.05)), value / 2.0 + 0.01))
                halves.append(half)
            absorbers[idx:idx + 1] = halves
    return raw


def unit_of(key, raw):
    """Unit of a key for axis labels, from the config schema."""
    if key == 'rpm':
        return 'rpm'
    try:
        tokens = _resolve_alias(parse_key(key), raw, key)
    except SweepError:
        return ''
    if tokens[-1] in PSEUDO:
        return '-'
    spec = _schema(tokens, raw).get(tokens[-1])
    return spec.unit if spec is not None else ''


def _schema(tokens, raw):
    """The config schema (name -> Field) of the section that holds key ``tokens``, or {}."""
    schemas = {'inertias': cfgmod.INERTIA_SCHEMA, 'absorbers': cfgmod.ABSORBER_SCHEMA,
               'governor': cfgmod.GOVERNOR_SCHEMA, 'loads': cfgmod.LOAD_SCHEMA,
               'torques': cfgmod.TORQUE_SCHEMA, 'solver': cfgmod.SOLVER_SCHEMA,
               'engine': cfgmod.ENGINE_SCHEMA}
    listed = tokens[0] in ('inertias', 'absorbers', 'loads', 'torques', 'couplings')
    if len(tokens) != (3 if listed or tokens[:2] == ('engine', 'cycle') or
                       tokens[0] == 'profiles' else 2):
        return {}
    schema = schemas.get(tokens[0], {})
    if tokens[0] == 'couplings':
        try:
            kind = raw['couplings'][tokens[1]].get('type')
        except (KeyError, IndexError, AttributeError, TypeError):
            kind = None
        schema = cfgmod.DMF_SCHEMA if kind == 'dmf' else cfgmod.SHAFT_SCHEMA
    elif tokens[:2] == ('engine', 'cycle'):
        schema = cfgmod.CYCLE_SCHEMA
    elif tokens[0] == 'profiles':
        schema = {'idle': cfgmod.IDLE_SCHEMA, 'runup': cfgmod.RUNUP_SCHEMA,
                  'steady': cfgmod.STEADY_SCHEMA}.get(tokens[1], {})
    return schema


def axis_label(key, raw):
    unit = unit_of(key, raw)
    return f'{key} [{unit}]' if unit else key


# ---------------------------------------------------------------------------------------------
# spec
# ---------------------------------------------------------------------------------------------
def _number(value, where):
    if isinstance(value, str):
        try:
            value = float(value)        # YAML 1.1 reads 1.5e5 as a string
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value):
        raise SweepError(f'{where}: {value!r} is not a finite number')
    return float(value)


def _pair(value, where, what):
    if not (isinstance(value, list) and len(value) == 2):
        raise SweepError(f'{where}: expected [{what}], got {value!r}')
    return _number(value[0], where), _number(value[1], where)


def draws(seed, key):
    """The random stream of one Monte Carlo parameter: numpy's default_rng seeded from
    (seed, CRC-32 of the key), so that its draws do not depend on the other parameters or
    their order, and more samples extend the same cases."""
    import zlib
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(key.encode())]))


def parameter_values(key, spec, mode, samples, rng):
    """The values of one parameter: a list for a grid, ``samples`` draws for Monte Carlo."""
    where = f'parameters.{key}'
    if isinstance(spec, list):
        spec = {'values': spec}
    if not isinstance(spec, dict) or len(spec) == 0:
        raise SweepError(f'{where}: expected a list of values or one of values, '
                         'range + points, uniform, normal, lognormal')
    forms = ('values', 'range', 'points', 'uniform', 'normal', 'lognormal')
    kinds = [k for k in forms if k in spec and k != 'points']
    extra = set(spec) - set(forms)
    if extra or len(kinds) != 1:
        extra = sorted(map(str, extra))
        hint = did_you_mean(extra[0], forms) if extra else ''
        raise SweepError(f'{where}: expected exactly one of values, range (+ points), uniform, '
                         f'normal, lognormal; got {", ".join(sorted(map(str, spec)))}{hint}')
    kind = kinds[0]
    if 'points' in spec and kind != 'range':
        raise SweepError(f'{where}: points goes with range')
    if kind == 'values':
        vals = spec['values']
        if not isinstance(vals, list) or not vals:
            raise SweepError(f'{where}.values: expected a non-empty list')
        vals = [_number(v, f'{where}.values') for v in vals]
        if mode == 'grid':
            return vals
        return [vals[i] for i in rng.integers(0, len(vals), samples)]
    if kind == 'range':
        if mode != 'grid':
            raise SweepError(f'{where}: range is for grids; Monte Carlo takes uniform [lo, hi], '
                             'normal [mean, sd], lognormal [median, sd of ln] or values')
        lo, hi = _pair(spec['range'], f'{where}.range', 'lo, hi')
        points = spec.get('points')
        if isinstance(points, bool) or not isinstance(points, int) or points < 1:
            raise SweepError(f'{where}.points: {points!r}; expected an integer >= 1')
        if points > MAX_CASES:
            raise SweepError(f'{where}.points: {points}; at most {MAX_CASES} cases in a sweep')
        if hi < lo:
            raise SweepError(f'{where}.range: [{lo:g}, {hi:g}] is empty; expected lo <= hi')
        if points == 1 and hi != lo:
            raise SweepError(f'{where}: one point cannot span [{lo:g}, {hi:g}]')
        return [float(v) for v in np.linspace(lo, hi, points)]
    if mode == 'grid':
        raise SweepError(f'{where}: {kind} is for mode monte_carlo; a grid takes values or '
                         'range + points')
    a, b = _pair(spec[kind], f'{where}.{kind}', {'uniform': 'lo, hi', 'normal': 'mean, sd',
                                                  'lognormal': 'median, sd of ln'}[kind])
    if kind == 'uniform':
        if b < a:
            raise SweepError(f'{where}.uniform: [{a:g}, {b:g}] is empty; expected lo <= hi')
        return [float(v) for v in rng.uniform(a, b, samples)]
    if b < 0:
        raise SweepError(f'{where}.{kind}: standard deviation {b:g} < 0')
    if kind == 'lognormal':         # median a, ln(value) normal with sd b: always > 0
        if a <= 0:
            raise SweepError(f'{where}.lognormal: median {a:g}; expected > 0')
        return [float(v) for v in rng.lognormal(math.log(a), b, samples)]
    return [float(v) for v in rng.normal(a, b, samples)]


class Spec:
    """A loaded, validated sweep spec: the cases with their raw configs."""

    def __init__(self, path, progress=None):
        """``progress(msg)``: told the number of cases before they are checked, when that
        takes a while (CHECK_NOTICE cases and more: about 0.4 ms each)."""
        self.path = os.path.abspath(path)
        try:
            with open(self.path, encoding='utf-8') as fh:
                data = yaml.load(fh, Loader=cfgmod.SAFE_LOADER)   # duplicate keys refused
        except FileNotFoundError:
            raise SweepError(f'{path}: sweep spec not found') from None
        except yaml.YAMLError as err:
            raise SweepError(f'{path}: not valid YAML{cfgmod.yaml_problem(err)}') from None
        except UnicodeDecodeError:
            raise SweepError(f'{path}: not a YAML text file (binary, not UTF-8)') from None
        except OSError as err:
            raise SweepError(f'{path}: cannot read the sweep spec ({err.strerror})') from None
        if not isinstance(data, dict):
            raise SweepError(f'{path}: expected a mapping with config and parameters')
        for key in data:
            if key not in SPEC_KEYS:
                raise SweepError(f'{path}: unknown key {key!r}; expected one of '
                                 f'{", ".join(SPEC_KEYS)}{did_you_mean(key, SPEC_KEYS)}')
        if isinstance(data.get('name'), (list, dict, bool)):
            raise SweepError(f'name: {data["name"]!r}; expected a plain name (the default '
                             'output is out/sweeps/NAME)')
        self.name = str(data.get('name') or os.path.splitext(os.path.basename(path))[0])
        if '/' in self.name or '\\' in self.name or self.name.strip() in ('', '.', '..'):
            raise SweepError(f'name: {self.name!r}; expected a plain name (the default output '
                             'is out/sweeps/NAME), not a path: give --out for that')
        if not isinstance(data.get('config'), str):
            raise SweepError(f'{path}: config: expected the path of a chain config')
        self.config_path = os.path.join(os.path.dirname(self.path), data['config'])
        self.raw = cfgmod.read_raw(self.config_path)
        # what the cases run, fixed now (the files may be edited while it runs): the spec as
        # read but for what only names or draws the results (name, responses, plots; and
        # comments), and its config merged with its whole base: chain
        runs = {k: v for k, v in data.items() if k not in PRESENTATION_KEYS}
        self.fingerprint = hashlib.sha256(hashlib.sha256(repr(runs).encode()).digest() +
                                          hashlib.sha256(repr(self.raw).encode()).digest()
                                          ).hexdigest()
        base = cfgmod.build_config(self.raw, self.config_path)
        self._base_steady = dict(base.profiles['steady'])
        self.rpm = (_number(data['rpm'], 'rpm') if data.get('rpm') is not None
                    else base.profiles['steady']['rpm'])
        if not self._speed_ok(self.rpm):
            raise SweepError(f'rpm: {self.rpm:g} rpm; expected '
                             f'{cfgmod.ENGINE_RPM.describe_range()}')
        self.duration = self.settle = None
        if data.get('duration') is not None:
            self.duration = _number(data['duration'], 'duration')
            if self.duration <= 0:
                raise SweepError(f'duration: {self.duration:g} s; expected > 0 s')
        if data.get('settle') is not None:
            self.settle = _number(data['settle'], 'settle')
            if self.settle < 0:
                raise SweepError(f'settle: {self.settle:g} s; expected >= 0 s')
        dur = self.duration or base.profiles['steady']['duration']
        st = base.profiles['steady']['settle'] if self.settle is None else self.settle
        # with the steady profile under set / parameters the case's own is checked (_case):
        # set: {profiles.steady.settle: 0.2} beside duration: 1.0 had been refused here with
        # the base config's settle of 2 s
        cases_profile = any(str(k).startswith('profiles') for section in ('set', 'parameters')
                            if isinstance(data.get(section), dict) for k in data[section])
        if st >= dur and not cases_profile:
            raise SweepError(f'settle {st:g} s leaves nothing of the {dur:g} s run to analyse')
        self.max_steps = data.get('max_steps', CASE_MAX_STEPS)
        if isinstance(self.max_steps, str):
            self.max_steps = _number(self.max_steps, 'max_steps')     # 1e9: a YAML string
        if (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, (int, float))
                or not 1 <= self.max_steps <= 1e12 or self.max_steps != int(self.max_steps)):
            raise SweepError(f'max_steps: {self.max_steps!r}; expected a whole number of '
                             'integration steps per case, 1 to 1e12')
        self.max_steps = int(self.max_steps)
        self.mode = data.get('mode', 'grid')
        if self.mode not in ('grid', 'monte_carlo'):
            raise SweepError(f'mode: {self.mode!r}; expected grid or monte_carlo'
                             f'{did_you_mean(self.mode, ("grid", "monte_carlo"))}')
        samples = data.get('samples')
        if self.mode == 'monte_carlo':
            if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
                raise SweepError(f'samples: {samples!r}; monte_carlo needs an integer >= 1')
            if samples > MAX_CASES:
                raise SweepError(f'samples: {samples}; at most {MAX_CASES} cases in a sweep')
        elif samples is not None:
            raise SweepError('samples: only for mode monte_carlo')
        seed = data.get('seed', 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SweepError(f'seed: {seed!r}; expected an integer >= 0')
        self.seed = seed
        fixed = data.get('set') or {}
        if not isinstance(fixed, dict):
            raise SweepError('set: expected a mapping of config keys to values')
        self.fixed = dict(fixed)
        if 'rpm' in self.fixed:         # the speed is no config key: set's would be ignored
            if data.get('rpm') is not None:
                raise SweepError('set.rpm: the speed is given twice (rpm: at the top); give it '
                                 'once')
            self.rpm = _number(self.fixed.pop('rpm'), 'set.rpm')
            if not self._speed_ok(self.rpm):
                raise SweepError(f'set.rpm: {self.rpm:g} rpm; expected '
                                 f'{cfgmod.ENGINE_RPM.describe_range()}')
        params = data.get('parameters')
        if not isinstance(params, dict) or not params:
            raise SweepError('parameters: expected a mapping of config keys to values or '
                             'ranges')
        self.keys = [str(k) for k in params]
        if 'rpm' in self.keys and 'rpm' in fixed:
            raise SweepError('parameters.rpm: rpm is both under set and parameters; give it '
                             'once')
        self._distinct_keys()
        self._steady_profile_keys(rpm_given=data.get('rpm') is not None or 'rpm' in fixed)
        cols = [parameter_values(k, params[k], self.mode, samples, draws(self.seed, k))
                for k in self.keys]
        if 'seed' in data and self.mode != 'monte_carlo':
            # a grid draws nothing: a seed given there would be taken and change nothing
            raise SweepError('seed: only for mode monte_carlo (a grid draws nothing)')
        n_cases = math.prod(len(c) for c in cols) if self.mode == 'grid' else samples
        if n_cases > MAX_CASES:                   # counted before the cases are built
            raise SweepError(f'parameters: {n_cases} cases; at most {MAX_CASES}')
        rows = itertools.product(*cols) if self.mode == 'grid' else zip(*cols)
        self.values = [dict(zip(self.keys, row)) for row in rows]
        responses = data.get('responses', ['j10_order', 'attenuation'])
        if isinstance(responses, str):
            responses = [responses]
        if not isinstance(responses, list) or not responses:
            raise SweepError(f'responses: {responses!r}; expected a non-empty list of '
                             f'{", ".join(RESPONSES)}')
        for r in responses:
            if not isinstance(r, str) or r not in RESPONSES:    # [[a]]: unhashable
                raise SweepError(f'responses: unknown response {r!r}; expected one of '
                                 f'{", ".join(RESPONSES)}{did_you_mean(r, RESPONSES)}')
        self.responses = list(responses)
        # the first case's config before the plots: a misspelt parameter (absorbers[0].Rr) is
        # named as an unknown key, not as the plots' x that is "not a swept parameter"
        if progress is not None and n_cases >= CHECK_NOTICE:
            progress(f'sweep {self.name}: {n_cases} cases; checking the config of each before '
                     'the first one runs ...')
        self.cases = [self._case(0, self.values[0])] if self.values else []
        self.plots = self._plots(data.get('plots'))
        self.cases += [self._case(i, v) for i, v in enumerate(self.values[1:], 1)]

    def _distinct_keys(self):
        """Two names of one config key (dmf.K1 and couplings[7].K1), or a key both fixed and
        swept: one of them would win in silence, the CSV showing the other as if it acted."""
        seen = {}
        for where, keys in (('set', self.fixed), ('parameters', self.keys)):
            for key in keys:
                tokens = _resolve_alias(parse_key(str(key)), self.raw, key)
                name = _fmt_key(tokens)
                if name in seen:
                    other, other_where = seen[name]
                    if other == key:
                        what = f'{key} is both under {other_where} and {where}'
                    else:
                        under = f' (under {other_where})' if other_where != where else ''
                        what = f'{other}{under} and {key} are the same config key ({name})'
                    raise SweepError(f'{where}.{key}: {what}; give it once')
                seen[name] = (str(key), where)
        # absorbers[i].order sets the absorber's l from its R (after the plain keys): an l
        # given beside it was overwritten in silence, its CSV column showing values of no effect
        for name, (key, where) in seen.items():
            m = re.fullmatch(r'absorbers\[(\d+)\]\.order', name)
            l_name = f'absorbers[{m.group(1)}].l' if m else None
            if l_name in seen and not (seen[l_name][1] == 'set' and
                                       self.fixed.get(seen[l_name][0]) is None):
                l_key, l_where = seen[l_name]
                raise SweepError(f'{l_where}.{l_key}: {key} (under {where}) sets the l of '
                                 f'absorbers[{m.group(1)}] from its R; give the order or l, '
                                 'not both')

    def _steady_profile_keys(self, rpm_given):
        """profiles.steady.rpm / duration / settle under set or parameters act through the
        case's config (its steady speed had been the base config's in silence, the CSV showing
        a column of no effect); beside the spec's own rpm / duration / settle they are refused
        (the spec's would win)."""
        # no rpm in the spec: each case runs at its own config's steady speed (whichever way
        # set / parameters changed it: profiles.steady.rpm, or a whole profiles.steady)
        self.profile_rpm = not (rpm_given or 'rpm' in self.keys)
        top = {'rpm': rpm_given or 'rpm' in self.keys, 'duration': self.duration is not None,
               'settle': self.settle is not None}
        for where, keys in (('set', self.fixed), ('parameters', self.keys)):
            for key in keys:
                tokens = parse_key(str(key))
                if tokens[:2] != ('profiles', 'steady') or len(tokens) != 3 or \
                        tokens[2] not in top:
                    continue
                what = tokens[2]
                if top[what]:
                    raise SweepError(f'{where}.{key}: the {what} of the cases is given twice '
                                     f'({what} of the spec, and {key}); give it once')

    def _plots(self, plots):
        if plots is None:
            if self.mode == 'monte_carlo':      # every parameter moves in every case
                return [{'x': k, 'y': list(self.responses), 'group': None}
                        for k in self.keys]
            group = self.keys[1] if len(self.keys) >= 2 else None
            return [{'x': self.keys[0], 'y': list(self.responses), 'group': group}]
        if not isinstance(plots, list):
            raise SweepError('plots: expected a list of {x: KEY, y: [RESPONSE, ...]}')
        out = []
        for k, p in enumerate(plots):
            where = f'plots[{k}]'
            extra = sorted(map(str, set(p) - {'x', 'y', 'group'})) if isinstance(p, dict) \
                else []
            if not isinstance(p, dict) or 'x' not in p or extra:
                # (the closing brace had been printed twice)
                hint = (f'; unknown key {extra[0]!r}{did_you_mean(extra[0], ("x", "y", "group"))}'
                        if extra else '')
                raise SweepError(f'{where}: expected {{x: KEY, y: [RESPONSE, ...], '
                                 f'group: KEY}}{hint}')
            if p['x'] not in self.keys:
                raise SweepError(f'{where}.x: {p["x"]!r} is not a swept parameter'
                                 f'{did_you_mean(p["x"], self.keys)}')
            y = p.get('y', self.responses)
            y = [y] if isinstance(y, str) else y
            if not isinstance(y, list) or not y:
                raise SweepError(f'{where}.y: {y!r}; expected a response or a non-empty list '
                                 f'of them (of {", ".join(self.responses)})')
            for r in y:
                if not isinstance(r, str) or r not in self.responses:
                    raise SweepError(f'{where}.y: {r!r} is not among the responses'
                                     f'{did_you_mean(r, self.responses)}')
            g = p.get('group')
            if g is not None and g not in self.keys:
                raise SweepError(f'{where}.group: {g!r} is not a swept parameter'
                                 f'{did_you_mean(g, self.keys)}')
            out.append({'x': p['x'], 'y': list(y), 'group': g})
        return out

    @staticmethod
    def _speed_ok(rpm):
        return cfgmod.ENGINE_RPM.lo <= rpm <= cfgmod.ENGINE_RPM.hi

    def _case(self, index, values):
        merged = dict(self.fixed)
        merged.update(values)
        raw = apply_values(self.raw, merged)
        rpm = float(values.get('rpm', self.rpm))
        desc = ', '.join(f'{k} = {v:.6g}' for k, v in values.items())
        if not self._speed_ok(rpm):
            raise SweepError(f'case {index} ({desc}): rpm {rpm:g}; expected '
                             f'{cfgmod.ENGINE_RPM.describe_range()}')
        try:
            cfg = cfgmod.build_config(raw, self.config_path)
        except DmfCpvaError as err:
            raise SweepError(f'case {index} ({desc}): {err}') from None
        if self.profile_rpm:                # the case's own steady speed
            rpm = float(cfg.profiles['steady']['rpm'])
            if not self._speed_ok(rpm):
                raise SweepError(f'case {index} ({desc}): rpm {rpm:g}; expected '
                                 f'{cfgmod.ENGINE_RPM.describe_range()}')
        steady = cfg.profiles['steady']     # the case's, if set or swept there
        for what, spec_gives in (('rpm', not self.profile_rpm),
                                 ('duration', self.duration is not None),
                                 ('settle', self.settle is not None)):
            # changed in the case's config some other way than its own key (a whole
            # profiles.steady mapping) while the spec gives it too: the spec's would win
            if spec_gives and steady[what] != self._base_steady[what]:
                raise SweepError(f'case {index} ({desc}): profiles.steady.{what} of its config '
                                 f'is {steady[what]:g} and the spec gives {what} too; give it '
                                 'once')
        dur = self.duration or steady['duration']
        st = steady['settle'] if self.settle is None else self.settle
        if st >= dur:                       # no sample to analyse: an IndexError in its row
            raise SweepError(f'case {index} ({desc}): settle {st:g} s leaves nothing of the '
                             f'{dur:g} s run to analyse')
        # the case keeps its values, not its config (10 KB each): case_raw builds it again
        return {'index': index, 'base': self.raw, 'set': merged, 'path': self.config_path,
                'rpm': rpm,
                'duration': self.duration, 'settle': self.settle, 'desc': desc,
                'max_steps': self.max_steps}


# ---------------------------------------------------------------------------------------------
# one case, the engines
# ---------------------------------------------------------------------------------------------
def case_raw(case):
    """The raw config of a case: the spec's config with the case's values applied (checked
    when the spec was loaded)."""
    return apply_values(case['base'], case['set'])


def run_case(case):
    """One steady run; a dict of every response (NaN and the error text if the solve
    failed).  A pure function of ``case``: the same numbers in any process."""
    from .paper.study import steady_point
    out = {'index': case['index']}
    try:
        cfg = cfgmod.build_config(case_raw(case), case['path'])
        j8o, j8s, j10o, j10s = steady_point(cfg, case['rpm'], duration=case['duration'],
                                            settle=case['settle'],
                                            max_steps=case.get('max_steps', CASE_MAX_STEPS))
        out.update(j8_overall=float(j8o), j8_order=float(j8s), j10_overall=float(j10o),
                   j10_order=float(j10s), attenuation=float(100.0 * (1.0 - j10s / j8s)),
                   error='')
    except DmfCpvaError as err:
        out.update({r: math.nan for r in RESPONSES}, error=_one_line(str(err)))
    except Exception as err:  # noqa: BLE001 - one case's failure, not the sweep's: in its row
        out.update({r: math.nan for r in RESPONSES},
                   error=_one_line(f'unexpected {type(err).__name__}: {err}'))
    return out


def _one_line(text):
    return ' '.join(str(text).split())


def default_workers():
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:              # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def eta_text(seconds):
    """A remaining time as a user reads it: '40 s', '3 min', '1.5 h'."""
    if seconds < 90:
        return f'{seconds:.0f} s'
    if seconds < 5400:
        return f'{seconds / 60:.0f} min'
    return f'{seconds / 3600:.1f} h'


def compile_notice(config, progress):
    """Say so before the first case when the integrator is still to be compiled (a first run
    on this machine: half a minute or more without a finished case)."""
    from .model.chain import KERNELS
    if progress and not KERNELS[config.solver['method']].is_built():
        progress('compiling the integrator (first run on this machine only, about half a '
                 'minute) ...')


def warm_kernel(config):
    """Load the compiled integrator in this process (a 5 ms run), so that forked workers
    inherit it instead of each loading it."""
    from .model.chain import simulate
    simulate(config, 'steady', rpm=config.profiles['steady']['rpm'], duration=0.005)


def run_cases(fn, cases, workers=None, dask=False, scheduler=None, progress=None,
              describe=None, warm=None, on_abort=None):
    """``[fn(c) for c in cases]`` on the chosen engine, in case order.  ``progress(msg)`` gets a
    line per finished case; ``describe(case, result)`` its text; ``warm()`` runs in this
    process before the local cases (before a local pool forks its workers).  A run that stops
    early (an interrupt, a worker process that died) calls ``on_abort(results)`` (None for
    the cases not finished) first; a SweepError then gets what it returned (the file the
    finished cases are in, or None; or (file, number of cases in it)) appended."""
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise SweepError(f'--workers {workers}: expected >= 1')
    total = len(cases)
    results = [None] * total
    local = not (dask or scheduler)
    if warm is not None and local and (workers == 1 or total <= 1 or
                                       _mp_context().get_start_method() == 'fork'):
        try:            # a first run's compilation (half a minute) is not in the estimates
            warm()
        except DmfCpvaError:
            pass        # the case that fails so reports it in its row
    t0 = time.perf_counter()
    state = {'done': 0}

    def finished(k, res):
        results[k] = res
        state['done'] += 1
        if progress:
            done, spent = state['done'], time.perf_counter() - t0
            text = describe(cases[k], res) if describe else f'case {k}'
            left = f', about {eta_text(spent / done * (total - done))} left' \
                if done < total else ''
            progress(f'[{done:{len(str(total))}d}/{total}] {text} '
                     f'({spent:.1f} s since the start{left})')

    try:
        if dask or scheduler:
            _run_dask(fn, cases, workers, scheduler, finished)
        elif workers == 1 or total <= 1:
            for k, case in enumerate(cases):
                finished(k, fn(case))
        else:
            _run_pool(fn, cases, workers, finished)
    except BaseException as err:
        kept, n_kept = on_abort(results) if on_abort is not None else None, state['done']
        if isinstance(kept, tuple):     # (file, cases in it): a resumed run's has earlier ones
            kept, n_kept = kept
        if kept and isinstance(err, SweepError):
            raise SweepError(f'{err}; the {n_kept} finished case(s) are in '
                             f'{kept}') from None
        raise
    return results


def _mp_context():
    import multiprocessing as mp
    # fork shares the parent's imports and loaded kernels (no per-worker start-up)
    if 'fork' in mp.get_all_start_methods() and sys.platform.startswith('linux'):
        return mp.get_context('fork')
    return mp.get_context()             # pragma: no cover - not Linux


def _run_pool(fn, cases, workers, finished):
    """The cases on a local process pool; an interrupt (or a failure) ends the workers at once
    (they ignore Ctrl-C themselves: outputs.worker_signals), not after their running cases."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from .outputs import stop_pool, worker_signals
    pool = ProcessPoolExecutor(max_workers=min(workers, len(cases)), mp_context=_mp_context(),
                               initializer=worker_signals)
    from concurrent.futures.process import BrokenProcessPool
    # a few cases ahead of the workers, not all at once: a submitted case is a Future and a
    # work item (2.3 KB), so a 100000-case grid held 350 MB in this process (the cases
    # themselves 120 MB)
    ahead = iter(enumerate(cases))
    window = POOL_AHEAD * min(workers, len(cases))
    futures = {}
    # the workers as the pool starts them (remembered at every submission: the pool drops
    # its list on shutdown)
    workers_seen = {}

    def submit(k, case):
        futures[pool.submit(fn, case)] = k
        workers_seen.update(getattr(pool, '_processes', None) or {})
    try:
        for k, case in itertools.islice(ahead, window):
            submit(k, case)
        while futures:
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=futures.get):
                finished(futures.pop(fut), fut.result())
            for k, case in itertools.islice(ahead, window - len(futures)):
                submit(k, case)
    except BrokenProcessPool:
        # a worker ended abruptly (the kernel's out-of-memory killer, a crash, a kill -9): the
        # pool is unusable, every pending case fails with it
        import signal
        workers_seen.update(getattr(pool, '_processes', None) or {})
        procs = list(workers_seen.values())
        stop_pool(pool, procs)          # the others: ended by SIGTERM (the pool, or we)
        # the pool's manager thread reaps them too: a status read while it does comes back
        # None (ECHILD) and is there a moment later (the message had named no pid)
        end = time.monotonic() + 2.0
        while any(p.exitcode is None for p in procs) and time.monotonic() < end:
            time.sleep(0.01)
        how = ', '.join(f'pid {p.pid} by {_signal_name(-p.exitcode)}' if p.exitcode < 0 else
                        f'pid {p.pid} with status {p.exitcode}' for p in procs
                        if p.exitcode not in (None, 0, -signal.SIGTERM))
        raise SweepError(f'a worker process ended abruptly ({how or "it was ended"}: out of '
                         'memory? see the kernel log, dmesg)') from None
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown()


def _signal_name(signum):
    import signal
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f'signal {signum}'


WORKER_ENV = 'DMF_CPVA_SWEEP_WORKER'   # set: a LocalCluster's worker (dmf_cpva_ros/__init__.py)
SCHEDULER_TIMEOUT = 30.0        # s for a scheduler to answer (connect + handshake)
SCHEDULER_SCHEMES = ('tcp', 'tls', 'ws', 'wss')


def scheduler_address(text):
    """(scheme, host, port) of a Dask scheduler address ``[SCHEME://]HOST:PORT``; a
    SweepError naming what is wrong with a malformed one (before any connection)."""
    from urllib.parse import urlsplit
    where = f'--scheduler {text}'
    want = 'expected a Dask scheduler address tcp://HOST:PORT'
    if not isinstance(text, str) or not text.strip() or any(c.isspace() for c in text):
        raise SweepError(f'{where}: {want}')
    parts = urlsplit(text if '://' in text else 'tcp://' + text)
    if parts.scheme not in SCHEDULER_SCHEMES:
        raise SweepError(f'{where}: scheme {parts.scheme!r}; {want} (or '
                         f'{", ".join(s + "://" for s in SCHEDULER_SCHEMES[1:])})')
    if parts.path or parts.query or parts.fragment or parts.username:
        raise SweepError(f'{where}: {want}, nothing after the port')
    try:
        port = parts.port
    except ValueError:
        port = -1
    if not parts.hostname or port is None or not 1 <= port <= 65535:
        raise SweepError(f'{where}: {want} (a host and a port 1-65535)')
    return parts.scheme, parts.hostname, port


def _connect(Client, scheduler):
    """A distributed Client of ``scheduler``, or a SweepError naming what answered there: a
    refused or unreachable port at once (a TCP probe first), a server that is not a Dask
    scheduler (garbage, or silence) within SCHEDULER_TIMEOUT."""
    import socket
    import threading
    where = f'--scheduler {scheduler}'
    _, host, port = scheduler_address(scheduler)
    try:
        with socket.create_connection((host, port), timeout=10):
            pass
    except OSError as err:
        raise SweepError(f'{where}: cannot connect: {err.strerror or err}') from None
    box = {}

    def connect():
        try:
            box['client'] = Client(scheduler, timeout=f'{SCHEDULER_TIMEOUT:g}s')
        except BaseException as err:  # noqa: BLE001 - reported below, in the caller's thread
            box['error'] = err
    worker = threading.Thread(target=connect, daemon=True)
    worker.start()
    worker.join(SCHEDULER_TIMEOUT + 5.0)
    if 'client' in box:
        return box['client']
    err = box.get('error')
    if err is None:
        raise SweepError(f'{where}: no answer as a Dask scheduler within '
                         f'{SCHEDULER_TIMEOUT + 5:g} s (is it a Dask scheduler?)')
    if isinstance(err, (KeyboardInterrupt, SystemExit)):
        raise err
    if isinstance(err, (OSError, TimeoutError)):
        raise SweepError(f'{where}: cannot connect: {err}') from None
    raise SweepError(f'{where}: what answered is not a Dask scheduler '
                     f'({type(err).__name__}: {str(err)[:120]})') from None


def _run_dask(fn, cases, workers, scheduler, finished):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError('the Dask engine needs the distributed package (pip install '
                         'distributed)') from None
    cluster = worker_env = None
    try:
        if scheduler:
            client = _connect(Client, scheduler)
        else:
            # the workers' logs silenced: a task's error reaches the client (one line, below);
            # what they log besides is their heartbeats failing when the sweep is interrupted
            # DMF_CPVA_SWEEP_WORKER: the workers leave a Ctrl-C to the sweep (__init__.py); in
            # this process's environment while the cluster lives, as its nanny spawns them
            # (the package is imported in a spawned worker before a nanny's env= applies)
            worker_env = os.environ.get(WORKER_ENV)
            os.environ[WORKER_ENV] = '1'
            cluster = LocalCluster(n_workers=min(workers, max(1, len(cases))),
                                   threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
            client = Client(cluster)
        with client:
            futures = client.map(fn, cases, pure=False)
            index = {f.key: k for k, f in enumerate(futures)}
            for fut in as_completed(futures):
                k = index[fut.key]
                try:
                    res = fut.result()
                except Exception as err:  # noqa: BLE001 - a worker died, or cannot import us
                    raise SweepError(f'case {k}: its Dask task failed: {type(err).__name__}: '
                                     f'{_one_line(err)[:300]}') from None
                finished(k, res)
    except BaseException:
        # the client (and a LocalCluster's scheduler, in this process) log the connections
        # and tasks an interrupt cut: the interrupt's one line says it all
        logging.getLogger('distributed').setLevel(logging.CRITICAL)
        raise
    finally:
        if cluster is not None:
            cluster.close()
        if not scheduler:
            if worker_env is None:
                os.environ.pop(WORKER_ENV, None)
            else:
                os.environ[WORKER_ENV] = worker_env


# ---------------------------------------------------------------------------------------------
# the sweep
# ---------------------------------------------------------------------------------------------
def describe_case(case, res):
    text = case['desc']
    if res.get('error'):
        return f'{text}: failed: {res["error"]}'
    return f'{text}: J10 order {res["j10_order"]:.3f} rad/s^2, attenuation ' \
           f'{res["attenuation"]:.1f} %'


def _to_stderr(msg):
    from .outputs import say
    say(msg)


# the package's sources a case's numbers come from: a partial file computed by other code
# (the package updated, or edited, between the interrupt and --resume) is not resumed
CODE_PARTS = ('model', 'measure', 'tracking', 'paper', 'config.py', 'units.py', 'sweep.py',
              'live.py')


def code_identity():
    """sha256 over the package's numerics sources (CODE_PARTS: each .py file's path and
    bytes, in a fixed order)."""
    root = os.path.dirname(os.path.abspath(__file__))
    files = []
    for part in CODE_PARTS:
        path = os.path.join(root, part)
        if os.path.isdir(path):
            files += [os.path.join(d, f) for d, _, names in os.walk(path) for f in names
                      if f.endswith('.py')]
        elif os.path.isfile(path):
            files.append(path)
    h = hashlib.sha256()
    for path in sorted(files):
        h.update(os.path.relpath(path, root).replace(os.sep, '/').encode() + b'\0')
        with open(path, 'rb') as fh:
            h.update(hashlib.sha256(fh.read()).digest())
    return h.hexdigest()


def read_partial(out_dir, spec):
    """{case index: result} of an interrupted run's ``sweep.partial.csv`` in ``out_dir`` for
    ``--resume``; a SweepError when there is none, or when it is not this spec's (another
    fingerprint, other columns, a case whose values differ, a damaged row)."""
    path = os.path.join(out_dir, PARTIAL_CSV)
    where = f'--resume: {path}'
    if not os.path.isfile(path):
        whole = os.path.join(out_dir, 'sweep.csv')
        why = (f"{whole} is a complete run's: nothing to resume" if os.path.isfile(whole)
               else 'an interrupted run leaves it there')
        raise SweepError(f'--resume: no {PARTIAL_CSV} in {out_dir} ({why}); run without '
                         '--resume, or give the --out of the interrupted run')
    id_path = os.path.join(out_dir, PARTIAL_ID)
    try:
        with open(id_path, encoding='utf-8') as fh:
            lines = fh.read().split()
    except OSError:
        lines = None                    # the values below are still checked case by case
    except UnicodeDecodeError:          # was a traceback
        raise SweepError(f'--resume: {id_path}: damaged (not text); remove it and the values '
                         f'of each case in {PARTIAL_CSV} are checked instead') from None
    ident = lines[0] if lines else (None if lines is None else '')
    if ident is not None and ident != spec.fingerprint:
        raise SweepError(f'{where}: it was run from another version of {spec.path} or of '
                         f'its config {spec.config_path} (they changed since); remove it to '
                         'run every case again')
    header = csv_header(spec)
    try:
        with open(path, 'rb') as fh:
            data = fh.read()
        rows = list(csv.reader(io.StringIO(data.decode('utf-8'), newline='')))
    except (OSError, UnicodeDecodeError) as err:
        raise SweepError(f'{where}: cannot read it ({err})') from None
    if lines and len(lines) >= 5 and lines[3] == 'code' and lines[4] != code_identity():
        raise SweepError(f'{where}: its cases were computed by another version of the '
                         f'package (dmf_cpva_ros {", ".join(CODE_PARTS)} changed since the '
                         f'interrupted run); remove it to run every case again')
    if lines and len(lines) >= 3 and lines[1] == 'csv' and \
            lines[2] != hashlib.sha256(data).hexdigest():
        # a number edited or damaged would go into sweep.csv as if computed
        raise SweepError(f'{where}: it changed since the interrupted run wrote it (its sha256 '
                         f'is not the one in {PARTIAL_ID}): edited or damaged; remove it to '
                         'run every case again')
    if not rows or rows[0] != header:
        got = ','.join(rows[0]) if rows else 'nothing'
        raise SweepError(f"{where}: its columns ({got[:200]}) are not this spec's "
                         f'({",".join(header)[:200]}); another sweep\'s: remove it or give '
                         'another --out')
    done = {}
    n_keys = len(spec.keys) + (0 if 'rpm' in spec.keys else 1)
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise SweepError(f'{where}: line {line}: {len(row)} columns, expected '
                             f'{len(header)} (damaged: remove it to run every case again)')
        try:
            k = int(row[0])
            numbers = [float(x) for x in row[1 + n_keys:-1]]
        except ValueError:
            raise SweepError(f'{where}: line {line}: not a case and its numbers (damaged: '
                             'remove it to run every case again)') from None
        if not 0 <= k < len(spec.cases) or k in done:
            raise SweepError(f'{where}: line {line}: case {row[0]} is not a case of this spec '
                             f'(0 to {len(spec.cases) - 1}, each once)')
        want = _key_cells(spec, k)
        if row[1:1 + n_keys] != want:
            j = next(j for j, (a, b) in enumerate(zip(row[1:], want)) if a != b)
            raise SweepError(f'{where}: case {k}: {header[1 + j]} is {row[1 + j]} there and '
                             f'{want[j]} in the spec (it changed since): remove it to run '
                             'every case again')
        res = {'index': k, 'error': row[-1]}
        res.update(zip(RESPONSES, numbers))
        done[k] = res
    return done


def run_sweep(spec_path, out_dir, workers=None, dask=False, scheduler=None, plots=True,
              progress=None, resume=False):
    """Load and validate the spec, run every case (with ``resume``, those an interrupted
    run's ``sweep.partial.csv`` in ``out_dir`` does not hold), write ``sweep.csv`` and the
    plots into ``out_dir``; return (spec, results, paths)."""
    spec = spec_path if isinstance(spec_path, Spec) else Spec(spec_path)
    progress = progress or _to_stderr
    done = read_partial(out_dir, spec) if resume else {}
    todo = [c for c in spec.cases if c['index'] not in done]
    # one worker a case at most: `--dask --workers 100` of 12 cases had started 100 worker
    # processes (a load average of 66 on 2 cores, minutes before the first case), and the
    # local pool's header named 100000 processes where it started one a case
    asked = workers or default_workers()
    workers = min(asked, max(1, len(todo)))
    capped = f' (one a case; --workers {asked})' if workers < asked else ''
    engine = (f'Dask scheduler {scheduler}' if scheduler else
              f'Dask LocalCluster of {workers} workers{capped}' if dask else
              f'{workers} local worker process(es){capped}')
    progress(f'sweep {spec.name}: {len(spec.cases)} cases ({spec.mode}) of '
             f'{", ".join(spec.keys)} on {os.path.basename(spec.config_path)}; {engine}')
    partial = os.path.join(out_dir, PARTIAL_CSV)
    partial_id = os.path.join(out_dir, PARTIAL_ID)
    if resume:
        progress(f'--resume: {len(done)} of {len(spec.cases)} cases from '
                 f'{partial}; {len(todo)} to run')
    elif os.path.isfile(partial):
        # an interrupt of this run would write its own cases over the file's
        progress(f'note: {partial} holds the finished cases of an interrupted run; this run '
                 'runs every case and replaces it (--resume runs only the others)')

    def merged(results):
        out = [done.get(c['index']) for c in spec.cases]
        for case, res in zip(todo, results):
            if res is not None:
                out[case['index']] = res
        return out

    def save_partial(results):
        if not any(r is not None for r in results):
            if not done:
                return None             # nothing finished: nothing to keep
            kept_output(partial)        # a resumed run's earlier cases: still there
            return partial, len(done)
        os.makedirs(out_dir, exist_ok=True)
        write_csv(partial, spec, merged(results))
        with open(partial, 'rb') as fh:
            digest = hashlib.sha256(fh.read()).hexdigest()
        with atomic_open(partial_id, 'w', report=False) as fh:    # it goes with the CSV
            fh.write(f'{spec.fingerprint}\ncsv {digest}\ncode {code_identity()}\n')
        return partial, len(done) + sum(r is not None for r in results)
    results = []
    if todo:
        first = todo[0]
        compile_notice(cfgmod.build_config(case_raw(first), first['path']), progress)
        results = run_cases(run_case, todo, workers=workers, dask=dask, scheduler=scheduler,
                            progress=progress, describe=describe_case,
                            warm=lambda: warm_kernel(cfgmod.build_config(case_raw(first),
                                                                         first['path'])),
                            on_abort=save_partial)
    new, results = results, merged(results)
    csv_path = os.path.join(out_dir, 'sweep.csv')
    none_ok = bool(results) and all(r['error'] for r in results)
    if none_ok and os.path.exists(csv_path):
        # a run of which every case failed leaves the results of the run before as they were
        csv_path = os.path.join(out_dir, FAILED_CSV)
    try:
        os.makedirs(out_dir, exist_ok=True)
        write_csv(csv_path, spec, results)
    except BaseException:
        # an interrupt (or a full disk) while sweep.csv is written: every case is finished,
        # none may be lost with it
        if new:
            with contextlib.suppress(Exception):
                save_partial(new)
        raise
    for path in (partial, partial_id):  # an interrupted earlier run's, superseded
        if os.path.exists(path):
            os.remove(path)
    paths = [csv_path]
    if plots and not none_ok:
        paths += write_plots(out_dir, spec, results)
    return spec, results, paths


def csv_header(spec):
    """The columns, units in the names as the project's other CSVs have them (t_s,
    j10_order_rad_s2): ``case``, each swept key with its unit from the schema
    (``absorbers[0].R_m``, ``dmf.K1_N_m_rad``; none for dimensionless and derived keys),
    ``rpm``, the responses, ``error``."""
    cols = ['case'] + [key_column(k, spec.raw) for k in spec.keys]
    if 'rpm' not in spec.keys:
        cols.append('rpm')
    return cols + [f'{r}_{_unit_tag(RESPONSES[r][1])}' for r in RESPONSES] + ['error']


def key_column(key, raw):
    """The CSV column of a swept key: the key and its unit, ``dmf.K1_N_m_rad``."""
    unit = unit_of(key, raw)
    return key if unit in ('', '-', 'rpm') else f'{key}_{_unit_tag(unit)}'


def _unit_tag(unit):
    if unit == '%':
        return 'pct'
    return unit.replace('^', '').replace('*', '_').replace('/', '_')


def _key_cells(spec, k):
    """The CSV cells of case k's swept values (and its speed when not swept), as written
    (``repr``: read back to the same float)."""
    cells = [repr(float(spec.values[k][key])) for key in spec.keys]
    if 'rpm' not in spec.keys:
        cells.append(repr(spec.cases[k]['rpm']))
    return cells


def write_csv(path, spec, results):
    # UTF-8 whatever the locale (as --resume and pandas read it): a case's error text with a
    # non-ASCII character (a path) had been a UnicodeEncodeError traceback in a C locale
    with atomic_open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh, lineterminator='\n')
        w.writerow(csv_header(spec))
        for case, res in zip(spec.cases, results):
            if res is None:             # not finished (an interrupted run's partial file)
                continue
            row = [case['index']] + _key_cells(spec, case['index'])
            row += [repr(res[r]) for r in RESPONSES] + [res['error']]
            w.writerow(row)


def write_plots(out_dir, spec, results):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    paths = []
    for p in spec.plots:
        x = np.array([v[p['x']] for v in spec.values])
        groups = ([None] if p['group'] is None else
                  sorted({v[p['group']] for v in spec.values}))
        # more groups than a legend can list (a Monte Carlo's group: one per case): a colour
        # scale; a legend of 1000 entries had covered the plot (and warned on stderr)
        scale = None
        if len(groups) > LEGEND_GROUPS:
            scale = (matplotlib.colors.Normalize(groups[0], groups[-1]),
                     matplotlib.colormaps['viridis'])
        for r in p['y']:
            y = np.array([res[r] for res in results])
            fig, ax = plt.subplots(figsize=(7, 4.2))
            for g in groups:
                sel = (np.ones(len(x), bool) if g is None else
                       np.array([v[p['group']] == g for v in spec.values]))
                order = np.argsort(x[sel], kind='stable')
                kw = ({'label': None if g is None else _group_label(p['group'], g, spec.raw)}
                      if scale is None else {'color': scale[1](scale[0](g))})
                # a line only through one value per x (other keys fixed): where other swept
                # keys vary too, a line would zig-zag between them
                style = 'o-' if spec.mode == 'grid' and len(set(x[sel])) == sel.sum() else '.'
                ax.plot(x[sel][order], y[sel][order], style, ms=4, **kw)
            # a failed case (NaN in the CSV) is a dotted line at its x, not a silent gap
            failed = np.array([bool(res.get('error')) for res in results])
            for k, xf in enumerate(sorted(set(x[failed]))):
                ax.axvline(xf, color='tab:red', ls=':', lw=1,
                           label=f'failed case ({int(failed.sum())}; no result)' if k == 0
                           else None)
            ax.set_xlabel(_tex(axis_label(p['x'], spec.raw)))
            name, unit = RESPONSES[r]
            ax.set_ylabel(f'{name} [{_tex(unit)}]')
            ax.set_title(f'{spec.name}: {name}, steady runs at {_rpm_text(spec)}',
                         fontsize=10)
            ax.grid(alpha=0.3)
            if scale is not None:
                fig.colorbar(matplotlib.cm.ScalarMappable(*scale), ax=ax,
                             label=axis_label(p['group'], spec.raw))
            if (scale is None and p['group'] is not None) or failed.any():
                ax.legend(fontsize=8)
            fig.tight_layout()
            path = os.path.join(out_dir, f'{r}_vs_{_safe(p["x"])}.png')
            savefig(fig, path, dpi=90)
            plt.close(fig)
            paths.append(path)
    return paths


def _tex(text):
    """``rad/s^2`` as the other figures write it (rad/s with a raised 2, not a caret)."""
    return re.sub(r'\^(-?\d+)', r'$^{\1}$', text)


def _group_label(key, value, raw):
    """A legend entry of a group, with its unit: ``dmf.K1 = 400 N m/rad``."""
    unit = unit_of(key, raw)
    return f'{key} = {value:.5g}' + (f' {_tex(unit)}' if unit and unit != '-' else '')


def _rpm_text(spec):
    if 'rpm' in spec.keys or len({c['rpm'] for c in spec.cases}) > 1:
        return 'the swept speed'
    return f'{spec.cases[0]["rpm"]:g} rpm' if spec.cases else f'{spec.rpm:g} rpm'


def _safe(key):
    return re.sub(r'[^A-Za-z0-9_]+', '_', key).strip('_')


def main(args):
    """``dmf-cpva sweep``: the CLI front end (args from cli.build_parser); progress on stderr
    as every command's, the summary on stdout."""
    if args.workers is not None and args.workers < 1:
        raise SweepError(f'--workers {args.workers}: expected >= 1')
    if args.scheduler is not None:
        scheduler_address(args.scheduler)
        if args.workers is not None:
            # the cluster's own workers run the cases: a count here would be silently ignored
            raise SweepError(f'--workers {args.workers} with --scheduler {args.scheduler}: '
                             'the cluster runs the cases on its own workers; start them '
                             'with the cluster (dask worker ...) and drop --workers')
        if args.dask:
            # the scheduler ran the cases: the --dask asked for was dropped in silence
            raise SweepError(f'--dask with --scheduler {args.scheduler}: --dask starts a '
                             'LocalCluster on this machine, --scheduler uses a running one; '
                             'give one of them')
    spec = Spec(args.spec, progress=_to_stderr)
    from .outputs import output_dir
    out = output_dir(args.out or os.path.join('out', 'sweeps', spec.name))
    _, results, paths = run_sweep(spec, out, workers=args.workers, dask=args.dask,
                                  scheduler=args.scheduler, plots=not args.no_plots,
                                  resume=args.resume)
    failed = [k for k, r in enumerate(results) if r['error']]
    if failed and len(failed) == len(results):
        # no result at all: a script's `dmf-cpva sweep ... && plot` must not go on
        kept = (f'; {os.path.join(out, "sweep.csv")} of the run before is left as it was'
                if paths[0].endswith(FAILED_CSV) else '')
        raise SweepError(f'all {len(results)} cases failed (case 0: {results[0]["error"]}); '
                         f'their reasons are in {paths[0]}{kept}')
    print(f'{len(results)} cases, {len(failed)} failed; wrote {", ".join(paths)}')
    if failed:
        which = ', '.join(map(str, failed[:10])) + (', ...' if len(failed) > 10 else '')
        print(f'failed: case {which} (case {failed[0]}: {results[failed[0]]["error"]}); '
              'NaN and the reason in their rows')

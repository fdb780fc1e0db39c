"""Chain configs: YAML -> frozen dataclasses with units and range checks.

Every physical field is declared once in a schema below with its SI unit and allowed range; an
unknown, missing or out-of-range key fails with a :class:`ConfigError` that names the key path,
the value with its unit and what is allowed, e.g.::

    inertias[3].J: -0.1 kg*m^2 is out of range; expected > 0 kg*m^2

A config may start from another one with ``base: other.yaml`` (path relative to the file); the
mapping is then merged key by key onto the base: lists are replaced whole, and a key ending in
``+`` (``inertias+``, ``couplings+``) appends to the base's list.
"""
from dataclasses import dataclass, field
import math
import os
from typing import Any, Optional

import yaml

from .errors import ConfigError, did_you_mean
from .units import DEG_TO_RAD

INF = math.inf


@dataclass(frozen=True)
class Field:
    """One scalar key of a config section: unit, allowed range and default."""

    unit: str
    lo: float = -INF
    hi: float = INF
    lo_open: bool = False
    default: Any = ...          # ``...`` means required
    kind: str = 'float'         # float | int | bool | str
    doc: str = ''

    def describe_range(self):
        parts = []
        if self.lo > -INF:
            parts.append(('> ' if self.lo_open else '>= ') + _fmt(f'{self.lo:g}', self.unit))
        if self.hi < INF:
            parts.append('<= ' + _fmt(f'{self.hi:g}', self.unit))
        return ' and '.join(parts) if parts else 'a finite number'


def _fmt(value, unit):
    """A value with its unit for a message; a dimensionless one ('-' in the schema, where
    tables need a mark) bare."""
    text = value if isinstance(value, str) else repr(value)
    return text if unit in ('', '-') else f'{text} {unit}'


def parse_section(raw, path, schema, extra_keys=()):
    """Validate mapping ``raw`` against ``schema`` (name -> Field); return a plain dict."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f'{path}: expected a mapping, got {type(raw).__name__} {raw!r}')
    allowed = set(schema) | set(extra_keys)
    for key in raw:
        if key not in allowed:
            raise ConfigError(f'{path}: unknown key {key!r}; expected one of '
                              f'{", ".join(sorted(allowed))}{did_you_mean(key, allowed)}')
    out = {}
    for name, spec in schema.items():
        key_path = f'{path}.{name}' if path else name
        if name not in raw:
            if spec.default is ...:
                what = {'str': 'a name', 'bool': 'true or false'}.get(
                    spec.kind, f'{spec.kind} {spec.describe_range()}')
                raise ConfigError(f'{key_path}: missing; expected {what} '
                                  f'({spec.doc or spec.unit})')
            out[name] = spec.default
            continue
        out[name] = check_value(raw[name], key_path, spec)
    return out


def check_value(value, key_path, spec):
    """Check one scalar against its Field; return it converted to the Field's kind."""
    if value is None:
        raise ConfigError(f'{key_path}: no value (null); expected {spec.kind} '
                          f'{spec.describe_range()}'.rstrip())
    if spec.kind == 'str':
        if not isinstance(value, str) or not value:
            raise ConfigError(f'{key_path}: {value!r} is not a non-empty string')
        return value
    if spec.kind == 'bool':
        if not isinstance(value, bool):
            raise ConfigError(f'{key_path}: {value!r} is not true/false')
        return value
    if isinstance(value, str):
        # YAML 1.1 reads 1.5e5 (no dot before the exponent, no sign) as a string.
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        unit = f' ({spec.unit})' if spec.unit not in ('', '-') else ''
        raise ConfigError(f'{key_path}: {value!r} is not a number{unit}; '
                          f'expected {spec.describe_range()}')
    if spec.kind == 'int':
        if int(value) != value:
            raise ConfigError(f'{key_path}: {value!r} is not an integer')
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f'{key_path}: {_fmt(value, spec.unit)} is not finite; '
                          f'expected {spec.describe_range()}')
    too_low = value <= spec.lo if spec.lo_open else value < spec.lo
    if too_low or value > spec.hi:
        raise ConfigError(f'{key_path}: {_fmt(value, spec.unit)} is out of range; '
                          f'expected {spec.describe_range()}')
    return value


def _pos(unit, doc='', default=...):
    return Field(unit, lo=0.0, lo_open=True, default=default, doc=doc)


def _nonneg(unit, doc='', default=...):
    return Field(unit, lo=0.0, default=default, doc=doc)


# The engine speeds every front end accepts (configs' profiles, `simulate --rpm`, sweeps,
# powertrain_sim's rpm): from below idle (a rig-driven crank) to a car engine's red line.
# Above it the model leaves its ground (the engine cycle is a car's; a steady 11000 rpm ran
# into the 12000 rpm runaway limit on its governor's first swing).
ENGINE_RPM = Field('rpm', lo=300.0, hi=7000.0, doc='engine speed')


def _speed(doc='', default=...):
    return Field('rpm', lo=ENGINE_RPM.lo, hi=ENGINE_RPM.hi, default=default, doc=doc)


# ---------------------------------------------------------------------------------------------
# Schemas: the single source of units and ranges
# ---------------------------------------------------------------------------------------------
INERTIA_SCHEMA = {
    'name': Field('', kind='str'),
    'J': _pos('kg*m^2', 'moment of inertia'),
    'c_abs': _nonneg('N*m*s/rad', 'absolute (to ground) viscous damping', 0.0),
}
SHAFT_SCHEMA = {
    'K': _pos('N*m/rad', 'torsional stiffness'),
    'c': _nonneg('N*m*s/rad', 'viscous damping', 0.0),
}
DMF_SCHEMA = {
    'K1': _pos('N*m/rad', 'arc-spring stiffness, first stage'),
    'K2': _nonneg('N*m/rad', 'second-stage stiffness (0: single stage)', 0.0),
    'knee_angle': _pos('rad', 'relative angle where the second stage starts', 1.0),
    'K_centrifugal': _nonneg('N*m*s^2/rad^3', 'stiffening K += K_centrifugal * Omega_primary^2',
                             0.0),
    'stop_angle': _pos('rad', 'end of spring travel (stop)', 1.2),
    'K_stop': _nonneg('N*m/rad', 'stop stiffness beyond stop_angle (0: no stop)', 0.0),
    'c': _nonneg('N*m*s/rad', 'viscous part of the DMF torque'),
    'k_h': _nonneg('N*m/rad', 'Bouc-Wen hysteretic stiffness at standstill'),
    'mu_arc': _nonneg('-', 'friction coefficient of the arc springs on their guide (speed '
                      'dependent hysteresis: T_f = mu_arc m_arc r_arc^2 Omega_primary^2)', 0.0),
    'm_arc': _nonneg('kg', 'total mass of the arc springs', 0.0),
    # at most 1 m, as engine.bore: 1e308 overflowed r_arc^2 (an OverflowError traceback)
    'r_arc': Field('m', lo=0.0, hi=1.0, default=0.0, doc='radius of the arc-spring centre line'),
    'wrap_angle': Field('rad', lo=0.0, hi=2.0 * math.pi, default=0.0,
                        doc='angle the arc springs span on their guide: friction '
                        '(1 - exp(-mu_arc wrap_angle)) |spring torque| (0: none)'),
    'A': _pos('-', 'Bouc-Wen A'),
    'b': _nonneg('1/rad^n', 'Bouc-Wen beta'),
    'g': Field('1/rad^n', doc='Bouc-Wen gamma (b + g > 0)'),
    'n': Field('-', lo=1.0, hi=8.0, doc='Bouc-Wen exponent'),
}
ABSORBER_SCHEMA = {
    'at': Field('', kind='str', doc='name of the carrier inertia'),
    'type': Field('', kind='str', doc='bifilar | simple'),
    'R': _pos('m', 'rotation centre to suspension point'),
    'l': _pos('m', 'suspension point to pendulum centre of mass'),
    'm': _pos('kg', 'total pendulum mass'),
    'I': _nonneg('kg*m^2', 'pendulum moment of inertia about its centre of mass'),
    'Ca': _nonneg('N*m*s/rad', 'viscous swing damping'),
    'Ca_speed': _nonneg('N*m*s^2/rad^2', 'swing damping growing with the carrier speed: '
                        'Ca + Ca_speed |Omega| (constant damping ratio; 0: none)', 0.0),
    'pin_friction': _nonneg('m', "sliding friction at the pendulum's suspension: friction "
                            'coefficient x friction radius; the friction torque is '
                            'pin_friction x m (R + l) Omega^2 (the centrifugal force pressing '
                            'the pendulum on its pin; 0: none)', 0.0),
    'pin_slip_speed': _pos('rad/s', 'swing speed over which the pin friction reaches its '
                           'sliding value (tanh regularisation)', 0.5),
    'plate_radius': _pos('m', 'largest allowed R + l on the carrier plate', 0.154),
    'min_radius': _nonneg('m', 'smallest allowed R + l', 0.0),
    'target_order': Field('-', lo=0.0, lo_open=True, default=None, doc='order to tune to'),
    'tuning_tolerance': Field('-', lo=0.0, hi=1.0, default=0.05,
                              doc='allowed relative deviation of the tuning from target_order'),
    'include_body_inertia': Field('', kind='bool', default=True,
                                  doc='simple pendulum: body turns with the swing'),
}
CYCLE_SCHEMA = {
    'model': Field('', kind='str', default='parametric', doc='parametric | table'),
    'p_intake': _pos('Pa', 'pressure at bottom dead centre of compression', 1.0e5),
    'kappa': Field('-', lo=1.0, hi=1.67, default=1.32, doc='polytropic exponent'),
    'combustion_start_deg': Field('deg', lo=-60.0, hi=60.0, default=-10.0,
                                  doc='Wiebe start, crank deg after firing TDC'),
    'combustion_duration_deg': Field('deg', lo=5.0, hi=180.0, default=60.0),
    'wiebe_a': _pos('-', 'Wiebe efficiency parameter', 5.0),
    'wiebe_m': _nonneg('-', 'Wiebe shape parameter', 2.0),
    'table': Field('', kind='str', default='', doc='CSV crank_deg,p_Pa (model: table)'),
    'max_order': Field('-', lo=1.0, hi=24.0, default=12.0,
                       doc="highest engine order kept of one cylinder's torque"),
}
ENGINE_SCHEMA = {
    'strokes': Field('-', lo=2, hi=4, kind='int', default=4, doc='2 or 4 stroke'),
    # upper limits of piston engines (a large marine two-stroke: bore ~1 m, stroke ~3 m):
    # a length typed in mm is refused here, not by a diverging integration
    'bore': Field('m', lo=0.0, lo_open=True, hi=1.0, doc='cylinder bore'),
    'stroke': Field('m', lo=0.0, lo_open=True, hi=3.5, doc='piston stroke'),
    'conrod': Field('m', lo=0.0, lo_open=True, hi=7.0, doc='connecting rod length'),
    'compression_ratio': Field('-', lo=1.0, lo_open=True, hi=30.0),
    'm_osc': _nonneg('kg', 'reciprocating mass per cylinder'),
    'friction': _nonneg('N*m', 'Coulomb friction torque per cylinder (smoothed)', 0.0),
    'imep_min': Field('Pa', default=0.0, doc='governor lower limit of IMEP'),
    'imep_max': _pos('Pa', 'governor upper limit of IMEP', 2.5e6),
    'excitation_gain': Field('-', lo=0.0, lo_open=True, hi=20.0, default=1.0,
                             doc='gain on the oscillating part of every cylinder torque (gas '
                                 'and inertia); the mean torque is unchanged'),
}
GOVERNOR_SCHEMA = {
    'inertia': Field('', kind='str', doc='inertia whose speed is governed'),
    'kp': _nonneg('N*m*s/rad', 'proportional gain on filtered speed error'),
    'ki': _nonneg('N*m/rad', 'integral gain'),
    'tau': _pos('s', 'first-order filter of the governed speed'),
}
LOAD_SCHEMA = {
    'at': Field('', kind='str', doc='name of the inertia it acts on'),
    'T0': Field('N*m', default=0.0, doc='constant load torque'),
    'c1': _nonneg('N*m*s/rad', 'linear drag', 0.0),
    'c2': _nonneg('N*m*s^2/rad^2', 'quadratic (aerodynamic) drag', 0.0),
}
TORQUE_SCHEMA = {
    'at': Field('', kind='str', doc='name of the inertia it acts on'),
    'mean': Field('N*m', default=0.0, doc='constant part'),
    'amplitude': _nonneg('N*m', 'harmonic amplitude', 0.0),
    'order': _nonneg('-', 'harmonic of the carrier angle: sin(order * angle + phase)', 0.0),
    'frequency': _nonneg('Hz', 'harmonic in time, used when order is 0', 0.0),
    'phase_deg': Field('deg', default=0.0),
}
SOLVER_METHODS = ('etd4', 'exp', 'verlet', 'rk4')   # model/chain.py's kernels
SOLVER_SCHEMA = {
    'method': Field('', kind='str', default='rk4',
                    doc='rk4 (classic RK4, bound by the crank modes; within 0.3 % of a tight '
                        'reference in every order 1-12) | etd4 (exponential RK4: linear '
                        'shafts exact, 4 steps per period of the highest engine order, 1.6 x '
                        'faster; the even orders within 0.5 %, small odd orders up to 5 %) | '
                        'verlet (one right-hand side per step, 2nd order) | exp (linear '
                        'shafts exact, 2nd order); docs/model.md section 10'),
    'dt_max': _pos('s', 'largest fixed step', 2.5e-4),
    'stability_factor': Field('-', lo=0.05, hi=1.0, default=0.7,
                              doc="fraction of the method's linear stability limit used"),
    'output_rate': Field('Hz', lo=0.0, lo_open=True, hi=1.0e5, default=4000.0,
                         doc='rate of the stored time history (it bounds the step: '
                             '100 kHz is 10 us, 36 bytes a sample per inertia)'),
    'max_speed_rpm': _pos('rpm', 'abort when any inertia exceeds this', 12000.0),
}
IDLE_SCHEMA = {
    'rpm': _speed('idle mean speed', 750.0),
    'wander_rpm': _nonneg('rpm', 'slow idle speed fluctuation amplitude', 20.0),
    'wander_hz': _nonneg('Hz', 'frequency of the slow idle fluctuation', 0.3),
    'duration': _pos('s', 'default record length', 20.0),
}
RUNUP_SCHEMA = {
    'start_rpm': _speed(default=1000.0),
    'end_rpm': _speed(default=3500.0),
    'ramp_time': _pos('s', 'time of the even ramp', 17.0),
    'settle': _nonneg('s', 'hold at start speed before the ramp', 1.0),
    'hold_end': _nonneg('s', 'hold at end speed after the ramp', 0.0),
}
STEADY_SCHEMA = {
    'rpm': _speed(default=2000.0),
    'duration': _pos('s', default=3.0),
    'settle': _nonneg('s', 'discarded start of a steady run before analysis', 2.0),
}


# ---------------------------------------------------------------------------------------------
# Dataclasses
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Inertia:
    name: str
    J: float
    c_abs: float = 0.0


@dataclass(frozen=True)
class Coupling:
    """A torsional element between inertia ``i`` and ``j`` (indices into ``inertias``)."""

    kind: str           # 'shaft' | 'dmf'
    i: int
    j: int
    params: dict        # validated fields of SHAFT_SCHEMA or DMF_SCHEMA


@dataclass(frozen=True)
class Absorber:
    carrier: int
    kind: str           # 'bifilar' | 'simple'
    R: float
    l: float
    m: float
    I: float
    Ca: float
    body_turns: bool    # True: the body turns with the swing (simple pendulum, s = 1)
    Ca_speed: float = 0.0   # swing damping Ca + Ca_speed |Omega_carrier|
    pin_friction: float = 0.0    # mu r_pin [m]: pin friction torque mu r_pin m (R + l) Omega^2
    pin_slip_speed: float = 0.5  # [rad/s]: tanh(phi' / pin_slip_speed)

    @property
    def tuning_order(self):
        """Linear tuning order n = sqrt(m R l / (m l^2 + s I))."""
        s_i = self.I if self.body_turns else 0.0
        return math.sqrt(self.m * self.R * self.l / (self.m * self.l ** 2 + s_i))


@dataclass(frozen=True)
class Engine:
    cylinders: tuple    # inertia index of cylinder 1, 2, ... (cylinder-number order)
    firing_order: tuple
    strokes: int
    bore: float
    stroke: float
    conrod: float
    compression_ratio: float
    m_osc: float
    friction: float
    imep_min: float
    imep_max: float
    cycle: dict
    excitation_gain: float = 1.0

    @property
    def n_cyl(self):
        return len(self.cylinders)

    @property
    def displacement(self):
        """Total swept volume Vd [m^3]."""
        return self.n_cyl * math.pi / 4.0 * self.bore ** 2 * self.stroke

    @property
    def cycle_angle(self):
        """Crank angle of one working cycle [rad]: 4 pi (four-stroke) or 2 pi."""
        return 2.0 * math.pi * self.strokes / 2.0

    @property
    def main_order(self):
        """Firing order of the engine: n_cyl / (strokes / 2) (2 for an I4, 1.5 for an I3)."""
        return self.n_cyl * 2.0 / self.strokes

    def firing_phases(self):
        """Crank angle [rad] of each cylinder's firing TDC, in cylinder-number order."""
        spacing = self.cycle_angle / self.n_cyl
        phases = [0.0] * self.n_cyl
        for slot, cyl in enumerate(self.firing_order):
            phases[cyl - 1] = slot * spacing
        return tuple(phases)


@dataclass(frozen=True)
class Governor:
    inertia: int
    kp: float
    ki: float
    tau: float


@dataclass(frozen=True)
class Load:
    inertia: int
    T0: float
    c1: float
    c2: float


@dataclass(frozen=True)
class ExternalTorque:
    inertia: int
    mean: float
    amplitude: float
    order: float
    frequency: float
    phase: float


@dataclass(frozen=True)
class ChainConfig:
    name: str
    path: str
    inertias: tuple
    couplings: tuple
    absorbers: tuple
    engine: Optional[Engine]
    governor: Optional[Governor]
    loads: tuple
    solver: dict
    profiles: dict = field(default_factory=dict)
    torques: tuple = ()

    def index(self, name):
        for k, inertia in enumerate(self.inertias):
            if inertia.name == name:
                return k
        raise KeyError(name)

    @property
    def n(self):
        return len(self.inertias)

    def role(self, role):
        """Index of a named role ('engine', 'gearbox'), from ``roles`` in the config."""
        return self.profiles['roles'][role]


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------
TOP_KEYS = ('name', 'base', 'description', 'inertias', 'couplings', 'absorbers', 'engine',
            'governor', 'loads', 'torques', 'solver', 'profiles', 'roles')


def _merge(base, over):
    out = dict(base)
    for key, value in over.items():
        if isinstance(key, str) and key.endswith('+'):
            target = key[:-1]
            if not isinstance(value, list) or not isinstance(out.get(target, []), list):
                raise ConfigError(f'{key}: appends to the list {target!r}; expected a list')
            out[target] = list(out.get(target) or []) + value
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def yaml_problem(err):
    """' at line L, column C: PROBLEM' of a YAML parse error, on one line."""
    mark = getattr(err, 'problem_mark', None)
    where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark is not None else ''
    problem = getattr(err, 'problem', None) or ' '.join(str(err).split())
    return f'{where}: {problem}'


# libyaml's safe loader where PyYAML has it (the same documents, 20 x faster: 14 ms of a
# 1 s simulation's start-up here), else the pure-Python one
_BASE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


class SAFE_LOADER(_BASE_LOADER):  # noqa: N801 - the loader class, used as yaml.load(.., Loader=)
    """The safe loader that refuses a key given twice in one mapping (PyYAML keeps the last
    one silently: a second ``solver:`` section would replace the first without a word)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                try:
                    key = self.construct_object(key_node, deep=True)
                    fresh = key not in seen
                except TypeError:                 # unhashable: the base class says so
                    continue
                if not fresh:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'duplicate key {key!r}', key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_raw(path, _seen=()):
    """Read a YAML config, resolving ``base:`` chains; return the merged mapping."""
    path = os.path.abspath(path)
    if path in _seen:
        raise ConfigError(f'{path}: base chain loops back to itself')
    try:
        with open(path, encoding='utf-8') as fh:
            raw = yaml.load(fh, Loader=SAFE_LOADER)
    except FileNotFoundError:
        raise ConfigError(f'{path}: config file not found') from None
    except yaml.YAMLError as err:
        raise ConfigError(f'{path}: not valid YAML{yaml_problem(err)}') from None
    except UnicodeDecodeError:
        raise ConfigError(f'{path}: not a YAML text file (binary, not UTF-8)') from None
    except OSError as err:
        raise ConfigError(f'{path}: cannot read: {err.strerror}') from None
    if not isinstance(raw, dict):
        raise ConfigError(f'{path}: expected a mapping at the top level')
    if 'base' in raw:
        base_path = os.path.join(os.path.dirname(path), str(raw['base']))
        if not os.path.exists(base_path):
            raise ConfigError(f'{path}: base: {raw["base"]}: no such config ({base_path}; a '
                              f'base is found relative to the file that names it)')
        merged = _merge(read_raw(base_path, _seen + (path,)), raw)
        merged.pop('base', None)
        return merged
    return raw


def load_config(path, overrides=None):
    """Load and validate a chain config file; ``overrides`` is merged on top (same shape)."""
    raw = read_raw(path)
    if overrides:
        raw = _merge(raw, overrides)
    try:
        return build_config(raw, path)
    except ConfigError as err:          # named with its file (a node's config:= too)
        text = str(err)
        if str(path) in text or os.path.basename(str(path)) in text:
            raise
        raise ConfigError(f'{path}: {text}') from None


def _names_to_index(names, key_path, value):
    if value not in names:
        raise ConfigError(f'{key_path}: {value!r} is not an inertia; expected one of '
                          f'{", ".join(names)}')
    return names.index(value)


def _list(raw, key, required=True):
    value = raw.get(key)
    if value is None:
        if required:
            raise ConfigError(f'{key}: missing; expected a list')
        return []
    if not isinstance(value, list):
        raise ConfigError(f'{key}: expected a list, got {type(value).__name__}')
    return value


def build_config(raw, path='<memory>'):
    """Validate a merged raw mapping and build a :class:`ChainConfig`."""
    for key in raw:
        if key not in TOP_KEYS:
            raise ConfigError(f'unknown top-level key {key!r}; expected one of '
                              f'{", ".join(TOP_KEYS)}')
    inertias = []
    for k, item in enumerate(_list(raw, 'inertias')):
        inertias.append(Inertia(**parse_section(item, f'inertias[{k}]', INERTIA_SCHEMA)))
    if not inertias:
        raise ConfigError('inertias: the chain needs at least one inertia')
    names = [x.name for x in inertias]
    if len(set(names)) != len(names):
        dup = sorted({x for x in names if names.count(x) > 1})
        raise ConfigError(f'inertias: duplicate names {dup}')

    couplings = []
    for k, item in enumerate(_list(raw, 'couplings', required=False)):
        key_path = f'couplings[{k}]'
        if not isinstance(item, dict):
            raise ConfigError(f'{key_path}: expected a mapping')
        kind = item.get('type')
        schema = ({'shaft': SHAFT_SCHEMA, 'dmf': DMF_SCHEMA}.get(kind)
                  if isinstance(kind, str) else None)       # type: []: was a TypeError
        if schema is None:
            raise ConfigError(f'{key_path}.type: {kind!r}; expected shaft or dmf')
        between = item.get('between')
        if not (isinstance(between, list) and len(between) == 2):
            raise ConfigError(f'{key_path}.between: expected [inertia_a, inertia_b], '
                              f'got {between!r}')
        i = _names_to_index(names, f'{key_path}.between[0]', between[0])
        j = _names_to_index(names, f'{key_path}.between[1]', between[1])
        if i == j:
            raise ConfigError(f'{key_path}.between: couples {between[0]!r} to itself')
        params = parse_section({x: v for x, v in item.items() if x not in ('type', 'between')},
                               key_path, schema)
        if kind == 'dmf':
            _check_dmf(params, key_path)
        couplings.append(Coupling(kind, i, j, params))
    _check_connected(names, couplings)

    absorbers = []
    for k, item in enumerate(_list(raw, 'absorbers', required=False)):
        absorbers.append(_build_absorber(item, f'absorbers[{k}]', names))

    engine = None
    if raw.get('engine') is not None:
        engine = _build_engine(raw['engine'], names, path)
    governor = None
    if raw.get('governor') is not None:
        gov = parse_section(raw['governor'], 'governor', GOVERNOR_SCHEMA)
        gov['inertia'] = _names_to_index(names, 'governor.inertia', gov['inertia'])
        governor = Governor(**gov)
        if engine is None:
            raise ConfigError('governor: needs an engine section to act on')
    loads = []
    for k, item in enumerate(_list(raw, 'loads', required=False)):
        load = parse_section(item, f'loads[{k}]', LOAD_SCHEMA)
        load['at'] = _names_to_index(names, f'loads[{k}].at', load['at'])
        loads.append(Load(inertia=load['at'], T0=load['T0'], c1=load['c1'], c2=load['c2']))
    torques = []
    for k, item in enumerate(_list(raw, 'torques', required=False)):
        tq = parse_section(item, f'torques[{k}]', TORQUE_SCHEMA)
        torques.append(ExternalTorque(
            inertia=_names_to_index(names, f'torques[{k}].at', tq['at']), mean=tq['mean'],
            amplitude=tq['amplitude'], order=tq['order'], frequency=tq['frequency'],
            phase=tq['phase_deg'] * DEG_TO_RAD))
    solver = parse_section(raw.get('solver'), 'solver', SOLVER_SCHEMA)
    if solver['method'] not in SOLVER_METHODS:
        raise ConfigError(f"solver.method: {solver['method']!r}; expected one of "
                          f"{', '.join(SOLVER_METHODS)}")

    profiles_raw = raw.get('profiles') or {}
    if not isinstance(profiles_raw, dict):
        raise ConfigError('profiles: expected a mapping')
    for key in profiles_raw:
        if key not in ('idle', 'runup', 'steady'):
            raise ConfigError(f'profiles: unknown key {key!r}; expected idle, runup, steady')
    profiles = {
        'idle': parse_section(profiles_raw.get('idle'), 'profiles.idle', IDLE_SCHEMA),
        'runup': parse_section(profiles_raw.get('runup'), 'profiles.runup', RUNUP_SCHEMA),
        'steady': parse_section(profiles_raw.get('steady'), 'profiles.steady', STEADY_SCHEMA),
    }
    roles_raw = raw.get('roles') or {}
    if not isinstance(roles_raw, dict):
        raise ConfigError('roles: expected a mapping like {engine: primary, gearbox: input}')
    roles = {}
    for role, default in (('engine', None), ('gearbox', None)):
        value = roles_raw.get(role, default)
        if value is None:
            value = names[0] if role == 'engine' else names[-1]
        roles[role] = _names_to_index(names, f'roles.{role}', value)
    for key in roles_raw:
        if key not in ('engine', 'gearbox'):
            raise ConfigError(f'roles: unknown key {key!r}; expected engine, gearbox')
    profiles['roles'] = roles
    return ChainConfig(name=str(raw.get('name', os.path.basename(path))), path=str(path),
                       inertias=tuple(inertias), couplings=tuple(couplings),
                       absorbers=tuple(absorbers), engine=engine, governor=governor,
                       loads=tuple(loads), solver=solver, profiles=profiles,
                       torques=tuple(torques))


def _check_dmf(p, key_path):
    if p['b'] + p['g'] <= 0.0:
        raise ConfigError(f'{key_path}: Bouc-Wen b + g = {p["b"] + p["g"]:g} 1/rad^n; '
                          f'expected > 0 so that the hysteresis saturates')
    if p['K_stop'] > 0.0 and p['K2'] > 0.0 and p['stop_angle'] <= p['knee_angle']:
        raise ConfigError(f'{key_path}: stop_angle {p["stop_angle"]:g} rad must exceed '
                          f'knee_angle {p["knee_angle"]:g} rad')


def _check_connected(names, couplings):
    parent = list(range(len(names)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for c in couplings:
        parent[find(c.i)] = find(c.j)
    groups = {}
    for k, name in enumerate(names):
        groups.setdefault(find(k), []).append(name)
    if len(groups) > 1:
        parts = '; '.join(', '.join(g) for g in groups.values())
        raise ConfigError(f'couplings: the chain is not connected; separate groups: {parts}')


def _build_absorber(item, key_path, names):
    p = parse_section(item, key_path, ABSORBER_SCHEMA)
    carrier = _names_to_index(names, f'{key_path}.at', p['at'])
    kind = p['type']
    if kind not in ('bifilar', 'simple'):
        raise ConfigError(f'{key_path}.type: {kind!r}; expected bifilar or simple')
    r_sum = p['R'] + p['l']
    if not p['min_radius'] <= r_sum <= p['plate_radius']:
        raise ConfigError(f'{key_path}: R + l = {r_sum:.4g} m lies outside the plate; '
                          f'expected {p["min_radius"]:g} m <= R + l <= {p["plate_radius"]:g} m')
    body_turns = kind == 'simple' and p['include_body_inertia']
    absorber = Absorber(carrier=carrier, kind=kind, R=p['R'], l=p['l'], m=p['m'], I=p['I'],
                        Ca=p['Ca'], body_turns=body_turns, Ca_speed=p['Ca_speed'],
                        pin_friction=p['pin_friction'], pin_slip_speed=p['pin_slip_speed'])
    target = p['target_order']
    if target is not None:
        n = absorber.tuning_order
        if body_turns:
            rho = math.sqrt(p['I'] / p['m']) if p['I'] > 0 else 0.0
            # n^2 = R l / (l^2 + rho^2) is largest at l = rho: n_max^2 = R / (2 rho)
            n_max = math.sqrt(p['R'] / (2.0 * rho)) if rho > 0 else INF
            if n_max < target * (1.0 - p['tuning_tolerance']):
                raise ConfigError(
                    f'{key_path}: a simple pendulum with I = {p["I"]:g} kg*m^2 and '
                    f'm = {p["m"]:g} kg on R = {p["R"]:g} m cannot reach target_order '
                    f'{target:g} (at most sqrt(R / (2 rho)) = {n_max:.3f} for any l, at l = rho)')
        if abs(n - target) > p['tuning_tolerance'] * target:
            raise ConfigError(f'{key_path}: tuning order {n:.4f} (R = {p["R"]:g} m, '
                              f'l = {p["l"]:g} m) misses target_order {target:g} by more than '
                              f'{100 * p["tuning_tolerance"]:g} %')
    return absorber


def _build_engine(raw, names, path):
    if not isinstance(raw, dict):
        raise ConfigError('engine: expected a mapping')
    extra = ('cylinders', 'firing_order', 'cycle')
    p = parse_section(raw, 'engine', ENGINE_SCHEMA, extra_keys=extra)
    cyl_names = raw.get('cylinders')
    if not isinstance(cyl_names, list) or not cyl_names:
        raise ConfigError('engine.cylinders: expected a list of inertia names, cylinder 1 first')
    cylinders = tuple(_names_to_index(names, f'engine.cylinders[{k}]', v)
                      for k, v in enumerate(cyl_names))
    firing = raw.get('firing_order')
    n_cyl = len(cylinders)
    if firing is None:
        raise ConfigError(f'engine.firing_order: missing; expected the cylinders 1..{n_cyl} in '
                          'firing order, e.g. [1, 3, 4, 2]')
    # each entry an integer first: sorted() of [1, null, 4, 2] or [1, 'a', ...] was a TypeError
    # traceback
    if (not isinstance(firing, list)
            or not all(isinstance(x, int) and not isinstance(x, bool) for x in firing)
            or sorted(firing) != list(range(1, n_cyl + 1))):
        raise ConfigError(f'engine.firing_order: {firing!r} is not a permutation of cylinders '
                          f'1..{n_cyl}')
    if p['strokes'] not in (2, 4):
        raise ConfigError(f'engine.strokes: {p["strokes"]}; expected 2 or 4')
    if p['conrod'] <= p['stroke'] / 2.0:
        raise ConfigError(f'engine.conrod: {p["conrod"]:g} m must exceed the crank radius '
                          f'{p["stroke"] / 2:g} m')
    if p['imep_min'] >= p['imep_max']:
        raise ConfigError('engine.imep_min must be below engine.imep_max')
    cycle = parse_section(raw.get('cycle'), 'engine.cycle', CYCLE_SCHEMA)
    if cycle['model'] not in ('parametric', 'table'):
        raise ConfigError(f'engine.cycle.model: {cycle["model"]!r}; expected parametric or table')
    if cycle['model'] == 'table':
        if not cycle['table']:
            raise ConfigError('engine.cycle.table: a CSV file is required with model: table')
        cycle['table'] = os.path.join(os.path.dirname(os.path.abspath(path)), cycle['table'])
    cycle['combustion_start'] = cycle.pop('combustion_start_deg') * DEG_TO_RAD
    cycle['combustion_duration'] = cycle.pop('combustion_duration_deg') * DEG_TO_RAD
    return Engine(cylinders=cylinders, firing_order=tuple(firing), cycle=cycle, **p)

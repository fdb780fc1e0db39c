"""Config validation: every bad value names the key, the value with its unit and the range."""
import copy
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dmf_cpva_ros.config import build_config, load_config, read_raw
from dmf_cpva_ros.errors import ConfigError

from conftest import config_path

ALL = ['idle_dmf', 'idle_simple', 'idle_simple_inertia', 'idle_bifilar', 'driving_dmf',
       'driving_simple', 'driving_simple_inertia', 'driving_bifilar']


@pytest.mark.parametrize('name', ALL)
def test_shipped_configs_load(name):
    cfg = load_config(config_path(f'{name}.yaml'))
    assert cfg.n == (10 if name.startswith('idle') else 11)
    assert cfg.engine.main_order == 2.0
    assert cfg.inertias[cfg.role('engine')].name == 'primary'
    assert cfg.inertias[cfg.role('gearbox')].name == 'input_shaft'


def base_raw():
    return copy.deepcopy(read_raw(config_path('driving_bifilar.yaml')))


def edit(raw, path, value):
    node = raw
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return raw


@pytest.mark.parametrize('path,value,match', [
    (('inertias', 3, 'J'), -0.1, r'inertias\[3\]\.J: -0\.1 kg\*m\^2 is out of range; '
                                 r'expected > 0 kg\*m\^2'),
    (('couplings', 0, 'K'), 0.0, r'couplings\[0\]\.K: 0\.0 N\*m/rad is out of range'),
    (('couplings', 7, 'b'), -1.0, r'couplings\[7\]\.b: -1\.0 1/rad\^n is out of range'),
    (('couplings', 7, 'n'), 0.5,
     r'couplings\[7\]\.n: 0\.5 is out of range; expected >= 1 and <= 8$'),
    (('absorbers', 0, 'm'), 'heavy', r"absorbers\[0\]\.m: 'heavy' is not a number \(kg\)"),
    (('absorbers', 0, 'Ca'), float('nan'), r'absorbers\[0\]\.Ca: nan N\*m\*s/rad is not finite'),
    (('engine', 'bore'), -0.07, r'engine\.bore: -0\.07 m is out of range'),
    (('solver', 'output_rate'), 0, r'solver\.output_rate: 0\.0 Hz is out of range'),
    (('solver', 'output_rate'), 1e7, r'solver\.output_rate: 10000000\.0 Hz is out of range; '
                                    r'expected > 0 Hz and <= 100000 Hz'),
    (('profiles', 'runup', 'ramp_time'), -17, r'profiles\.runup\.ramp_time: -17\.0 s'),
    (('couplings', 7, 'wrap_angle'), -0.5,
     r'couplings\[7\]\.wrap_angle: -0\.5 rad is out of range; expected >= 0 rad and <= 6\.28'),
    (('couplings', 7, 'wrap_angle'), 7.0, r'couplings\[7\]\.wrap_angle: 7\.0 rad is out of range'),
    (('absorbers', 0, 'Ca_speed'), -1e-4,
     r'absorbers\[0\]\.Ca_speed: -0\.0001 N\*m\*s\^2/rad\^2 is out of range'),
])
def test_out_of_range_values_name_key_unit_and_range(path, value, match):
    with pytest.raises(ConfigError, match=match):
        build_config(edit(base_raw(), path, value))


def test_unknown_key_lists_the_allowed_ones():
    raw = edit(base_raw(), ('couplings', 7, 'k_1'), 3.0)
    with pytest.raises(ConfigError, match=r"couplings\[7\]: unknown key 'k_1'; expected one of "
                                          r"A, K1, K2"):
        build_config(raw)


def test_missing_key():
    raw = base_raw()
    del raw['inertias'][2]['J']
    with pytest.raises(ConfigError, match=r'inertias\[2\]\.J: missing; expected float > 0'):
        build_config(raw)
    raw = base_raw()
    del raw['absorbers'][0]['at']          # a name: "expected str a finite number" before
    with pytest.raises(ConfigError, match=r'absorbers\[0\]\.at: missing; expected a name '
                                          r'\(name of the carrier inertia\)$'):
        build_config(raw)


def test_r_plus_l_outside_the_plate():
    raw = edit(base_raw(), ('absorbers', 0, 'R'), 0.14)
    with pytest.raises(ConfigError, match=r'R \+ l = 0\.168 m lies outside the plate; '
                                          r'expected 0\.132 m <= R \+ l <= 0\.154 m'):
        build_config(raw)


def test_impossible_tuning_of_a_simple_pendulum():
    raw = read_raw(config_path('driving_simple_inertia.yaml'))
    raw['absorbers'][0]['target_order'] = 2.0
    raw['absorbers'][0]['I'] = 5e-4
    with pytest.raises(ConfigError, match=r'cannot reach target_order 2 \(at most '
                                          r'sqrt\(R / \(2 rho\)\) = 1\.\d+ for any l'):
        build_config(raw)


def test_simple_pendulum_reach_is_the_largest_order_over_l():
    """The reach quoted is the largest n of n^2 = R l / (l^2 + I / m) over every l (scanned
    here), and a target just beyond it is refused as unreachable, not as a missed tuning."""
    R, m, inertia = 0.112, 0.4, 1.5e-4
    ls = np.linspace(1e-4, 0.05, 200001)
    best = float(np.sqrt(np.max(R * ls / (ls ** 2 + inertia / m))))
    raw = read_raw(config_path('driving_simple_inertia.yaml'))
    ab = raw['absorbers'][0]
    ab.update(R=R, m=m, I=inertia, target_order=round(1.1 * best, 2))
    ab['l'] = 0.154 - R                      # R + l on the plate; l does not matter here
    with pytest.raises(ConfigError, match=r'cannot reach target_order') as err:
        build_config(raw)
    quoted = float(re.search(r'= (\d+\.\d+) for any l', str(err.value)).group(1))
    assert quoted == pytest.approx(best, abs=1e-3)


def test_missed_tuning_of_a_bifilar_pendulum():
    raw = edit(base_raw(), ('absorbers', 0, 'l'), 0.035)
    with pytest.raises(ConfigError, match=r'tuning order 1\.78\d+ .* misses target_order 2'):
        build_config(raw)


def test_disconnected_chain():
    raw = base_raw()
    raw['couplings'] = [c for c in raw['couplings'] if c['between'] != ['input_shaft', 'vehicle']]
    with pytest.raises(ConfigError, match=r'not connected; separate groups: .*; vehicle'):
        build_config(raw)


def test_unknown_inertia_name():
    raw = edit(base_raw(), ('absorbers', 0, 'at'), 'flywheel')
    with pytest.raises(ConfigError, match=r"absorbers\[0\]\.at: 'flywheel' is not an inertia"):
        build_config(raw)


def test_bad_firing_order():
    raw = edit(base_raw(), ('engine', 'firing_order'), [1, 3, 3, 2])
    with pytest.raises(ConfigError, match=r'not a permutation of cylinders 1\.\.4'):
        build_config(raw)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match='config file not found'):
        load_config(str(tmp_path / 'nope.yaml'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('inertias: [\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_config(str(bad))
    child = tmp_path / 'child.yaml'            # a missing base is named with the file naming it
    child.write_text('base: gone.yaml\n')
    with pytest.raises(ConfigError, match=rf'^{re.escape(str(child))}: base: gone\.yaml: no '
                                          rf'such config \({re.escape(str(tmp_path))}/gone'):
        load_config(str(child))


def test_cli_reports_config_errors_without_traceback(tmp_path):
    raw = edit(base_raw(), ('inertias', 8, 'J'), -1)
    path = tmp_path / 'neg.yaml'
    path.write_text(yaml.safe_dump(raw))
    proc = subprocess.run([sys.executable, '-m', 'dmf_cpva_ros.cli', 'simulate', str(path),
                           '--out', str(tmp_path / 'x.npz')], capture_output=True, text=True)
    assert proc.returncode == 2
    assert 'Traceback' not in proc.stderr
    assert 'inertias[8].J: -1.0 kg*m^2 is out of range' in proc.stderr
    assert not (tmp_path / 'x.npz').exists()


def test_an_engine_length_typed_in_mm_is_refused_naming_the_key():
    """bore: 75 (mm meant, m read) used to pass the checks and end as "integration
    diverged ... at t = 0.000250 s", naming no key."""
    raw = read_raw(config_path('driving_bifilar.yaml'))
    raw['engine']['bore'] = 75
    with pytest.raises(ConfigError, match=r'engine\.bore: 75(\.0)? m is out of range; '
                                          r'expected > 0 m and <= 1 m'):
        build_config(raw)

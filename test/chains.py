"""Small chains built in memory for the validation tests."""
from dmf_cpva_ros.config import build_config


def rotor_with_pendulum(J=0.05, R=0.112, l=0.028, m=1.2, I=4.5e-4, Ca=0.0, kind='bifilar',
                        torques=(), body=True, output_rate=20000.0, dt_max=2e-5, **extra):
    absorber = {'type': kind, 'at': 'rotor', 'R': R, 'l': l, 'm': m, 'I': I, 'Ca': Ca,
                'plate_radius': 1.0, **extra}
    if kind == 'simple':
        absorber['include_body_inertia'] = body
    return build_config({
        'name': 'rotor_pendulum',
        'inertias': [{'name': 'rotor', 'J': J}],
        'absorbers': [absorber],
        'torques': list(torques),
        'solver': {'method': 'rk4', 'dt_max': dt_max, 'output_rate': output_rate},
        'roles': {'engine': 'rotor', 'gearbox': 'rotor'},
    })


def uniform_chain(n, J, K, c=0.0):
    return build_config({
        'name': f'uniform_{n}',
        'inertias': [{'name': f'j{k}', 'J': J} for k in range(n)],
        'couplings': [{'type': 'shaft', 'between': [f'j{k}', f'j{k + 1}'], 'K': K, 'c': c}
                      for k in range(n - 1)],
    })


def two_inertia_dmf(J1, J2, K, k_h=0.0, c=0.0):
    return build_config({
        'name': 'dmf_pair',
        'inertias': [{'name': 'primary', 'J': J1}, {'name': 'secondary', 'J': J2}],
        'couplings': [{'type': 'dmf', 'between': ['primary', 'secondary'], 'K1': K, 'c': c,
                       'k_h': k_h, 'A': 1.0, 'b': 25.0, 'g': 25.0, 'n': 1.0}],
    })

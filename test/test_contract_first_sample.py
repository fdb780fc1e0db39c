"""The README's topic table says when a simulated stream's first sample comes: it said 7.5 ms
(steady) or 8.5 ms (idle, run-up), and an independent subscriber of the default chain's idle
profile got 9.5 ms (the measurement chain's first speed needs its first tooth edges, so the
time depends on the speed and the wheels).  The numbers the README gives are those of the
default chain, computed here as powertrain_sim does (no node, no DDS); at 300 rpm, where the
README said 13.5 ms, the default chain's primary turns backwards before the first batch goes
out (the node ends naming it), so the README gives 400 rpm and the idle chains' 300 rpm."""
import os

import pytest

from dmf_cpva_ros.config import load_config
from dmf_cpva_ros.live import LiveSimulator
from dmf_cpva_ros.measure.pickup import WheelSpec
from dmf_cpva_ros.nodes.common import default_config
from dmf_cpva_ros.nodes.powertrain_sim import PARAMETERS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def first_sample_ms(profile, rpm, config=None):
    wheels = (WheelSpec(teeth=PARAMETERS['teeth_primary'][0], clock_hz=PARAMETERS['clock_hz'][0],
                        seed=1),
              WheelSpec(teeth=PARAMETERS['teeth_gearbox'][0], clock_hz=PARAMETERS['clock_hz'][0],
                        seed=2))
    sim = LiveSimulator(load_config(default_config(config or 'driving_bifilar.yaml')), profile,
                        rpm=rpm, duration=0.5,
                        wheels=wheels, chunk=0.25)
    return round(float(sim.next_batches(PARAMETERS['batch'][0])[0].t[0]) * 1e3, 3)


def speeds_row():
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as fh:
        return next(ln for ln in fh if ln.startswith('| `/dmf/speeds`'))


@pytest.mark.parametrize('profile,rpm,config,text', [
    ('steady', 2000.0, None, '7.5 ms steady at 2000 rpm'),
    ('runup', 2000.0, None, '8.5 ms run-up'),
    ('idle', 2000.0, None, '9.5 ms idle'),
    ('steady', 400.0, None, '12 ms at 400 rpm'),
    ('steady', 300.0, 'idle_dmf.yaml', 'the idle chains run there: 11.5 ms'),
    ('steady', 300.0, 'idle_bifilar.yaml', 'the idle chains run there: 11.5 ms')])
def test_the_readme_gives_the_default_chains_first_sample(profile, rpm, config, text):
    row = speeds_row()
    assert text in row, row
    assert f'{first_sample_ms(profile, rpm, config):g} ms' in text

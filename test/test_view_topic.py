"""`dmf-cpva view --topic`: one car of a bag of several, as `track` and `replay` take it (the
refusal of a two-car bag named `--topic`, which view did not have)."""
import subprocess

import numpy as np
import pytest

from dmf_cpva_ros import pipeline
from dmf_cpva_ros import topics as tp
from dmf_cpva_ros.bag.writer import BagWriter
from dmf_cpva_ros.dashboard.feed import Feeder
from dmf_cpva_ros.dashboard.state import State
from dmf_cpva_ros.dashboard.view import replay_into
from dmf_cpva_ros.errors import DmfCpvaError

SPEED = {'car1': 110.0, 'car2': 150.0}            # [rad/s]: 1050 and 1432 rpm


@pytest.fixture
def two_cars(tmp_path):
    path = str(tmp_path / 'two_cars')
    with BagWriter(path) as w:
        for car in SPEED:
            w.add_topic(f'/{car}/dmf/speeds', tp.FLOAT_ARRAY)
        for k in range(40):
            t = (k * 100 + np.arange(100)) / 2000.0
            for j, (car, w0) in enumerate(SPEED.items()):
                w.write(f'/{car}/dmf/speeds', tp.pack_speeds(
                    t, np.full(100, w0), np.full(100, w0), np.zeros(100, int),
                    np.zeros(100, int)), int(t[-1] * 1e9) + j)
    return path


@pytest.mark.parametrize('car', ['car1', 'car2'])
def test_view_shows_the_car_its_topic_names(two_cars, car):
    state = State(orders=(2.0,))
    replay_into(state, Feeder(state, threaded=False), two_cars, rate=0.0,
                topic=f'/{car}/dmf/speeds')
    rpm = np.array([row[1] for run in state.runs for row in run.est])
    assert len(rpm) > 10
    np.testing.assert_allclose(rpm, SPEED[car] * 30 / np.pi, rtol=1e-6)


def test_a_bag_of_two_cars_without_topic_or_with_a_wrong_one_is_refused(two_cars):
    state = State(orders=(2.0,))
    with pytest.raises(DmfCpvaError, match='2 namespaced /dmf/speeds topics'):
        replay_into(state, Feeder(state, threaded=False), two_cars, rate=0.0)
    res = subprocess.run(pipeline.executable('dmf-cpva') + [
        'view', two_cars, '--all', '--port', '0', '--topic', '/car3/dmf/speeds'],
        capture_output=True, text=True, timeout=120)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and 'serving' not in res.stdout, res.stderr
    assert '--topic /car3/dmf/speeds: not in' in lines[0] and '/car2/dmf/speeds' in lines[0]

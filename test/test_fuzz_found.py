"""Bad input a seeded fuzzer found to end in a traceback, a hang or a crash: each is now one
line naming what is wrong and a non-zero exit."""
import os

import pytest

from dmf_cpva_ros import cli

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config')


def _one_error(capsys, argv):
    code = cli.main(argv)
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert code == 2 and 'Traceback' not in out.err, (argv, code, out.err)
    assert len(lines) == 1 and lines[0].startswith('dmf-cpva: error: '), out.err
    return lines[0]


@pytest.mark.parametrize('firing', ['[1, 3, null, 2]', "[1, 3, '4', 2]", '[1, [3], 4, 2]',
                                    '[1, 3, 4.5, 2]', '[true, 3, 4, 2]'])
def test_a_firing_order_entry_that_is_no_integer_is_named(firing, tmp_path, capsys):
    """`firing_order: [1, 3, null, 2]` was "TypeError: '<' not supported between instances of
    'NoneType' and 'int'" out of sorted(), a traceback."""
    text = open(os.path.join(CONFIG, 'idle_dmf.yaml')).read()
    assert 'firing_order: [1, 3, 4, 2]' in text
    path = tmp_path / 'chain.yaml'
    path.write_text(text.replace('firing_order: [1, 3, 4, 2]', f'firing_order: {firing}'))
    line = _one_error(capsys, ['modal', str(path)])
    assert 'engine.firing_order' in line and 'permutation of cylinders 1..4' in line

"""dmf-cpva --help and every sub-command's --help, read as a new user reads them."""
import argparse
import re

import pytest

from dmf_cpva_ros import cli


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def _commands():
    top = cli.build_parser()
    out = []
    for name, sub in _subparsers(top).items():
        out.append((name, sub))
        out += [(f'{name} {n}', s) for n, s in _subparsers(sub).items()]
    return top, out


def test_top_help_names_no_command_that_does_not_exist(capsys):
    """The description listed 'bags' (the command is 'bag') and left out vehicle-tests and
    replay; every command the help names must be one that runs."""
    top, commands = _commands()
    with pytest.raises(SystemExit):
        top.parse_args(['--help'])
    text = capsys.readouterr().out
    names = set(_subparsers(top))
    listed = re.findall(r'\(([a-z, -]+)\)', top.description or '')     # "(simulate, ...)"
    for group in listed:
        for word in group.replace(' ', '').split(','):
            assert word in names, f'the description names {word!r}; commands: {names}'
    for name in names:
        assert name in text


@pytest.mark.parametrize('name', [n for n, _ in _commands()[1]])
def test_every_argument_says_what_it_is_and_shows_its_default(name):
    """Every positional and option has a help text, and an option with a default shows it
    (a default of 0 or 0.0 was hidden: it compares equal to False)."""
    sub = dict(_commands()[1])[name]
    for action in sub._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        assert action.help, f'dmf-cpva {name}: {action.dest} has no help text'
        if action.option_strings and action.default not in (None, False, True) and \
                action.default is not argparse.SUPPRESS:
            shown = sub.formatter_class(name)._get_help_string(action)
            assert 'default' in shown, f'dmf-cpva {name} {action.option_strings[0]}: {shown}'


def test_a_missing_sub_command_names_the_choices(capsys):
    for argv, expect in ((['bag'], '{info,repair}'), ([], 'COMMAND')):
        with pytest.raises(SystemExit) as exit_:
            cli.main(argv)
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert f'the following arguments are required: {expect}' in err, err
        assert 'bag_command' not in err


def test_track_calibration_names_what_writes_the_pitches():
    """track --calibration said 'from calibrate': dmf-cpva calibrate fits the chains and
    writes no tooth pitches; measure.tacho.calibrate_pitches computes them."""
    text = dict(_commands()[1])['track'].format_help()
    flat = ' '.join(text.split())
    assert 'from calibrate' not in flat and 'measure.tacho.calibrate_pitches' in flat, flat


@pytest.mark.parametrize('name', [n for n, s in _commands()[1]
                                  if any('--out' in a.option_strings for a in s._actions)])
def test_every_out_option_takes_the_short_o(name):
    """`track RUN.mf4 -o o2.csv` was refused ('the following arguments are required:
    --out'): every command writing somewhere takes -o for its --out, as tools do."""
    sub = dict(_commands()[1])[name]
    out = next(a for a in sub._actions if '--out' in a.option_strings)
    assert out.option_strings == ['-o', '--out'], out.option_strings
    others = [s for a in sub._actions if a is not out for s in a.option_strings]
    assert '-o' not in others

"""Hostile config files and command lines: one line naming the file and the key, a nonzero exit.

Nothing is written that looks like a result.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from uaman_config.config import ALIAS_LIMIT, MESSAGE_LIMIT, ConfigError, load_config
from uaman_tools.cli import main

CONFIG = Path(__file__).resolve().parent.parent / 'config'


def _edit(name: str, old: str, new: str) -> str:
    text = (CONFIG / name).read_text()
    assert old in text
    return text.replace(old, new)


def _bomb(levels: int) -> str:
    """Return a config whose gain is 9^levels numbers through YAML aliases.

    A refusal would quote it whole (7 levels: 4.8 million numbers, a message
    of tens of MB).
    """
    value = '&a0 [' + ', '.join(['1.0'] * 9) + ']'
    for i in range(1, levels):
        value = f'&a{i} [{value}, ' + ', '.join([f'*a{i - 1}'] * 8) + ']'
    return _edit('acrobot.yaml', 'gamma: 30.0', f'gamma: {value}')


CASES = {
    # name: (file text or bytes, what the one line must name besides the file)
    'gain-with-400-digits': (_edit('acrobot.yaml', 'gamma: 30.0', 'gamma: ' + '9' * 400), 'gamma'),
    'no-waypoints-no-times': (_edit('planar.yaml', 'times: [0.0, 5.0, 10.0]', 'times: []').replace(
        'waypoints: [-0.5235987755982988, 0.5235987755982988, 0.0, 0.0, 0.0, 1.5707963267948966]',
        'waypoints: []'), 'times'),
    'negative-times': (_edit('planar.yaml', 'times: [0.0, 5.0, 10.0]', 'times: [-10.0, -5.0, 0.0]'),
                       'times'),
    'times-going-back': (_edit('planar.yaml', 'times: [0.0, 5.0, 10.0]', 'times: [0.0, -5.0, 10.0]'),
                         'times'),
    'alias-bomb': (_bomb(7), 'alias'),
    'aliases-under-the-bound-in-a-gain': (_bomb(3), 'gamma'),  # 729 numbers: quoted, and cut
    'alias-cycle': ('controller: &c\n  ros__parameters:\n    x: *c\n', 'alias'),
    'binary-file': (bytes(range(256)) * 8, 'binary'),
    'nested-brackets': ('[' * 100_000 + ']' * 100_000, 'nested'),
}


@pytest.mark.parametrize('case', list(CASES))
@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_a_hostile_config_gives_one_line_naming_file_and_key(case, command, tmp_path, capsys):
    """A hostile config gives one line naming file and key."""
    content, key = CASES[case]
    path = tmp_path / f'{case}.yaml'
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    out = tmp_path / 'out'
    argv = [command, str(path), '--out', str(out)] + (['--domain', '1'] if command == 'run' else [])
    assert main(argv) != 0
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err[:2000]
    assert str(path) in lines[0] and key in lines[0].lower(), lines[0]
    assert len(lines[0]) <= MESSAGE_LIMIT + 200
    assert 'Traceback' not in err
    assert not out.exists()  # nothing that looks like a result


@pytest.mark.parametrize('value', ['-1', 'nan', 'inf', '0'])
@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_a_duration_that_is_not_a_positive_time_is_refused(command, value, tmp_path, capsys):
    """A duration that is not a positive time is refused."""
    out = tmp_path / 'out'
    with pytest.raises(SystemExit) as exc:
        main([command, str(CONFIG / 'acrobot.yaml'), '--out', str(out), '--duration', value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f'argument --duration: must be a finite number of seconds > 0, got {value!r}' in err
    assert not out.exists()


@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_a_run_too_large_for_memory_is_refused_with_the_estimate(command, tmp_path, capsys):
    """A run too large for memory is refused with the estimate."""
    # 3600 s at dt = 1e-5: 3.6e8 steps, refused before anything is allocated or written
    out = tmp_path / 'out'
    argv = [command, str(CONFIG / 'acrobot.yaml'), '--out', str(out), '--set', '/**.dt=1e-5',
            '--set', '/**.duration=3600']
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(r'run: duration 3600 s at dt = 1e-05 s is 360000000 steps, about [0-9.]+ GB', err), err
    assert not out.exists()


@pytest.mark.parametrize('text,value', [('1.0e308', 1.0e308), ('1e3', 1000.0), ('-2.5E-3', -2.5e-3),
                                        ('1.0e+2', 100.0)])
def test_yaml_1_2_floats_are_numbers_as_the_nodes_read_them(text, value, tmp_path):
    """YAML 1.2 floats (such as 1e3) are numbers, as the nodes read them."""
    path = tmp_path / 'c.yaml'
    # read as a number: an out-of-range number is refused as a number, not as a string
    path.write_text(_edit('acrobot.yaml', 'eta: 1.0 ', f'eta: {text} '))
    if 0.0 <= value <= 1.0e4:
        assert load_config(path).controller['eta'] == value
    else:
        with pytest.raises(ConfigError, match=r'eta = .* is outside its range'):
            load_config(path)


def test_aliases_under_the_bound_still_work(tmp_path):
    """Aliases under the bound still work."""
    path = tmp_path / 'c.yaml'
    path.write_text('/**:\n  ros__parameters:\n    dt: &dt 0.002\nrun:\n  ros__parameters:\n'
                    '    duration: 2.0\nplant:\n  ros__parameters:\n    initial_velocity: &z [0.0, 0.0]\n'
                    '    friction: *z\n')
    cfg = load_config(path)
    assert cfg.plant['friction'] == [0.0, 0.0] and cfg.plant['dt'] == 0.002
    assert ALIAS_LIMIT >= 1000  # a config of hundreds of values fits


def test_a_config_a_node_refuses_at_start_fails_the_run_before_any_node_starts(tmp_path, capsys):
    """A config a node refuses at start fails the run before any node starts."""
    # the acrobot with class-II transfers: load_config takes it, the trajectory node cannot build it
    path = tmp_path / 'c.yaml'
    path.write_text('/**:\n  ros__parameters:\n    model: acrobot\ntrajectory:\n  ros__parameters:\n'
                    '    kind: transfers\n')
    out = tmp_path / 'out'
    assert main(['run', str(path), '--out', str(out), '--domain', '1', '--duration', '1']) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f'uaman run: error: {path}: the trajectory node would refuse it at start: '
                   'class-II transfers are defined for the planar model')
    assert not out.exists()  # no node was started, no log, no params

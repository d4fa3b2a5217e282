"""Hostile config files and command lines: one line naming the file and the key, a nonzero exit.

Nothing is written that looks like a result.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from uaman_config.config import ALIAS_LIMIT, MESSAGE_LIMIT, ConfigError, load_config
from uaman_config.files import MAX_FILE_BYTES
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


# -- issue 24: files that are not configs, odd output paths, options checked first -------------------

def _refused_in_one_line(capsys, argv, *, names: str) -> str:
    """Run uaman; assert exit 2 and one line on stderr (no traceback) that holds ``names``."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in err, err[-2000:]
    assert names in lines[0], lines[0]
    return lines[0]


class _Timeout(Exception):
    pass


def _with_alarm(seconds: float, fn):
    """Call fn, failing it (instead of hanging the suite) when it blocks for ``seconds`` (a FIFO)."""
    import signal

    def on_alarm(signum, frame):
        raise _Timeout(f'blocked for {seconds} s')
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        return fn()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _not_a_file(kind: str, tmp_path: Path) -> tuple[Path, str]:
    import os

    if kind == 'fifo':
        path = tmp_path / 'c.yaml'
        os.mkfifo(path)
        return path, 'it is a FIFO'
    if kind == 'device':
        return Path('/dev/zero'), 'it is a device'
    if kind == 'directory':
        return CONFIG, 'it is a directory'
    path = tmp_path / 'big.yaml'  # a valid YAML comment, 1 MB and 1 byte
    path.write_text('#' * (MAX_FILE_BYTES) + '\n')
    return path, 'more than a'


STUDY = CONFIG / 'study_acrobot.yaml'


def _argv(command: str, path: Path, out: Path) -> list[str]:
    return {'simulate': ['simulate', str(path), '--out', str(out)],
            'run': ['run', str(path), '--out', str(out), '--domain', '215'],
            'analyze': ['analyze', str(CONFIG), '--config', str(path), '--out', str(out), '--quiet'],
            'study': ['study', str(path), '--out', str(out)],
            'basin': ['basin', str(path), '--out', str(out)]}[command]


@pytest.mark.parametrize('command', ['simulate', 'run', 'analyze', 'study', 'basin'])
@pytest.mark.parametrize('kind', ['fifo', 'device', 'directory', 'over-1-MB'])
def test_a_config_that_is_not_a_regular_small_file_is_refused_before_it_is_read(
        kind, command, tmp_path, capsys):
    """A config that is not a regular small file is refused before it is read."""
    # before: a FIFO blocked for ever, /dev/zero grew the process to 24 GB, a directory: a traceback
    path, says = _not_a_file(kind, tmp_path)
    out = tmp_path / 'out'
    line = _with_alarm(20.0, lambda: _refused_in_one_line(capsys, _argv(command, path, out), names=str(path)))
    assert says in line
    assert not out.exists()


def test_a_study_whose_base_config_is_a_fifo_is_refused(tmp_path, capsys):
    """A study whose base config is a FIFO is refused."""
    import os

    os.mkfifo(tmp_path / 'base.yaml')
    study = tmp_path / 'study.yaml'
    study.write_text('base: base.yaml\nlaws: {paper: {}}\n')
    line = _with_alarm(20.0, lambda: _refused_in_one_line(
        capsys, ['study', str(study), '--out', str(tmp_path / 'out')], names=str(study)))
    assert 'it is a FIFO' in line


@pytest.mark.parametrize('command', ['simulate', 'run', 'analyze'])
def test_a_nul_byte_in_a_config_is_refused_naming_its_line(command, tmp_path, capsys):
    """A nul byte in a config is refused naming its line."""
    path = tmp_path / 'c.yaml'
    path.write_text(_edit('acrobot.yaml', 'eta: 1.0 ', 'eta: 1.0\0 '))
    out = tmp_path / 'out'
    line = _refused_in_one_line(capsys, _argv(command, path, out), names=str(path))
    assert 'holds a NUL byte (line' in line
    assert not out.exists()


@pytest.mark.parametrize('command', ['study', 'basin'])
def test_a_binary_study_names_its_file(command, tmp_path, capsys):
    """A binary study names its file."""
    path = tmp_path / 'binary.bin'
    path.write_bytes(bytes(range(128, 256)) * 4)
    line = _refused_in_one_line(capsys, _argv(command, path, tmp_path / 'out'), names=str(path))
    assert 'not UTF-8 text (byte 0 is 0x80' in line


@pytest.mark.parametrize('text', ['', '# only a comment\n'])
@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_an_empty_config_is_refused_and_an_explicit_empty_mapping_runs_on_the_defaults(
        command, text, tmp_path, capsys):
    """An empty config is refused and an explicit empty mapping runs on the defaults."""
    path = tmp_path / 'empty.yaml'
    path.write_text(text)
    out = tmp_path / 'out'
    line = _refused_in_one_line(capsys, _argv(command, path, out), names=str(path))
    assert 'the config is empty' in line and 'write {} in it' in line
    assert not out.exists()
    path.write_text('{}\n')
    assert load_config(path).controller['law'] == 'paper'  # the defaults, asked for


@pytest.mark.parametrize('key,value,bound', [('initial_velocity', '[1e300, 0.0]', 'velocity_bound'),
                                             ('initial_position', '[0.5, 100.0]', 'position_bound')])
def test_an_initial_state_outside_the_plants_bounds_is_refused(key, value, bound, tmp_path, capsys):
    """An initial state outside the plants bounds is refused."""
    out = tmp_path / 'out'
    line = _refused_in_one_line(capsys, ['simulate', str(CONFIG / 'acrobot.yaml'), '--out', str(out),
                                         '--set', f'plant.{key}={value}'], names=f'lies outside {bound}')
    assert key in line
    assert not out.exists()
    # with the bound off (0) the same state is taken
    cfg = load_config(CONFIG / 'acrobot.yaml', [f'plant.{key}={value}', f'plant.{bound}=0.0'])
    assert cfg.plant[key][0 if key == 'initial_velocity' else 1] in (1e300, 100.0)


@pytest.mark.parametrize('command', ['simulate', 'run'])
def test_a_duration_shorter_than_one_plant_step_is_refused(command, tmp_path, capsys):
    """A duration shorter than one plant step is refused."""
    out = tmp_path / 'out'
    argv = _argv(command, CONFIG / 'acrobot.yaml', out) + ['--duration', '1e-9']
    _refused_in_one_line(capsys, argv,
                         names='duration 1e-09 s is shorter than one plant step (dt = 0.001 s)')
    assert not out.exists()


def _tmpfs(path: Path, *, size: str, read_only: bool = False) -> Path:
    """Mount a tmpfs at ``path`` (root only; the test is skipped with the reason where refused)."""
    import subprocess

    path.mkdir(parents=True, exist_ok=True)
    opts = f'size={size}' + (',ro' if read_only else '')
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', opts, 'tmpfs', str(path)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs here ({done.stderr.strip() or done.returncode}): '
                    'the read-only and disk-full cases need one')
    return path


@pytest.fixture
def mounts():
    """Mount tmpfs file systems for a test (a size, read-only or not), unmounted after it."""
    import subprocess

    made = []

    def mount(path, **kw):
        made.append(_tmpfs(path, **kw))
        return path
    yield mount
    for path in reversed(made):
        subprocess.run(['umount', '-l', str(path)], capture_output=True)


def _bag_for_analyze(tmp_path: Path) -> Path:
    from test_bag import write_offline_bag
    from uaman_studies.simulate import simulate

    cfg = load_config(CONFIG / 'acrobot.yaml')
    return write_offline_bag(tmp_path / 'bag', cfg, simulate(cfg, duration=0.2))


@pytest.mark.parametrize('where,says', [('below-a-file', 'a part of the path is not a directory (ENOTDIR)'),
                                        ('a-file', 'it is a file, not a directory'),
                                        ('proc-self', '/proc/self: cannot write there'),
                                        ('read-only', 'read-only file system (EROFS)')])
@pytest.mark.parametrize('command', ['simulate', 'run', 'analyze'])
def test_an_output_directory_that_cannot_be_written_is_refused_naming_the_cause(
        command, where, says, tmp_path, capsys, mounts):
    """An output directory that cannot be written is refused naming the cause."""
    (tmp_path / 'file').write_text('x')
    out = {'below-a-file': tmp_path / 'file' / 'out', 'a-file': tmp_path / 'file',
           'proc-self': Path('/proc/self'), 'read-only': tmp_path / 'ro' / 'out'}[where]
    if where == 'read-only':
        mounts(tmp_path / 'ro', size='1m', read_only=True)
    if command == 'analyze':
        argv = ['analyze', str(_bag_for_analyze(tmp_path)), '--out', str(out), '--quiet']
    else:
        argv = _argv(command, CONFIG / 'acrobot.yaml', out) + ['--duration', '0.2']
    _refused_in_one_line(capsys, argv, names=says)
    assert (tmp_path / 'file').read_text() == 'x'


def test_simulate_into_a_full_disk_says_enospc_in_one_line(tmp_path, capsys, mounts):
    """Simulate into a full disk says enospc in one line."""
    full = mounts(tmp_path / 'full', size='64k')
    line = _refused_in_one_line(capsys, ['simulate', str(CONFIG / 'acrobot.yaml'), '--out', str(full / 'out'),
                                         '--duration', '1'], names='no space left on the device (ENOSPC)')
    assert f"{full / 'out'}" in line and 'free some space' in line


def test_a_run_directory_that_exists_is_never_written_into(tmp_path, capsys):
    """A run directory that exists is never written into."""
    old = tmp_path / 'old'
    old.mkdir()
    for name, text in (('run.json', '{"ok": true}'), ('plant.log', 'old log'), ('params.yaml', 'old: 1')):
        (old / name).write_text(text)
    argv = ['run', str(CONFIG / 'acrobot.yaml'), '--out', str(old), '--bag', str(tmp_path / 'elsewhere'),
            '--domain', '215', '--duration', '0.2']
    _refused_in_one_line(capsys, argv, names=f'--out {old} holds a run already')
    assert {p.name: p.read_text() for p in old.iterdir()} == {
        'run.json': '{"ok": true}', 'plant.log': 'old log', 'params.yaml': 'old: 1'}
    assert not (tmp_path / 'elsewhere').exists()


ANIMATION_OPTIONS = [(['--animate', 'x.png'], 'x.png: write a .gif or an .mp4 file'),
                     (['--animate', '--hold', '1e9'], 'argument --hold: must be 0 to 600 s'),
                     (['--animate', '--fps', '-1'], 'argument --fps: must be a finite number > 0'),
                     (['--animate', '--fps', 'nan'], 'argument --fps: must be a finite number > 0'),
                     (['--animate', '--lengths', '1', '0'], 'argument --lengths: must be')]


@pytest.mark.parametrize('option,says', ANIMATION_OPTIONS)
def test_animation_options_are_refused_before_anything_is_written(option, says, tmp_path, capsys):
    """Animation options are refused before anything is written."""
    out = tmp_path / 'out'
    argv = ['simulate', str(CONFIG / 'acrobot.yaml'), '--out', str(out), '--duration', '0.2'] + option
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert says in err and 'Traceback' not in err, err
    assert not out.exists()


BASIN_OPTIONS = [(['--grid', '100000'], 'argument --grid: must be 2 to 1001 points'),
                 (['--grid', '2', '3', '4'], '--grid: give one value for both axes or two'),
                 (['--span', '0.1', '0.2', '0.3'], '--span: give one value'),
                 (['--span', 'nan'], 'argument --span: must be a finite half-width'),
                 (['--duration', 'nan'], 'argument --duration: must be a finite number')]


@pytest.mark.parametrize('option,says', BASIN_OPTIONS)
def test_basin_options_are_refused_up_front(option, says, tmp_path, capsys):
    """Basin options are refused up front."""
    out = tmp_path / 'out'
    try:
        code = main(['basin', str(CONFIG / 'acrobot.yaml'), '--out', str(out)] + option)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert says in err and 'Traceback' not in err and 'NaN to integer' not in err, err
    assert not out.exists()


@pytest.mark.nodes
def test_a_run_on_a_full_disk_names_enospc_and_still_writes_run_json(tmp_path, capsys, mounts, domain):
    """A run on a full disk names enospc and still writes run JSON."""
    # a 2 s lockstep run records about 0.4 MB: the 256 kB file system fills during the run
    import json

    full = mounts(tmp_path / 'full', size='256k')
    out = full / 'run'
    code = main(['run', str(CONFIG / 'acrobot_tvlqr.yaml'), '--out', str(out), '--duration', '2',
                 '--domain', str(domain)])
    printed = capsys.readouterr()
    assert code == 1 and 'Traceback' not in printed.err, printed.err
    assert 'Expecting value' not in printed.err  # (was the whole message)
    doc = json.loads((out / 'run.json').read_text())  # over the placeholder reserved at the start
    assert doc['ok'] is False and 'recorder' in doc['failed']
    assert any('(ENOSPC' in m for m in doc['messages']), doc['messages']
    assert 'run FAILED' in printed.out and 'ENOSPC' in printed.out
    assert 'Traceback' not in (out / 'recorder.log').read_text()


@pytest.mark.nodes
@pytest.mark.parametrize('module', ['uaman_ros.plant_node', 'uaman_ros.recorder_node'])
def test_a_nodes_parameter_file_that_is_a_fifo_is_refused(module, tmp_path, domain):
    """A nodes parameter file that is a FIFO is refused."""
    # before: the node blocked in open() for ever (rcl would then block too)
    import os
    import subprocess
    import sys

    fifo = tmp_path / 'params.yaml'
    os.mkfifo(fifo)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    res = subprocess.run([sys.executable, '-m', module, '--ros-args', '--params-file', str(fifo)],
                         env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert f'{fifo}: not a parameter file: it is a FIFO (named pipe)' in res.stderr
    assert 'Traceback' not in res.stderr


@pytest.mark.parametrize('where,says', [('below-a-file', '(ENOTDIR)'), ('read-only', '(EROFS)')])
@pytest.mark.parametrize('command', ['study', 'basin', 'animate'])
def test_study_basin_and_animate_name_the_cause_of_an_unwritable_output(command, where, says, tmp_path,
                                                                        capsys, mounts):
    """Study basin and animate name the cause of an unwritable output."""
    (tmp_path / 'file').write_text('x')
    base = (tmp_path / 'file' if where == 'below-a-file'
            else mounts(tmp_path / 'ro', size='1m', read_only=True))
    argv = {'study': ['study', str(STUDY), '--out', str(base / 'out')],
            'basin': ['basin', str(CONFIG / 'acrobot.yaml'), '--out', str(base / 'out'), '--grid', '3'],
            'animate': ['animate', str(_bag_for_analyze(tmp_path)), '--out', str(base / 'out' / 'a.gif')]}
    _refused_in_one_line(capsys, argv[command], names=says)

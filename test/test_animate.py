"""Animations: frame timing, GIF files of offline runs and of recorded bags, refusals."""

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from uaman_bags.animate import AnimationError, animate, frame_indices, gif_fps, mp4_available, trace_from_bag
from uaman_tools import animate_cli as cli_anim
from uaman_config.config import load_config
from uaman_studies.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.mark.parametrize('fps, expected', [(30.0, 100 / 3), (25.0, 25.0), (20.0, 20.0), (100.0, 50.0),
                                           (10.0, 10.0), (7.0, 100 / 14)])
def test_gif_frame_rate_is_whole_centiseconds(fps, expected):
    """The GIF frame rate is whole centiseconds."""
    assert gif_fps(fps) == pytest.approx(expected)


@pytest.mark.parametrize('duration, fps, speed, n', [
    (1.0, 30.0, 1.0, 31), (1.0, 30.0, 0.5, 61), (1.0, 30.0, 2.0, 16), (0.066, 100 / 3, 0.25, 9),
    (0.0, 30.0, 1.0, 1), (2.0, 25.0, 1.0, 51),
])
def test_frames_downsample_to_the_frame_rate(duration, fps, speed, n):
    """Frames downsample to the frame rate."""
    t = np.arange(int(round(duration / 1e-3)) + 1) * 1e-3
    idx = frame_indices(t, fps=fps, speed=speed)
    assert len(idx) == n
    # frame i shows the latest sample at or before i speed / fps
    want = [int(math.floor(i * speed / fps / 1e-3 + 1e-6)) for i in range(n)]
    assert idx.tolist() == want


@pytest.mark.parametrize('fps, speed', [(0.0, 1.0), (30.0, 0.0), (30.0, -1.0), (math.inf, 1.0)])
def test_frame_timing_refused(fps, speed):
    """A frame rate or speed that is not positive and finite is refused."""
    with pytest.raises(AnimationError, match='positive'):
        frame_indices(np.arange(10) * 1e-3, fps=fps, speed=speed)


@pytest.fixture(scope='module')
def planar_run():
    """Return a planar run on a cheap reference: (config, trace), shared by the module."""
    # the planar arm on a reference cheaper to build than the shipped transfers (shooting)
    cfg = load_config(CONFIG / 'planar.yaml').with_overrides('trajectory', waypoints=[0.0, 0.0, 0.5, 0.0],
                                                             times=[0.0, 1.0])
    return simulate(cfg, duration=0.5), cfg


def _frames(path):
    im = Image.open(path)
    durations = []
    for i in range(im.n_frames):
        im.seek(i)
        durations.append(im.info['duration'])
    return im.n_frames, im.size, durations


def test_gif_of_an_offline_run(tmp_path, planar_run):
    """The GIF of an offline run."""
    trace, cfg = planar_run
    seen = []
    out = animate(trace, model_name='planar', out=tmp_path / 'a' / 'run.gif',
                  progress=lambda i, n: seen.append((i, n)))
    assert out == tmp_path / 'a' / 'run.gif' and out.exists()
    n, size, durations = _frames(out)
    assert n == 17 == len(frame_indices(trace.t, fps=gif_fps(30), speed=1.0))  # 0.5 s at 33.3 fps
    assert size == (384, 288)
    assert set(durations) == {30}                       # ms: 3 cs, so real speed
    assert seen[-1] == (17, 17)
    assert out.stat().st_size < 100_000


def test_slowed_down_diverging_run(tmp_path):
    """Slowed down diverging run."""
    trace = simulate(load_config(CONFIG / 'acrobot.yaml'), duration=1.0)
    assert trace.diverged and trace.t[-1] == pytest.approx(0.066)   # the paper's law at a 1 rad bound
    out = animate(trace, model_name='acrobot', out=tmp_path / 'paper.gif', speed=0.25, fps=30.0, dpi=50)
    n, size, _ = _frames(out)
    assert n == 9 and size == (240, 180)


def test_lengths_title_and_hold_options(tmp_path, planar_run):
    """Lengths title and hold options."""
    trace, _ = planar_run
    out = animate(trace, model_name='planar', out=tmp_path / 'b.gif', fps=10.0, lengths=(0.5, 0.25),
                  title='custom', hold=1.5)
    n, _, durations = _frames(out)
    assert n == 6 and durations == [100] * 5 + [1600]


@pytest.mark.parametrize('kwargs, match', [
    ({'out': 'x.avi'}, r'\.gif or an \.mp4'),
    ({'model_name': 'pendubot'}, 'unknown model'),
    ({'lengths': (1.0, -1.0)}, 'two positive'),
    ({'speed': 0.0}, 'positive'),
    ({'hold': -1.0}, 'hold'),
])
def test_bad_requests_refused(tmp_path, planar_run, kwargs, match):
    """An unknown format, model or bad link lengths are refused, and no file is written."""
    trace, _ = planar_run
    args = {'model_name': 'planar', 'out': 'x.gif', **kwargs}
    args['out'] = tmp_path / args['out']
    with pytest.raises(AnimationError, match=match):
        animate(trace, **args)
    assert not args['out'].exists()


def test_mp4_without_a_writer_suggests_a_gif(tmp_path, planar_run, monkeypatch):
    """The MP4 without a writer suggests a GIF."""
    monkeypatch.setattr('uaman_bags.animate.mp4_available', lambda: False)
    with pytest.raises(AnimationError, match=r'no MP4 writer.*run\.gif'):
        animate(planar_run[0], model_name='planar', out=tmp_path / 'run.mp4')


@pytest.mark.skipif(not mp4_available(), reason='no ffmpeg on this machine')
def test_mp4_with_ffmpeg(tmp_path, planar_run):
    """Where ffmpeg exists, an MP4 of the run is written."""
    out = animate(planar_run[0], model_name='planar', out=tmp_path / 'run.mp4')
    assert out.stat().st_size > 1000


def _simulate_args(argv):
    p = argparse.ArgumentParser()
    cli_anim.add_simulate_arguments(p)
    return p.parse_args(argv)


@pytest.mark.parametrize('argv, name', [(['--animate'], 'out/animation.gif'),
                                        (['--animate', 'x/arm.gif'], 'x/arm.gif'), ([], None)])
def test_simulate_animate_option(tmp_path, planar_run, argv, name, capsys, monkeypatch):
    """``uaman simulate --animate [FILE]`` writes the GIF (default out/animation.gif); without it nothing."""
    monkeypatch.chdir(tmp_path)
    args = _simulate_args(argv + ['--fps', '10'])
    got = cli_anim.animate_simulation(args, planar_run[0], model='planar', out=Path('out'))
    if name is None:
        assert got is None and not list(tmp_path.iterdir())
        return
    assert got == Path(name) and _frames(tmp_path / name)[0] == 6
    assert '6 frames at 10 fps' in capsys.readouterr().out


# -- bags ---------------------------------------------------------------------------

def _animate_args(argv):
    p = argparse.ArgumentParser()
    cli_anim.add_arguments(p)
    return p.parse_args(argv)


def _joint_state(ts, stamp_ns, position, effort=(0.0, 0.0), names=('q_a', 'q_u')):
    """CDR bytes of a sensor_msgs/JointState (rosbags' Jazzy types)."""
    t = ts.types
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    header = t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec),
                                      frame_id='')
    msg = t['sensor_msgs/msg/JointState'](header=header, name=list(names),
                                          position=np.array(position, float), velocity=np.zeros(2),
                                          effort=np.array(effort, float))
    return ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState')


def _write_bag(path, *, states=0, references=0, torques=0, reference_offset_ns=0):
    """Write a bag with rosbags: states, references and torques.

    States k = 0.. (q_a = 0.01 k, effort on q_a 0.01 k), references (q_r =
    the same angles, stamped k dt + reference_offset_ns), torques.
    """
    import uaman_bags as bag
    ts = bag.typestore()
    w = bag.BagWriter(path, flush_period=0.0)
    try:
        if references:
            w.add_topic('/reference', 'sensor_msgs/msg/JointState',
                        offered_qos=[bag.qos(transient_local=True)])
        if states:
            w.add_topic('/state', 'sensor_msgs/msg/JointState', offered_qos=[bag.qos()])
        if torques:
            w.add_topic('/torque', 'std_msgs/msg/Float64', offered_qos=[bag.qos()])
        for k in range(references):
            w.write('/reference', 1000 + k,
                    _joint_state(ts, k * 1_000_000 + reference_offset_ns, (0.01 * k, 0.1)))
        for k in range(states):
            w.write('/state', 10_000 + k,
                    _joint_state(ts, k * 1_000_000, (0.01 * k, 0.1), effort=(0.01 * k, 0.0)))
        for k in range(torques):
            data = ts.serialize_cdr(ts.types['std_msgs/msg/Float64'](data=0.5), 'std_msgs/msg/Float64')
            w.write('/torque', 20_000 + k, data)
    finally:
        w.close()
    return path


def test_gif_of_a_written_bag(tmp_path, capsys):
    """The GIF of a written bag."""
    bag = _write_bag(tmp_path / 'bag', states=301, references=400)
    args = _animate_args([str(bag), '--out', str(tmp_path / 'bag.gif'), '--config',
                          str(CONFIG / 'planar.yaml'), '--speed', '0.5'])
    assert cli_anim.cmd_animate(args) == 0
    n, _, _ = _frames(tmp_path / 'bag.gif')
    assert n == 21   # 0.3 s at 33.3 fps, half speed: floor(0.3 * 33.3 / 0.5) + 1
    assert 'bag.gif: 21 frames' in capsys.readouterr().out
    trace, cfg = trace_from_bag(bag, fallback=load_config(CONFIG / 'planar.yaml'))
    assert cfg.plant['model'] == 'planar' and len(trace.t) == 301
    assert trace.u[:3].tolist() == pytest.approx([0.01, 0.02, 0.03])   # effort of the next state
    assert np.allclose(trace.r[:, 0], trace.x[:, 0])


@pytest.mark.parametrize('topics, match', [
    ({'torques': 5}, 'no /state topic'),
    ({'torques': 5, 'states': 10}, 'no reference messages'),
    ({'references': 10}, 'no /state topic'),
])
def test_bag_without_the_needed_topics_refused(tmp_path, capsys, topics, match):
    """Bag without the needed topics refused."""
    bag = _write_bag(tmp_path / 'bag', **topics)
    args = _animate_args([str(bag), '--out', str(tmp_path / 'x.gif'), '--config',
                          str(CONFIG / 'planar.yaml')])
    assert cli_anim.cmd_animate(args) == 2
    err = capsys.readouterr().err
    assert err.startswith('uaman animate: error:') and match in err
    assert not (tmp_path / 'x.gif').exists()


def test_bag_without_matching_reference_stamps_refused(tmp_path, capsys):
    """Bag without matching reference stamps refused."""
    bag = _write_bag(tmp_path / 'bag', states=5, references=5, reference_offset_ns=2_000_000_000)
    args = _animate_args([str(bag), '--out', str(tmp_path / 'x.gif'), '--config',
                          str(CONFIG / 'planar.yaml')])
    assert cli_anim.cmd_animate(args) == 2
    assert 'no reference sample has the stamp' in capsys.readouterr().err


def test_not_a_bag_refused(tmp_path, capsys):
    """Not a bag refused."""
    args = _animate_args([str(tmp_path / 'nothing'), '--out', str(tmp_path / 'x.gif')])
    assert cli_anim.cmd_animate(args) == 2
    assert 'no such bag' in capsys.readouterr().err


@pytest.mark.nodes
def test_gif_of_a_recorded_lockstep_run(tmp_path, domain, capsys):
    """The GIF of a recorded lockstep run."""
    pytest.importorskip('rclpy')
    from uaman_tools.runner import run

    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    rep = run(cfg, out=tmp_path / 'run', mode='lockstep', duration=0.6, domain=domain, log=lambda *_: None)
    assert rep.ok, rep.messages
    args = _animate_args([str(rep.bag), '--out', str(tmp_path / 'run.gif')])
    assert cli_anim.cmd_animate(args) == 0
    trace, cfg_bag = trace_from_bag(rep.bag)
    assert cfg_bag.plant['model'] == 'acrobot' and trace.t[-1] == pytest.approx(0.6)
    offline = simulate(cfg, duration=0.6)
    assert np.allclose(trace.x, offline.x, atol=1e-12)          # the same run, so the same picture
    n, size, durations = _frames(tmp_path / 'run.gif')
    assert n == 21 and size == (384, 288) and set(durations) == {30}   # floor(0.6 * 33.3) + 1


def test_cli_wiring_if_present(tmp_path):
    """``uaman animate`` is wired into the command: a bag it cannot draw exits 2, not a traceback."""
    from uaman_tools import cli

    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    choices = sub.choices
    if 'animate' not in choices:
        pytest.skip('uaman animate is not wired into uaman_tools/cli.py yet')
    bag = _write_bag(tmp_path / 'bag', states=10)
    assert cli.main(['animate', str(bag), '--out', str(tmp_path / 'x.gif')]) == 2

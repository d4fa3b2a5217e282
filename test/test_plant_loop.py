"""The plant's loop without ROS (uaman_sim.loop), on a driven clock: torques, steps, ticks, resends."""

import math
from pathlib import Path

import numpy as np
import pytest

from uaman_config.config import actuator_from, load_config, loop_from, plant_from, sensor_from
from uaman_sim.rig import Rig
from uaman_studies.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / 'config'
DT = 1e-3
STATS = {'mode', 'steps', 'sim_time_s', 'wall_time_s', 'step_rate_hz', 'real_time_factor', 'late_steps',
         'cpu_percent', 'loop_monotonic_s', 'tick_period_ms', 'torque_age_ms', 'state_to_torque_latency_ms',
         'torques_received', 'unexpected_torques', 'early_torques', 'over_limit_torques', 'first_steps',
         'resent_states', 'late_torques', 'states_published', 'final_state', 'diverged', 'stalled', 'held_by',
         'watchdog', 'gaps', 'saturated_steps'}
"""The loop's statistics (the node adds the torque source, strays, rejections and not_started)."""
IMPERFECT = {'position_noise_std': 1e-3, 'noise_seed': 7, 'velocity_filter': 50.0, 'delay_steps': 2,
             'actuator_torque_limit': 0.5}


def _loop(*, config='acrobot', admit=lambda now: '', **overrides):
    """Return (loop, said, refused): a PlantLoop built from a config's plant section as the node builds it."""
    p = {**load_config(CONFIG / f'{config}.yaml').plant, 'position_bound': 0.0, 'velocity_bound': 0.0,
         **overrides}
    said, refused = [], []
    loop = loop_from(p, say=lambda level, text: said.append((level, text)),
                     refuse=lambda reason, detail: refused.append((reason, detail)),
                     holding=lambda: '; the graph holds a stray', admit=admit)
    return loop, said, refused


def _lockstep(**overrides):
    """Return a started lockstep loop (no extra window, no stall) whose first state went out at 0 s."""
    loop, said, refused = _loop(**{'mode': 'lockstep', 'extra_torque_window': 0.0, 'stall_timeout': 0.0,
                                   **overrides})
    loop.start(0.0)
    loop.state_sent(0.0)
    return loop, said, refused


def _realtime(**overrides):
    """Return a started real-time loop with a 50 ms watchdog whose first state went out at 0 s."""
    loop, said, refused = _loop(**{'mode': 'realtime', 'torque_timeout': 0.05, 'duration': 10.0, **overrides})
    loop.start(0.0)
    loop.state_sent(0.0)
    return loop, said, refused


@pytest.mark.parametrize('config', ['acrobot_tvlqr', 'planar'])
def test_lockstep_states_equal_the_offline_simulation(config):
    """Lockstep states equal uaman simulate's for its torques."""
    offline = simulate(load_config(CONFIG / f'{config}.yaml'), duration=0.5)
    loop, _, _ = _lockstep(config=config, duration=0.5)
    x = [list(loop.rig.state)]
    for k, u in enumerate(offline.u[:-1]):
        assert loop.take(float(u), now=k * DT) == 'step'
        loop.advance(k * DT)
        x.append(list(loop.rig.state))
    assert loop.k == len(offline.u) - 1 == 500 and loop.ended
    assert np.abs(np.array(x) - offline.x).max() <= 1e-12


def test_an_imperfect_rig_steps_as_an_offline_rig():
    """An imperfect rig steps as an offline rig for the same torques."""
    loop, _, _ = _lockstep(config='planar', **IMPERFECT)
    p = {**load_config(CONFIG / 'planar.yaml').plant, **IMPERFECT}
    rig = Rig(plant_from(p), sensor=sensor_from(p), actuator=actuator_from(p))
    for k, u in enumerate(np.random.default_rng(3).uniform(-1.0, 1.0, 300)):
        loop.take(float(u), now=k * DT)
        loop.advance(k * DT)
        rig.step(float(u))
        assert np.abs(np.subtract(loop.rig.measured, rig.measured)).max() <= 1e-12
        assert loop.rig.state == rig.state and loop.rig.applied == rig.applied
    assert loop.saturated_steps == rig.actuator.saturated_steps > 0


def test_a_non_finite_torque_is_refused_keeping_the_old_one():
    """A non-finite torque is refused keeping the old torque."""
    loop, _, refused = _lockstep()
    assert loop.take(0.3, now=0.001) == 'step'
    loop.advance(0.001)
    for bad in (math.nan, math.inf):
        assert loop.take(bad, now=0.002) == ''
    assert [r for r, _ in refused] == ['non_finite', 'non_finite'] and refused[0][1] == 'nan; keeping 0.3'
    assert loop.u == 0.3 and loop.k == 1 and loop.torque_count == 1
    assert loop.first_steps['rejected_torque_non_finite'] == 1


def test_a_torque_for_an_answered_state_is_refused_as_extra():
    """A torque for an answered state is refused as extra."""
    loop, _, refused = _loop(mode='lockstep', extra_torque_window=0.01)
    loop.start(0.0)
    loop.state_sent(0.0)
    assert loop.take(0.1, now=0.001) == 'wait'
    assert loop.take(0.2, now=0.002) == ''
    assert refused == [('extra', '0.2 for the state at step 0, answered already')]
    assert loop.window_over(0) and not loop.window_over(0)  # a timer that fires twice takes one step
    loop.advance(0.011)
    assert loop.k == 1 and loop.rig.applied == 0.1


def test_a_torque_refused_by_the_pin_does_not_drive_the_arm():
    """A torque refused by the pin does not drive the arm."""
    loop, _, refused = _loop(mode='lockstep', extra_torque_window=0.0,
                             admit=lambda now: 'publishers controller, stray' if now > 0.5 else '')
    loop.start(0.0)
    assert loop.take(0.1, now=0.1) == 'step'
    assert loop.take(0.2, now=0.6) == '' and refused == [('unpinned', 'publishers controller, stray')]
    assert loop.u == 0.1


@pytest.mark.parametrize('started', [False, True])
def test_torques_outside_the_run_are_counted_unexpected(*, started):
    """Torques outside the run are counted unexpected, early before its start."""
    loop, _, _ = _loop(mode='lockstep')
    if started:
        loop.start(0.0)
        loop.finish(0.1)
    assert loop.take(0.4, now=0.2) == ''
    assert loop.unexpected_torques == 1 and loop.early_torques == (0 if started else 1)
    assert ('early' in loop.first_steps) is not started and loop.u == 0.0 and loop.k == 0


def test_a_torque_over_the_limit_is_counted_and_saturated():
    """A torque over the limit is counted and saturated."""
    loop, said, _ = _lockstep(actuator_torque_limit=0.25)
    for k, u in enumerate((0.1, 1.0, -3.0)):
        loop.take(u, now=k * DT)
        loop.advance(k * DT)
    assert loop.over_limit_torques == 2 and loop.saturated_steps == 2 and loop.rig.applied == -0.25
    assert [t for level, t in said if 'saturated' in t] == [
        'torque saturated at t = 0.001 s: +0.25 N m applied (actuator_torque_limit); 1 steps so far']
    assert loop.warning() == 'torque saturated at +-0.25 N m in 2 steps' and loop.warning() == ''


def test_a_state_is_resent_after_the_resend_time_and_the_run_stalls():
    """A state is resent at LOCKSTEP_RESEND and the run stalls at stall_timeout."""
    loop, said, _ = _lockstep(stall_timeout=5.0)
    loop.take(0.0, now=0.1)
    loop.advance(0.1)
    loop.state_sent(0.1)
    assert [loop.check_progress(t) for t in (1.0, 2.09, 2.11, 2.5, 4.1, 4.12)] == [
        '', '', 'resend', '', '', 'resend']
    assert loop.resent_states == 2 and loop.stats(4.2)['states_published'] == 4
    assert said[-1] == ('warn', 'no torque for the state at step 1 for 4 s; sending it again'
                        '; the graph holds a stray')
    assert loop.check_progress(5.09) == '' and loop.check_progress(5.11) == 'stalled' and loop.ended
    assert loop.stalled == {'t': 0.001, 'step': 1, 'reason': 'no torque for the state at step 1 for 5.0 s '
                            '(stall_timeout); the graph holds a stray'}
    assert loop.error() == loop.stalled['reason'] and said[-1][0] == 'error'


def test_a_torque_after_a_resend_answers_the_resent_state():
    """A torque after a resend answers the resent state."""
    loop, _, _ = _lockstep()
    assert loop.check_progress(2.0) == 'resend'
    loop.take(0.0, now=2.25)
    assert list(loop.latencies) == [0.25]


def test_real_time_steps_every_slot_due_and_counts_late_steps():
    """Real time steps every slot due and counts late steps."""
    loop, _, _ = _realtime()
    assert loop.tick(0.0005) == 0 and loop.tick(0.0012) == 1 and loop.tick(0.0049) == 3
    assert loop.k == 4 and loop.late_steps == 2 and loop.gaps == 0
    assert list(loop.ticks) == pytest.approx([0.0007, 0.0037])


def test_a_gap_longer_than_the_torque_timeout_is_counted_with_its_steps():
    """A gap longer than torque_timeout is counted with its steps."""
    loop, said, _ = _realtime()
    loop.tick(0.001)
    assert loop.tick(0.0305) == 29 and loop.gaps == 0  # 28 ms: late steps, no gap
    assert loop.tick(0.2005) == 170 and loop.k == 200
    assert loop.gaps == 1 and loop.gap_steps == 169 and loop.longest_gap == pytest.approx(0.169)
    assert loop.late_steps == 28 + 169 and loop.stats(0.3)['gaps']['steps'] == 169
    assert ('warn', 'the loop stopped for 0.169 s at t = 0.030 s (more than torque_timeout): 169 steps '
            'integrated at once; 1 gaps so far') in said


def test_late_torques_are_counted_in_real_time():
    """Late torques are counted in real time, and reported once a period."""
    loop, said, _ = _realtime()
    loop.state_sent(0.01)
    loop.state_sent(0.02)
    loop.take(0.0, now=0.04)  # 40 ms after its state: in time
    loop.take(0.0, now=0.08)  # 70 ms
    loop.take(0.0, now=0.09)  # 70 ms
    assert loop.late_torques == 2 and loop.latencies.values() == pytest.approx([0.04, 0.07, 0.07])
    assert [t for _, t in said] == ['a torque arrived 70 ms after its state (torque_timeout 50 ms); '
                                    '1 late so far']
    assert loop.warning() == '2 torques arrived more than 0.05 s after their state'


def test_the_watchdog_trips_and_a_resumed_torque_answers_the_newest_state():
    """The watchdog trips without torques, and a resumed torque answers the newest state."""
    loop, said, _ = _realtime(safe_torque=0.125)
    loop.take(0.5, now=0.0005)
    loop.tick(0.001)
    for k in range(2, 60):  # the controller silent: the watchdog trips at a torque age over 50 ms
        loop.state_sent((k + 0.1) * DT)
        loop.tick((k + 0.1) * DT)
    assert loop.watchdog.tripped and loop.rig.applied == 0.125 and loop.first_steps['watchdog'] == 51
    assert loop.held_by == 'the graph holds a stray' and said[0][1].endswith('N m; the graph holds a stray')
    loop.take(-0.5, now=0.0595)  # the controller is back
    assert list(loop.latencies) == [0.0005, pytest.approx(0.0004)]  # not the oldest unanswered state's 57 ms
    loop.tick(0.0601)
    assert not loop.watchdog.tripped and loop.rig.applied == -0.5 and said[-1] == (
        'info', 'torque resumed at t = 0.059 s')


def test_the_run_ends_at_its_duration_and_when_it_diverges():
    """The run ends at its duration, and when it diverges."""
    loop, _, _ = _realtime(duration=0.01)
    assert loop.tick(1.0) == 10 and loop.ended and loop.tick(2.0) == 0
    loop, said, _ = _lockstep(velocity_bound=0.2, duration=10.0)
    k = 0
    while not loop.advance(k * DT):  # free fall from the config's initial state
        k += 1
    assert loop.diverged['step'] == loop.k < 200 and "|q'| > 0.2 rad/s" in loop.error()
    assert said[-1][0] == 'error' and said[-1][1].startswith(f'diverged at t = {loop.k * DT:.3f} s')


def test_the_statistics_are_consistent():
    """The statistics are consistent: steps, simulated and wall time, counts."""
    loop, said, _ = _lockstep(duration=0.02)
    for k in range(20):  # each torque 5 ms after its state
        loop.take(0.0, now=0.01 * k + 0.005)
        loop.advance(0.01 * (k + 1))
        loop.state_sent(0.01 * (k + 1))
    assert loop.finish(0.2, cpu=0.05) and not loop.finish(0.3)
    assert said[-1] == ('info', 'run complete: 20 steps, t = 0.020 s')
    s = loop.stats(5.0, cpu=9.0)  # after the end: its wall and CPU time stay
    assert s['steps'] == 20 and s['sim_time_s'] == pytest.approx(0.02) and s['wall_time_s'] == 0.2
    assert s['real_time_factor'] == pytest.approx(0.1) and s['cpu_percent'] == pytest.approx(25.0)
    assert s['loop_monotonic_s'] == [0.0, 0.2] and s['torques_received'] == 20 and s['states_published'] == 21
    assert s['state_to_torque_latency_ms']['max'] == pytest.approx(5.0)
    assert s['watchdog'] == {'timeout_s': 0.0, 'trips': 0, 'steps': 0}
    assert set(s) == STATS and loop.values()['steps'] == 20 and loop.values()['torques'] == 20

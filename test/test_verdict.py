"""The run's verdict from the plant's statistics (uaman_tools.verdict.check_steps), without ROS."""

from pathlib import Path

import pytest

from uaman_tools.verdict import PACE_LATE, RunReport, check_steps


def _judge(**stats):
    rep = RunReport(ok=False, out=Path('.'), mode=stats.get('mode', 'realtime'))
    rep.stats = {'mode': 'realtime', 'steps': 3000, 'late_steps': 0, 'late_torques': 0,
                 'gaps': {'count': 0}, 'diverged': None, 'stalled': None} | stats
    check_steps(rep, expected=3000)
    return rep


def test_a_run_that_made_its_steps_passes():
    """A run that made its steps passes."""
    assert _judge().failed == []


def test_a_run_that_made_fewer_steps_than_planned_fails():
    """A run that made fewer steps than planned fails."""
    rep = _judge(steps=99)
    assert rep.failed == ['plant'] and 'took 99 steps, expected 3000' in rep.messages[0]


DIVERGED = {'t': 0.099, 'step': 99, 'reason': '|q| > 12.5664 rad'}


@pytest.mark.parametrize('why', [{'late_steps': 40}, {'late_torques': 1}, {'gaps': {'count': 1}}])
def test_a_realtime_divergence_after_the_loop_fell_behind_fails(why):
    """A realtime divergence after the loop fell behind fails."""
    # the unexplained pass of test_realtime_run_keeps_pace_with_wall_time: 99 of 3000 steps, ok,
    # as the arm had "diverged" on a starved machine
    rep = _judge(steps=99, diverged=DIVERGED, **why)
    assert rep.failed == ['pace'] and rep.diverged == DIVERGED
    assert any('did not keep pace' in m and '99 of 3000 steps' in m for m in rep.messages)


def test_a_divergence_of_the_law_is_a_result():
    """A divergence of the law is a result."""
    # lockstep: the offline run's own result, however late the wall clock; real time: the loop kept pace
    assert _judge(mode='lockstep', steps=66, late_steps=60, diverged=DIVERGED).failed == []
    assert _judge(steps=99, late_steps=int(PACE_LATE * 99), diverged=DIVERGED).failed == []


def test_the_control_message_names_the_strays_that_held_the_loop():
    """The control message names the strays that held the loop."""
    from uaman_tools.verdict import check_control
    held = "the graph holds 'stray' also publishing on /state (the controller refuses every state ...)"
    for stats, named in (({'held_by': held}, True), ({'held_by': None}, False)):
        rep = RunReport(ok=False, out=Path('.'), mode='realtime')
        rep.stats = {'watchdog': {'trips': 1, 'steps': 200, 'timeout_s': 0.1}, 'gaps': {'count': 0},
                     'rejected': {}} | stats
        check_control(rep, 0.001)
        assert rep.failed == ['control'] and 'not controlled for 0.200 s' in rep.messages[0]
        assert ("'stray' also publishing on /state" in rep.messages[0]) == named

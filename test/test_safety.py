"""Torque watchdog, state bounds and actuator saturation counts (no ROS)."""

import math

import pytest

from uaman_sim.imperfections import Actuator
from uaman_sim.safety import StateBounds, Watchdog


def test_watchdog_trips_applies_the_safe_torque_and_recovers():
    """Watchdog trips applies the safe torque and recovers."""
    w = Watchdog(timeout=0.05, safe_torque=0.1)
    assert w.torque(2.0, None) == (0.1, 'tripped')  # no torque yet
    assert w.torque(2.0, 0.001) == (2.0, 'recovered')
    assert w.torque(2.0, 0.05) == (2.0, '')  # at the timeout: still fresh
    assert w.torque(2.0, 0.051) == (0.1, 'tripped')
    assert w.torque(2.0, 0.2) == (0.1, '')
    assert w.torque(-1.0, 0.0) == (-1.0, 'recovered')
    assert (w.trips, w.tripped_steps) == (2, 3)


def test_watchdog_off():
    """A watchdog with timeout 0 passes every torque and never trips."""
    w = Watchdog(timeout=0.0)
    assert w.torque(1.5, None) == (1.5, '') and w.trips == 0


@pytest.mark.parametrize('kw', [{'timeout': -1.0}, {'timeout': math.nan},
                                {'timeout': 0.1, 'safe_torque': math.inf}])
def test_watchdog_refuses_bad_settings(kw):
    """Watchdog refuses bad settings."""
    with pytest.raises(ValueError):
        Watchdog(**kw)


@pytest.mark.parametrize('x,why', [
    ([0.1, 0.2, 0.0, 0.0], ''),
    ([math.nan, 0.2, 0.0, 0.0], 'not finite'),
    ([0.1, -50.5, 0.0, 0.0], '|q| > 50 rad'),
    ([0.1, 0.2, 0.0, 600.0], "|q'| > 500 rad/s"),
])
def test_state_bounds(x, why):
    """A state that is not finite or beyond the position or velocity bound is named."""
    got = StateBounds(position=50.0, velocity=500.0).violation(x)
    assert (why in got) if why else got == ''


def test_state_bounds_off_still_catch_non_finite():
    """State bounds off still catch non finite."""
    b = StateBounds(position=0.0, velocity=0.0)
    assert b.violation([1e9, 1e9, 1e9, 1e9]) == '' and b.violation([math.inf, 0, 0, 0])


def test_actuator_counts_saturated_steps():
    """Actuator counts saturated steps."""
    a = Actuator(torque_limit=1.0)
    assert [a.apply(u) for u in (0.5, 2.0, -3.0, 1.0)] == [0.5, 1.0, -1.0, 1.0]
    assert a.saturated_steps == 2

"""One control step on the plant side: watchdog -> actuator -> plant -> sensor -> bounds (no ROS).

The plant node and the offline simulator both step a Rig, so a lockstep run
equals the offline run because one piece of code advances both.
"""

from __future__ import annotations

from collections.abc import Sequence

from uaman_sim.imperfections import Actuator, Sensor
from uaman_sim.plant import Plant
from uaman_sim.safety import StateBounds, Watchdog

__all__ = ['Rig']


class Rig:
    """The plant with what stands between it and the controller.

    Args:
        plant: the integrated dynamics (eq. 1).
        sensor: measures the state for the controller (None: the exact state).
        actuator: delays and saturates the commanded torque (None: applied as commanded).
        watchdog: replaces a stale torque by the safe torque (None: off).
        bounds: the state's safety bounds (None: none).

    Attributes:
        k: steps taken.
        applied: torque applied over the last step, after watchdog and actuator (N m).
        measured: the sensor's reading of the state at step k, (q1, q2, q1', q2').
        event: the watchdog's event in the last step: 'tripped', 'recovered' or ''.
        saturated: whether the actuator saturated the torque in the last step.
        violation: why the state left its bounds after the last step ('' while it has not).
    """

    def __init__(self, plant: Plant, *, sensor: Sensor | None = None, actuator: Actuator | None = None,
                 watchdog: Watchdog | None = None, bounds: StateBounds | None = None) -> None:
        self.plant = plant
        self.sensor = sensor
        self.actuator = actuator
        self.watchdog = watchdog
        self.bounds = bounds
        self.k = 0
        self.applied = 0.0
        self.event = ''
        self.saturated = False
        self.violation = ''
        self.measured: Sequence[float] = plant.state
        self.reset()

    @property
    def state(self) -> Sequence[float]:
        """Return the exact state at step k: q1, q2, q1', q2' (rad, rad/s)."""
        return self.plant.state

    def reset(self) -> None:
        """Start the imperfections' memories anew and measure the present state."""
        if self.sensor is not None:
            self.sensor.reset()
        if self.actuator is not None:
            self.actuator.reset()
        self.measure()

    def measure(self) -> Sequence[float]:
        """Return the sensor's reading of the state at step k (the exact state without a sensor)."""
        x = self.plant.state
        self.measured = x if self.sensor is None else self.sensor.measure(x)
        return self.measured

    def step(self, u: float, *, age: float | None = 0.0) -> float:
        """Apply the commanded torque ``u`` (N m), last received ``age`` s ago, for one step.

        Returns the torque applied; afterwards ``measured`` holds the reading at
        step k + 1 and ``violation`` says whether the state left its bounds.
        """
        self.event = ''
        if self.watchdog is not None:
            u, self.event = self.watchdog.torque(u, age)
        if self.actuator is None:
            self.saturated = False
        else:
            before = self.actuator.saturated_steps
            u = self.actuator.apply(u)
            self.saturated = self.actuator.saturated_steps > before
        self.applied = u
        self.plant.step(u)
        self.k += 1
        self.measure()
        if self.bounds is not None:
            self.violation = self.bounds.violation(self.plant.state)
        return u

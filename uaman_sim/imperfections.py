"""Measurement and actuator imperfections of the simulated loop (beyond the paper).

All are off by default; the offline simulator (``uaman_tools.simulate``)
puts a ``Sensor`` between the plant's state and the law and an ``Actuator``
between the law's torque and the plant:

    x_k --Sensor.measure--> x_meas,k --law--> u_k --Actuator.apply--> u_applied,k --plant-->

- Sensor: white Gaussian noise on the measured angles (seeded), and
  velocities estimated by differences of the measured angles through a
  first-order low-pass instead of the exact velocities.
- Actuator: a delay of N control steps (zero torque until the first command
  arrives) and a saturation of the applied torque.

Per-step methods work on plain floats (no numpy), for the 1 kHz loop.
Angles in rad, velocities in rad/s, torques in N m, times in s.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Sequence

__all__ = ['Actuator', 'Sensor']


class Sensor:
    """What the controller measures of the state x = (q1, q2, q1', q2').

    Args:
        dt: control period (s).
        position_noise_std: sigma of N(0, sigma^2) noise added to each angle (rad); 0: none.
        velocity_filter: cut-off f_c of the velocity estimate (Hz); 0: exact velocities.
            The estimate is v_k = v_k-1 + a (d_k - v_k-1) with the difference
            d_k = (q_meas,k - q_meas,k-1) / dt and a = w dt / (1 + w dt), w = 2 pi f_c;
            it starts from the exact initial velocity.
        seed: seed of the noise generator (the same seed gives the same noise).
    """

    def __init__(self, dt: float, *, position_noise_std: float = 0.0, velocity_filter: float = 0.0,
                 seed: int = 0) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be a positive finite step in s, got {dt}')
        if not (math.isfinite(position_noise_std) and position_noise_std >= 0.0):
            raise ValueError(f'position_noise_std must be >= 0 rad, got {position_noise_std}')
        if not (math.isfinite(velocity_filter) and velocity_filter >= 0.0):
            raise ValueError(f'velocity_filter must be a cut-off >= 0 Hz, got {velocity_filter}')
        self.dt = float(dt)
        self.position_noise_std = float(position_noise_std)
        self.velocity_filter = float(velocity_filter)
        self.seed = int(seed)
        w = 2.0 * math.pi * self.velocity_filter * self.dt
        self._a = w / (1.0 + w)
        self.reset()

    @property
    def active(self) -> bool:
        """True when the measurement differs from the exact state."""
        return self.position_noise_std > 0.0 or self.velocity_filter > 0.0

    def reset(self) -> None:
        """Restart the noise sequence and the velocity filter."""
        self._rng = random.Random(self.seed)
        self._prev: tuple[float, float] | None = None
        self._v = (0.0, 0.0)

    def measure(self, x: Sequence[float]) -> tuple[float, float, float, float]:
        """Return the measured state (q1, q2, q1', q2') of the exact state x (call once per step)."""
        sd = self.position_noise_std
        if sd > 0.0:
            gauss = self._rng.gauss
            q1 = x[0] + gauss(0.0, sd)
            q2 = x[1] + gauss(0.0, sd)
        else:
            q1, q2 = x[0], x[1]
        if self.velocity_filter <= 0.0:
            return (q1, q2, x[2], x[3])
        if self._prev is None:
            v1, v2 = x[2], x[3]
        else:
            a, inv = self._a, 1.0 / self.dt
            v1, v2 = self._v
            v1 += a * ((q1 - self._prev[0]) * inv - v1)
            v2 += a * ((q2 - self._prev[1]) * inv - v2)
        self._prev = (q1, q2)
        self._v = (v1, v2)
        return (q1, q2, v1, v2)


class Actuator:
    """What the plant receives of the commanded torque.

    Args:
        delay_steps: the torque commanded at step k is applied at step k + N
            (0 N m for the first N steps); 0: none.
        torque_limit: saturation +-limit of the applied torque (N m); 0: none.
    """

    def __init__(self, *, delay_steps: int = 0, torque_limit: float = 0.0) -> None:
        if isinstance(delay_steps, bool) or not isinstance(delay_steps, int) or delay_steps < 0:
            raise ValueError(f'delay_steps must be an integer >= 0, got {delay_steps!r}')
        if not (math.isfinite(torque_limit) and torque_limit >= 0.0):
            raise ValueError(f'torque_limit must be >= 0 N m, got {torque_limit}')
        self.delay_steps = delay_steps
        self.torque_limit = float(torque_limit)
        self.reset()

    @property
    def active(self) -> bool:
        """Whether there is a delay or a torque limit (else the torque passes through)."""
        return self.delay_steps > 0 or self.torque_limit > 0.0

    def reset(self) -> None:
        """Empty the delay line (zero torques); zero the count of saturated steps."""
        self._line: deque[float] = deque([0.0] * self.delay_steps)
        self.saturated_steps = 0

    def apply(self, u: float) -> float:
        """Push the commanded torque u, return the torque applied this step (N m)."""
        if self.delay_steps:
            self._line.append(u)
            u = self._line.popleft()
        lim = self.torque_limit
        if lim > 0.0 and not -lim <= u <= lim:
            self.saturated_steps += 1
            return lim if u > lim else -lim
        return u

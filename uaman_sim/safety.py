"""What a careful rig does when the loop goes wrong: torque watchdog and state bounds (no ROS).

The plant node calls these every step; they hold no clock of their own, so
the same logic runs in tests.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

__all__ = ['StateBounds', 'Watchdog']

_FINITE = sys.float_info.max  # |x| <= it: x finite


class Watchdog:
    """Applies a safe torque while no torque has arrived for ``timeout`` seconds.

    Args:
        timeout: longest accepted age of the last torque (s); 0: off.
        safe_torque: torque applied while the watchdog has tripped (N m).
    """

    def __init__(self, *, timeout: float, safe_torque: float = 0.0) -> None:
        if not (math.isfinite(timeout) and timeout >= 0.0):
            raise ValueError(f'torque_timeout must be >= 0 s, got {timeout}')
        if not math.isfinite(safe_torque):
            raise ValueError(f'safe_torque must be finite, got {safe_torque}')
        self.timeout = float(timeout)
        self.safe_torque = float(safe_torque)
        self.tripped = False
        self.trips = 0
        self.tripped_steps = 0

    def torque(self, u: float, age: float | None) -> tuple[float, str]:
        """(torque to apply, event) for the last torque u received ``age`` s ago (None: never).

        event is 'tripped' or 'recovered' on a change, else ''.
        """
        if self.timeout <= 0.0:
            return u, ''
        late = age is None or age > self.timeout
        event = ''
        if late and not self.tripped:
            self.tripped, event = True, 'tripped'
            self.trips += 1
        elif not late and self.tripped:
            self.tripped, event = False, 'recovered'
        if self.tripped:
            self.tripped_steps += 1
            return self.safe_torque, event
        return u, event


class StateBounds:
    """The plant's state must stay finite and within |q| <= position, |q'| <= velocity.

    Args:
        position: bound on each joint angle (rad); 0: no bound.
        velocity: bound on each joint velocity (rad/s); 0: no bound.
    """

    def __init__(self, *, position: float, velocity: float) -> None:
        for name, v in (('position_bound', position), ('velocity_bound', velocity)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f'{name} must be >= 0, got {v}')
        self.position = float(position)
        self.velocity = float(velocity)

    def violation(self, x: Sequence[float]) -> str:
        """Why the state (q1, q2, q1', q2') is out of bounds ('' when it is not)."""
        p, v = self.position or _FINITE, self.velocity or _FINITE
        if abs(x[0]) <= p and abs(x[1]) <= p and abs(x[2]) <= v and abs(x[3]) <= v:
            return ''  # every step: one comparison each (false for inf and nan)
        if not all(math.isfinite(v) for v in x):
            return 'the state is not finite'
        p, v = self.position, self.velocity
        if p > 0.0 and (abs(x[0]) > p or abs(x[1]) > p):
            return f'|q| > {p:g} rad (q = {x[0]:.3g}, {x[1]:.3g})'
        if v > 0.0 and (abs(x[2]) > v or abs(x[3]) > v):
            return f"|q'| > {v:g} rad/s (q' = {x[2]:.3g}, {x[3]:.3g})"
        return ''

"""The simulated plant: a model, friction, an integrator and a state.

The same object steps the offline simulator and the plant node.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from uaman_sim.integrators import INTEGRATORS, State
from uaman_sim.model import PLANAR, Model, terms_of, trig_of

__all__ = ['Plant', 'derivative_at']


def derivative_at(kind: int, f1: Any, f2: Any, dq1: Any, dq2: Any, u: Any, m11: Any, m12: Any, m22: Any,
                  h1: Any, h2: Any) -> tuple[Any, Any, Any, Any]:
    """Return x' = (q', q'') for the torque u (N m) where the model's terms at the state are known.

    q'' = M^-1 (tau - h), tau = -F q' + B u, by the hand-expanded 2x2 solve.

    kind: the model's (uaman_sim.model.ACROBOT or PLANAR); f1, f2: viscous friction
    (N m s/rad). Floats (the single run), rows of N states (the batch) or compiled
    (uaman_sim.compiled): the same operations.
    """
    tau1 = -f1 * dq1
    tau2 = -f2 * dq2
    if kind == PLANAR:
        tau1 += u
    else:
        tau2 += u
    r1 = tau1 - h1
    r2 = tau2 - h2
    det = m11 * m22 - m12 * m12
    return dq1, dq2, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


class Plant:
    """M q'' + h + F q' = B u (eq. 1 plus viscous friction F = diag(friction)).

    Args:
        model: the arm model.
        integrator: 'euler' or 'rk4'.
        dt: fixed step (s).
        friction: viscous coefficients per joint (N m s/rad), plant only.
        state: initial (q1, q2, q1', q2').
    """

    def __init__(self, model: Model, *, integrator: str = 'euler', dt: float = 1e-3,
                 friction: Sequence[float] = (0.0, 0.0),
                 state: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> None:
        if integrator not in INTEGRATORS:
            raise ValueError(f'unknown integrator {integrator!r}; choose one of {sorted(INTEGRATORS)}')
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be a positive finite step in s, got {dt}')
        if len(friction) != 2 or not all(math.isfinite(b) and b >= 0.0 for b in friction):
            raise ValueError(f'friction must be two non-negative coefficients, got {list(friction)}')
        if len(state) != 4 or not all(math.isfinite(v) for v in state):
            raise ValueError(f'state must be four finite numbers (q1, q2, dq1, dq2), got {list(state)}')
        self.model = model
        self.integrator = integrator
        self.dt = float(dt)
        self.friction = (float(friction[0]), float(friction[1]))
        self._kind, self._params, (self._f1, self._f2) = model.kind, model.params, self.friction
        self._step = INTEGRATORS[integrator]
        self.state: State = tuple(float(v) for v in state)  # type: ignore[assignment]
        self.steps = 0

    def derivative(self, q1: float, q2: float, dq1: float, dq2: float,
                   u: float) -> State:
        """Return x' = (q', q'') for the torque u on the actuated joint (N m)."""
        kind = self._kind  # (Model.terms' composition, one call less: 4 per RK4 step at 1 kHz)
        s1, s2, s12, c2 = trig_of(kind, q1, q2)
        m11, m12, m22, h1, h2 = terms_of(kind, self._params, s1, s2, s12, c2, dq1, dq2)
        return derivative_at(kind, self._f1, self._f2, dq1, dq2, u, m11, m12, m22, h1, h2)

    def derivative_matrix(self, x: np.ndarray, u: float) -> np.ndarray:
        """Matrix form of ``derivative``, shape (4,)."""
        q, dq = x[:2], x[2:]
        tau = self.model.B * u - np.asarray(self.friction) * dq
        return np.concatenate([dq, self.model.accel_matrix(q, dq, tau)])

    def step(self, u: float) -> State:
        """Advance one step with u held constant; returns the new state."""
        self.state = self._step(self.derivative, self.state, u, self.dt)
        self.steps += 1
        return self.state

    def energy(self) -> float:
        """Mechanical energy of the current state (J)."""
        x = self.state
        return self.model.energy(np.array(x[:2]), np.array(x[2:]))

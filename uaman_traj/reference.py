"""A feasible reference sampled on the control grid.

Every reference in uaman is a ``Reference``: sample k belongs to t = k dt and
holds q_r, q_r', q_r'' and the feedforward torque u_ff that realises it on
the nominal model (the actuated row of eq. 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from uaman_sim.model import Model

__all__ = ['Reference', 'feedforward', 'unactuated_residual']


def unactuated_residual(model: Model, q: np.ndarray, dq: np.ndarray,
                        ddq: np.ndarray) -> np.ndarray:
    """Unactuated row of eq. 1, (M q'' + h)_passive, along samples.

    Args: q, dq, ddq of shape (N, 2). Returns shape (N,) in N m; zero for a
    feasible trajectory.
    """
    return _row(model, model.passive, q, dq, ddq)


def feedforward(model: Model, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    """Actuated row of eq. 1: the torque that realises (q, q', q''), shape (N,)."""
    return _row(model, model.actuated, q, dq, ddq)


def _row(model: Model, i: int, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
    out = np.empty(len(q))
    for k in range(len(q)):
        m = model.inertia(q[k])
        out[k] = m[i] @ ddq[k] + model.bias(q[k], dq[k])[i]
    return out


@dataclass
class Reference:
    """Samples of a reference on the grid t_k = k dt, k = 0..N-1.

    Attributes:
        dt: sample period (s).
        q, dq, ddq: shape (N, 2), rad, rad/s, rad/s^2.
        u_ff: shape (N,), feedforward torque on the nominal model (N m).
        description: what produced it, for reports.
    """

    model: Model
    dt: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    u_ff: np.ndarray = field(default=None)  # type: ignore[arg-type]
    description: str = ''
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.u_ff is None:
            self.u_ff = feedforward(self.model, self.q, self.dq, self.ddq)
        # plain float rows for the 1 kHz lookup
        self._rows = np.hstack([self.q, self.dq, self.ddq, self.u_ff[:, None]]).tolist()

    def __len__(self) -> int:
        return len(self.q)

    @property
    def t(self) -> np.ndarray:
        """Sample times (s), shape (N,)."""
        return np.arange(len(self.q)) * self.dt

    @property
    def duration(self) -> float:
        """Time of the last sample (s)."""
        return (len(self.q) - 1) * self.dt

    def sample(self, k: int) -> list[float]:
        """[q1, q2, dq1, dq2, ddq1, ddq2, u_ff] of sample k, held after the end."""
        return self._rows[min(max(k, 0), len(self._rows) - 1)]

    def after(self, k: int) -> 'Reference':
        """Return samples k..N-1 as a reference of their own (its sample 0 is sample k here)."""
        return replace(self, q=self.q[k:], dq=self.dq[k:], ddq=self.ddq[k:], u_ff=self.u_ff[k:],
                       info=dict(self.info))

    def residual(self) -> np.ndarray:
        """Feasibility residual of every sample (N m), shape (N,)."""
        return unactuated_residual(self.model, self.q, self.dq, self.ddq)

    def state(self, k: int) -> np.ndarray:
        """(q, q') of sample k, shape (4,)."""
        return np.array(self.sample(k)[:4])

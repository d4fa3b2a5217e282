"""A run's samples, whatever produced them (offline simulation or a bag)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['Trace']


@dataclass
class Trace:
    """Samples k = 0..N-1 on the control grid.

    Attributes:
        t: sample times (s), shape (N,).
        x: measured state (q1, q2, q1', q2'), shape (N, 4).
        r: reference (q_r, q_r', q_r''), shape (N, 6).
        u: torque applied from sample k to k + 1 (N m), shape (N,); NaN where
            none was applied (the sample at which a run diverged).
        switch: torque of the discontinuous term (N m), shape (N,), or None.
        diverged: the run left |e| <= 1 rad or became non-finite.
        divergence_time: t of the first diverged sample (s), or None.
        label: name in tables and legends.
        events: (t, text) marks such as parameter changes.
    """

    t: np.ndarray
    x: np.ndarray
    r: np.ndarray
    u: np.ndarray
    switch: np.ndarray | None = None
    diverged: bool = False
    divergence_time: float | None = None
    divergence_reason: str = ''
    label: str = 'run'
    events: list[tuple[float, str]] = field(default_factory=list)

    @property
    def q(self) -> np.ndarray:
        """Positions q of every sample, shape (N, 2) (rad)."""
        return self.x[:, :2]

    @property
    def q_r(self) -> np.ndarray:
        """Reference positions q_r of every sample, shape (N, 2) (rad)."""
        return self.r[:, :2]

    @property
    def error(self) -> np.ndarray:
        """Return the tracking error e = q - q_r (rad), shape (N, 2)."""
        return self.x[:, :2] - self.r[:, :2]

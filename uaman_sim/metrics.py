"""Numbers of a run, the same whether the trace came from a simulation or a bag."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from uaman_sim.trace import Trace

__all__ = ['DIVERGENCE_ERROR', 'DivergenceRule', 'metrics', 'percentiles', 'settling_time']

DIVERGENCE_ERROR = 1.0
"""A run has diverged once any joint's |error| exceeds this (rad), unless configured."""


class DivergenceRule:
    """When a run has diverged: the one rule of simulate, batch and analyze.

    At sample k, in this order: the state is not finite; a joint's
    |q - q_r| exceeds ``bound`` (rad; a missing, NaN reference never counts);
    the torque computed at k is not finite. The run ends at the first such
    sample, which has no applied torque. ``sample``/``torque`` are the rule
    for one sample (plain floats, the single-run loop), ``first`` the same
    rule over arrays of samples (a bag, a batch); a test holds them equal.
    """

    def __init__(self, bound: float = DIVERGENCE_ERROR) -> None:
        self.bound = float(bound)
        self.error_reason = f'|error| > {self.bound} rad'

    def sample(self, x: Sequence[float], r: Sequence[float]) -> str:
        """Return why state x (4,) against reference r (>= 2,) has diverged, '' if not."""
        isfinite = math.isfinite
        if not (isfinite(x[0]) and isfinite(x[1]) and isfinite(x[2]) and isfinite(x[3])):
            return 'non-finite state'
        if abs(x[0] - r[0]) > self.bound or abs(x[1] - r[1]) > self.bound:
            return self.error_reason
        return ''

    @staticmethod
    def torque(u: float) -> str:
        """Return why the torque u (N m) computed at a sample ends the run, '' if it does not."""
        return '' if math.isfinite(u) else 'non-finite torque'

    def first(self, x: np.ndarray, r: np.ndarray, u: np.ndarray | None = None) -> tuple[int | None, str]:
        """Return the first diverged sample and why, or (None, '').

        Args:
            x: states, shape (n, 4) (rad, rad/s).
            r: references, shape (n, >= 2) (rad); NaN where none.
            u: torques computed at samples 0..len(u) - 1, len(u) <= n (N m),
                or None; samples past len(u) have none.
        """
        bad_state = ~np.isfinite(x).all(axis=1)
        with np.errstate(invalid='ignore'):
            bad_error = (np.abs(x[:, :2] - r[:, :2]) > self.bound).any(axis=1)
        bad = bad_state | bad_error
        if u is not None:
            bad[:len(u)] |= ~np.isfinite(u)
        hits = np.flatnonzero(bad)
        if not hits.size:
            return None, ''
        k = int(hits[0])
        return k, ('non-finite state' if bad_state[k] else self.error_reason if bad_error[k]
                   else 'non-finite torque')


def percentiles(values: Sequence[float] | np.ndarray, *, scale: float = 1.0) -> dict[str, float] | None:
    """Return p50, p99, max and mean of the finite values times ``scale``, or None if none."""
    a = np.asarray(values, dtype=float) * scale
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max()), 'mean': float(a.mean())}


def settling_time(t: np.ndarray, error: np.ndarray, threshold: float) -> float | None:
    """Return the time after which every joint's |error| stays below threshold, or None."""
    over = np.any(~(np.abs(error) < threshold), axis=1)
    if not over.any():
        return float(t[0])
    last = int(np.flatnonzero(over)[-1])
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def _round(v: Any) -> Any:
    """``v`` as JSON keeps it: numbers as floats (None where not finite), lists of them likewise."""
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_round(x) for x in v]
    if v is None or isinstance(v, (bool, str, int)):
        return v
    v = float(v)
    return None if not math.isfinite(v) else v


def metrics(tr: Trace, *, after: float = 0.5) -> dict[str, Any]:
    """Tracking, torque and chattering figures of a trace (rad, N m, s)."""
    e = tr.error
    t = tr.t
    late = t >= after
    u = tr.u[np.isfinite(tr.u)]
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    switches = None
    if tr.switch is not None:
        s = np.sign(tr.switch[np.isfinite(tr.switch)])
        s = s[s != 0]
        n = int(np.count_nonzero(s[1:] != s[:-1]))
        switches = n / duration if duration > 0 else 0.0
    out = {
        'label': tr.label,
        'samples': int(len(t)),
        'duration_s': duration,
        'max_abs_error': np.abs(e).max(axis=0),
        'max_abs_error_after_0_5s': np.abs(e[late]).max(axis=0) if late.any() else [None, None],
        'rms_error': np.sqrt(np.mean(e ** 2, axis=0)),
        'settling_time_0_01': None if tr.diverged else settling_time(t, e, 0.01),
        'settling_time_0_05': None if tr.diverged else settling_time(t, e, 0.05),
        'diverged': bool(tr.diverged),
        'divergence_time': tr.divergence_time,
        'divergence_reason': tr.divergence_reason or None,
        'peak_torque': float(np.abs(u).max()) if len(u) else None,
        'rms_torque': float(np.sqrt(np.mean(u ** 2))) if len(u) else None,
        'switches_per_second': switches,
    }
    out.update(tr.extra)
    return {k: _round(v) for k, v in out.items()}

"""Numbers of a run, the same whether the trace came from a simulation or a bag."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from uaman_sim.trace import Trace

__all__ = ['metrics', 'settling_time']


def settling_time(t: np.ndarray, error: np.ndarray, threshold: float) -> float | None:
    """The time after which every joint's |error| stays below threshold, or None."""
    over = np.any(~(np.abs(error) < threshold), axis=1)
    if not over.any():
        return float(t[0])
    last = int(np.flatnonzero(over)[-1])
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def _round(v):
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

"""Build a reference by kind from plain parameters (config files, ROS parameters)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from uaman_sim.model import Model
from uaman_traj.acrobot_orbit import acrobot_orbit
from uaman_traj.reference import Reference
from uaman_traj.transfer import transfer_sequence

__all__ = ['DEFAULT_TIMES', 'DEFAULT_WAYPOINTS', 'KINDS', 'make_reference']

DEFAULT_WAYPOINTS = (-math.pi / 6, math.pi / 6, 0.0, 0.0, 0.0, math.pi / 2)
"""T1 then T2 of Table 1 as flat (q_a, q_u) pairs (rad)."""
DEFAULT_TIMES = (0.0, 5.0, 10.0)

KINDS = ('acrobot_orbit', 'transfers')


def make_reference(model: Model, *, kind: str, dt: float, duration: float,
                   q1_0: float = 0.3, phi: float = math.pi,
                   waypoints: Sequence[float] = DEFAULT_WAYPOINTS,
                   times: Sequence[float] = DEFAULT_TIMES,
                   alphas: Sequence[float] = (),
                   cache_dir: str | Path | None = None) -> Reference:
    """Sample a feasible reference on [0, duration] with period dt.

    kind 'acrobot_orbit' uses q1_0 and phi; kind 'transfers' uses waypoints
    (flat list of (q_a, q_u) pairs, rad) and times (s), one per waypoint,
    and alphas (flat (alpha1, alpha2) pairs, one per transfer, run as given;
    empty: solved, cache_dir keeps their solved plans, plan_transfer).
    """
    if kind == 'acrobot_orbit':
        return acrobot_orbit(model, duration=duration, dt=dt, q1_0=q1_0, phi=phi)  # type: ignore[arg-type]
    if kind == 'transfers':
        if len(waypoints) % 2 or len(waypoints) // 2 != len(times):
            raise ValueError('waypoints must hold one (q_a, q_u) pair per entry of times, '
                             f'got {len(waypoints)} numbers for {len(times)} times')
        pairs = [(float(waypoints[i]), float(waypoints[i + 1])) for i in range(0, len(waypoints), 2)]
        given = None
        if len(alphas):
            if len(alphas) != 2 * (len(pairs) - 1):
                raise ValueError(f'alphas must hold one (alpha1, alpha2) pair per transfer, '
                                 f'{2 * (len(pairs) - 1)} numbers for {len(pairs) - 1} transfers, '
                                 f'got {len(alphas)}; empty: solved')
            given = [(float(alphas[i]), float(alphas[i + 1])) for i in range(0, len(alphas), 2)]
        return transfer_sequence(model, waypoints=pairs,  # type: ignore[arg-type]
                                 times=[float(t) for t in times], dt=dt,
                                 duration=max(duration, float(times[-1])), cache_dir=cache_dir,
                                 alphas=given)
    raise ValueError(f'unknown reference kind {kind!r}; choose one of {list(KINDS)}')

"""Forward kinematics of the two links: where the elbow and the tip are.

One geometry for everything that draws the arm (the ``markers`` node and
``uaman animate``). Positions are in the plane of the arm, in metres, with
the base joint at the origin:

- Acrobot (eq. 31, a vertical arm under gravity): plane coordinates
  (x, z), z up. q1 is the passive link's angle from upright, positive from
  +z towards +x (a right-handed rotation about +y); q2 is the second link's
  angle relative to the first with q2 = pi the straight arm, as the model's
  potential V = a4 cos q1 - a5 cos(q1 + q2) requires. So::

      elbow = l1 (sin q1, cos q1)
      tip   = elbow - l2 (sin(q1 + q2), cos(q1 + q2))

- Planar class-II arm (eq. 37, a horizontal arm, no gravity): plane
  coordinates (x, y). q_a is the first link's angle from +x, positive
  counter-clockwise (about +z); q_u the second link's relative angle with
  q_u = 0 the straight arm (where M11 = a1 + 2 a2 cos q_u is largest)::

      elbow = l1 (cos q_a, sin q_a)
      tip   = elbow + l2 (cos(q_a + q_u), sin(q_a + q_u))

Lumped parameters (a1..a5, a1..a3) do not determine the link lengths, so a
model given by them is drawn with ``DEFAULT_LENGTHS`` (1 m each); a model
built from ``PhysicalParams`` has its own (``lengths_from``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from uaman_sim.model import PhysicalParams

__all__ = ['DEFAULT_LENGTHS', 'PLANES', 'chain', 'forward_kinematics', 'lengths_from', 'link_lengths',
           'to_world']

DEFAULT_LENGTHS: dict[str, tuple[float, float]] = {'acrobot': (1.0, 1.0), 'planar': (1.0, 1.0)}
"""(l1, l2) in m for a model given by lumped parameters (which hold no lengths)."""

PLANES: dict[str, tuple[str, str]] = {'acrobot': ('x', 'z'), 'planar': ('x', 'y')}
"""The world axes of the arm's plane coordinates (a, b) per model."""


def lengths_from(physical: PhysicalParams) -> tuple[float, float]:
    """(l1, l2) of a physical arm (m); l2 = 2 lc2 when the parameters leave it 0."""
    return (float(physical.l1), float(physical.l2 or 2.0 * physical.lc2))


def link_lengths(model: str, *, lengths: Sequence[float] | None = None,
                 physical: PhysicalParams | None = None) -> tuple[float, float]:
    """Return the (l1, l2) to draw (m).

    ``lengths`` if given (two positive numbers), else the physical parameters' lengths, else
    the documented default of the model.
    """
    if model not in DEFAULT_LENGTHS:
        raise ValueError(f'unknown model {model!r}; choose one of {sorted(DEFAULT_LENGTHS)}')
    if lengths is not None and len(lengths) > 0:
        if len(lengths) != 2 or not all(math.isfinite(v) and v > 0.0 for v in lengths):
            raise ValueError(f'link lengths must be two positive numbers (m), got {list(lengths)}')
        return (float(lengths[0]), float(lengths[1]))
    if physical is not None:
        return lengths_from(physical)
    return DEFAULT_LENGTHS[model]


def forward_kinematics(q: np.ndarray | Sequence[float], *, model: str,
                       lengths: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and tip positions in the arm's plane (m), see the module docstring.

    Args:
        q: joint angles (rad), shape (N, 2) or (2,).
        model: ``acrobot`` or ``planar``.
        lengths: (l1, l2) in m.

    Returns:
        (elbow, tip), each shape (N, 2) (or (2,) for a single q): plane
        coordinates (x, z) for the Acrobot, (x, y) for the planar arm.
    """
    qa = np.asarray(q, dtype=float)
    single = qa.ndim == 1
    qa = np.atleast_2d(qa)
    if qa.shape[-1] != 2 or qa.ndim != 2:
        raise ValueError(f'q must have shape (N, 2) or (2,), got {np.shape(q)}')
    l1, l2 = lengths
    q1, q2 = qa[:, 0], qa[:, 1]
    if model == 'acrobot':
        elbow = l1 * np.stack([np.sin(q1), np.cos(q1)], axis=1)
        tip = elbow - l2 * np.stack([np.sin(q1 + q2), np.cos(q1 + q2)], axis=1)
    elif model == 'planar':
        elbow = l1 * np.stack([np.cos(q1), np.sin(q1)], axis=1)
        tip = elbow + l2 * np.stack([np.cos(q1 + q2), np.sin(q1 + q2)], axis=1)
    else:
        raise ValueError(f'unknown model {model!r}; choose one of {sorted(DEFAULT_LENGTHS)}')
    if single:
        return elbow[0], tip[0]
    return elbow, tip


def chain(q: np.ndarray | Sequence[float], *, model: str, lengths: tuple[float, float]) -> np.ndarray:
    """Return base, elbow and tip in the arm's plane (m), shape (N, 3, 2) (or (3, 2) for one q)."""
    elbow, tip = forward_kinematics(q, model=model, lengths=lengths)
    return np.stack([np.zeros_like(elbow), elbow, tip], axis=-2)


def to_world(points: np.ndarray, *, model: str) -> np.ndarray:
    """Map plane coordinates (..., 2) to 3-D world points (..., 3) (m).

    The Acrobot's plane is (x, z) at y = 0, the planar arm's (x, y) at z = 0.
    """
    p = np.asarray(points, dtype=float)
    zero = np.zeros(p.shape[:-1] + (1,))
    if model == 'acrobot':
        return np.concatenate([p[..., :1], zero, p[..., 1:2]], axis=-1)
    if model == 'planar':
        return np.concatenate([p, zero], axis=-1)
    raise ValueError(f'unknown model {model!r}; choose one of {sorted(DEFAULT_LENGTHS)}')

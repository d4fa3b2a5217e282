"""Control laws behind one small interface.

A law maps the measured state x = (q1, q2, q1', q2') and the reference sample
r = [q_r1, q_r2, q_r1', q_r2', q_r1'', q_r2'', u_ff] of control step k to a
torque on the actuated joint (N m). ``torque`` is the fast per-step form on
Python floats; laws also give a numpy matrix form for analysis.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, Sequence

import numpy as np

from uaman_sim.model import Model

__all__ = ['Law', 'PaperLaw', 'clip', 'gain', 'paper_torque']


class Law(Protocol):
    """What every control law offers the loop: u_k = torque(k, x_k, r_k) (N m)."""

    name: str
    """The law's registry name (set by ``make_law``)."""
    switch_torque: float
    """Torque contribution of the discontinuous term at the last step (N m)."""

    def torque(self, k: int, x: Sequence[float], r: Sequence[float]) -> float:
        """Return the torque u_k (N m) for step k, state x and reference sample r."""


def clip(u: float, limit: float) -> float:
    """Saturate u to +-limit; limit <= 0 means no limit."""
    if limit > 0.0:
        return limit if u > limit else (-limit if u < -limit else u)
    return u


def gain(name: str, value: Any, *, positive: bool = False) -> float:
    """Return a law parameter as a float: a finite number >= 0 (> 0 if positive), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f'{name} must be a finite number, got {value!r}')
    if positive and not value > 0.0:
        raise ValueError(f'{name} must be > 0, got {value!r}')
    if value < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return float(value)


def paper_torque(actuated: int, x0: float, x1: float, x2: float, x3: float, r: Sequence[float],
                 gamma: float, alpha: float, eta: float, eps: float, limit: float, m11: float,
                 m12: float, m22: float, h1: float, h2: float) -> tuple[float, float]:
    """Return (u, switch torque) (N m) of eq. 8 at the state x for the reference sample r.

    The arithmetic of ``PaperLaw.torque`` on plain floats (also compiled by numba for the
    batch kernel, uaman_studies.kernel): actuated joint 0 or 1; m11..h2 the law's model terms
    at x; eps the boundary layer (0: the paper's sign); limit the torque limit (0: none,
    as ``clip``).
    """
    g, a = gamma, alpha
    e1 = x0 - r[0]
    e2 = x1 - r[1]
    de1 = x2 - r[2]
    de2 = x3 - r[3]
    s1 = de1 + g * e1
    s2 = de2 + g * e2
    p1 = -g * de1 - a * s1
    p2 = -g * de2 - a * s2
    det = m11 * m22 - m12 * m12
    if actuated == 0:
        sigma = (m22 * s1 - m12 * s2) / det
        c1, c2, hj = m11, m12, h1
    else:
        sigma = (m11 * s2 - m12 * s1) / det
        c1, c2, hj = m12, m22, h2
    # column j of M (= row j, M symmetric): z = (c1, c2) sigma
    ncol = math.sqrt(c1 * c1 + c2 * c2)
    nz = abs(sigma) * ncol
    if nz == 0.0:
        scale = 0.0
    elif eps > 0.0 and nz < eps:
        scale = -eta * sigma / eps
    else:
        scale = -eta * (1.0 if sigma > 0.0 else -1.0) / ncol
    o1 = scale * c1
    o2 = scale * c2
    u = c1 * (p1 + o1 + r[4]) + c2 * (p2 + o2 + r[5]) + hj
    if limit > 0.0:  # clip, inline so that numba compiles this function alone
        u = limit if u > limit else (-limit if u < -limit else u)
    return u, c1 * o1 + c2 * o2


class PaperLaw:
    """The paper's discontinuous computed-torque law (eqs. 4-15), exactly.

        u = B_bar M (v + q_r'' + M^-1 h),  v = phi + omega          (eq. 8)
        phi = -gamma e' - alpha s,  s = e' + gamma e
        z = D^T s,  omega = -eta z / |z|  (0 when |z| = 0)           (eqs. 11-15)

    with D = M^-1 B B_bar M (eq. 7). With B = e_j, B_bar M v = M[j, :] v and
    z = M[:, j] sigma, sigma = (M^-1 s)_j, which the fast form uses.

    Options beyond the paper, both off at 0 (their defaults in uaman_control.registry):
    ``torque_limit`` (N m, saturation of u) and ``boundary_layer`` (epsilon > 0
    replaces z / |z| by sat(z / epsilon)).
    """

    name: str  # its registry name, set by make_law

    def __init__(self, model: Model, *, gamma: float, alpha: float, eta: float,
                 torque_limit: float, boundary_layer: float) -> None:
        self.model = model
        self.gamma, self.alpha, self.eta = gain('gamma', gamma), gain('alpha', alpha), gain('eta', eta)
        self.torque_limit = gain('torque_limit', torque_limit)
        self.boundary_layer = gain('boundary_layer', boundary_layer)
        self.switch_torque = 0.0

    def torque(self, k: int, x: Sequence[float], r: Sequence[float]) -> float:
        """Return the torque u_k (N m) for step k, state x and reference sample r."""
        m = self.model
        m11, m12, m22, h1, h2 = m.terms(x[0], x[1], x[2], x[3])
        u, self.switch_torque = paper_torque(m.actuated, x[0], x[1], x[2], x[3], r, self.gamma, self.alpha,
                                             self.eta, self.boundary_layer, self.torque_limit,
                                             m11, m12, m22, h1, h2)
        return u

    # -- matrix form ----------------------------------------------------------
    def internals(self, x: Sequence[float], r: Sequence[float]) -> dict:
        """Every quantity of eqs. 7-18 by plain matrix algebra.

        Returns e, de, s, phi, z, omega, v, u (before any torque limit), D,
        norm_D (spectral norm of D) and delta = (D - I)(q_r'' + M^-1 h + phi),
        which makes e'' = phi + D omega + delta (eq. 18) exact.
        """
        m = self.model
        xa = np.asarray(x, dtype=float)
        ra = np.asarray(r, dtype=float)
        q, dq = xa[:2], xa[2:4]
        e, de = q - ra[:2], dq - ra[2:4]
        ddq_r = ra[4:6]
        M = m.inertia(q)
        h = m.bias(q, dq)
        B = m.B[:, None]
        B_bar = np.linalg.solve(B.T @ B, B.T)
        D = np.linalg.solve(M, B @ B_bar @ M)
        s = de + self.gamma * e
        phi = -self.gamma * de - self.alpha * s
        z = D.T @ s
        nz = np.linalg.norm(z)
        if nz == 0.0:
            omega = np.zeros(2)
        elif self.boundary_layer > 0.0 and nz < self.boundary_layer:
            omega = -self.eta * z / self.boundary_layer
        else:
            omega = -self.eta * z / nz
        v = phi + omega
        minv_h = np.linalg.solve(M, h)
        u = float((B_bar @ M @ (v + ddq_r + minv_h))[0])
        delta = (D - np.eye(2)) @ (ddq_r + minv_h + phi)
        return {'e': e, 'de': de, 's': s, 'phi': phi, 'z': z, 'omega': omega, 'v': v,
                'u': u, 'D': D, 'norm_D': float(np.linalg.norm(D, 2)), 'delta': delta}

    def torque_matrix(self, k: int, x: Sequence[float], r: Sequence[float]) -> float:
        """Matrix form of ``torque`` (same torque limit)."""
        return clip(self.internals(x, r)['u'], self.torque_limit)

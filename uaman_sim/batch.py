"""Vectorised plant parts: N runs of one arm stepped together as numpy arrays (beyond the paper).

Each function repeats the floating-point operations of its per-step
counterpart (``uaman_sim.model``, ``integrators``) in the
same order, so that each run of a batch equals the single run: numpy's
float64 +, -, *, /, sqrt, sin and cos round as Python's do (the batch tests
check the whole loop to 1e-12); a negation moved onto a product or a sum,
or the operands of a + or * swapped, are the only rearrangements (both
exact). The states of N runs are one array of shape (4, N), rows
(q1, q2, q1', q2') (rad, rad/s); a parameter is a float (shared by every
run) or an array of shape (N,) (one value per run). The functions write
into workspaces allocated once per batch (``out=``), each numpy call on a
whole row or a stack of rows: a step of the plant and the laws allocates
no array of N values but the gather of per-run TVLQR gain sets and the
masks of per-run limits. The imperfections' batch forms stand next to their
single-run forms (``uaman_sim.imperfections``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uaman_sim.model import ACROBOT, MODELS, Model, terms_of

__all__ = ['BatchModel', 'BatchPlant', 'Param', 'Terms', 'Trig']

Param = float | np.ndarray


class Trig:
    """Workspace: the sines and cosines of N states that a model's terms need.

    Attributes:
        s: (sin q1, sin q2), shape (2, N) (the planar arm fills row 1 only).
        c2: cos q2, shape (N,). s12: sin(q1 + q2), shape (N,) (Acrobot; q12 holds q1 + q2).
    """

    def __init__(self, n: int) -> None:
        self.s = np.empty((2, n))
        self.c2 = np.empty(n)
        self.q12 = np.empty(n)
        self.s12 = np.empty(n)


class Terms:
    """Workspace: M(q) and h(q, q') of N states (written by ``BatchModel.terms``).

    Attributes:
        mm: (M22, M11, M12, M22), shape (4, N) (kg m^2), laid out so that rows 0-1
            are (M22, M11), rows 1-2 (M11, M12) (the planar arm's column 1) and
            rows 2-3 (M12, M22) (the Acrobot's column 2) are each one slice.
        h: (h1, h2), shape (2, N) (N m). det: det M, shape (N,).
    """

    def __init__(self, model: 'BatchModel', n: int) -> None:
        self.mm = np.empty((4, n))
        self.mm[0] = self.mm[3] = model.m22
        self.h = np.empty((2, n))
        self.det = np.empty(n)


class BatchModel:
    """M(q) and h(q, q') of a two-link model for N states at once (eqs. 31, 37).

    The state of N runs is an array of shape (4, N): rows q1, q2, q1', q2'
    (rad, rad/s). ``trig`` and ``terms`` write into preallocated workspaces
    (``Trig``, ``Terms``); the terms are the single run's ``terms_of`` on rows.

    Args:
        name: 'acrobot' or 'planar'.
        params: the lumped parameters a1..an, each a float or shape (N,).
    """

    def __init__(self, name: str, params: Sequence[Param]) -> None:
        if name not in MODELS:
            raise ValueError(f'unknown model {name!r}; choose acrobot or planar')
        single = MODELS[name]
        if len(params) != single.n_params:
            raise ValueError(f'{name} takes {single.n_params} parameters, got {len(params)}')
        self.name, self.kind, self.actuated = name, single.kind, single.actuated
        self.params = tuple(p if isinstance(p, np.ndarray) else float(p) for p in params)
        self.m22: Param = self.params[1 if self.kind == ACROBOT else 2]

    @classmethod
    def of(cls, model: Model) -> 'BatchModel':
        """Return the batch form of a per-step model (shared parameters)."""
        return cls(model.name, model.params)

    def trig(self, x: np.ndarray, out: Trig) -> Trig:
        """Write the sines and cosines of the states x, shape (4, N), into ``out``."""
        if self.kind == ACROBOT:
            np.sin(x[0:2], out=out.s)
            np.add(x[0], x[1], out=out.q12)
            np.sin(out.q12, out=out.s12)
        else:
            np.sin(x[1], out=out.s[1])
        np.cos(x[1], out=out.c2)
        return out

    def terms(self, x: np.ndarray, trig: Trig, out: Terms) -> Terms:
        """M, h and det M at the states x, shape (4, N), whose ``trig`` is given, into ``out``.

        ``terms_of`` on rows (the single run's operations) and det M as ``plant.derivative_at``'s.
        """
        m11, m12, m22, out.h[0], out.h[1] = terms_of(self.kind, self.params, trig.s[0], trig.s[1],
                                                     trig.s12, trig.c2, x[2], x[3])
        out.mm[1], out.mm[2] = m11, m12
        np.multiply(m11, m22, out=out.det)
        np.subtract(out.det, np.multiply(m12, m12), out=out.det)  # M11 M22 - M12 M12
        return out

    def workspaces(self, n: int) -> tuple[Trig, Terms]:
        """Fresh workspaces for N states."""
        return Trig(n), Terms(self, n)


class BatchPlant:
    """N plants of one arm: M q'' + h + F q' = B u, stepped by Euler or RK4 (``uaman_sim.plant``).

    Args:
        model: the plant's model (usually shared parameters).
        integrator: 'euler' or 'rk4'. dt: step (s).
        friction: viscous coefficients per joint (N m s/rad), floats.
        n: number of runs (the size of the workspaces).
    """

    def __init__(self, model: BatchModel, *, integrator: str, dt: float,
                 friction: Sequence[float] = (0.0, 0.0), n: int = 1) -> None:
        if integrator not in ('euler', 'rk4'):
            raise ValueError(f'unknown integrator {integrator!r}; choose euler or rk4')
        self.model = model
        self.integrator = integrator
        self.dt = float(dt)
        self.friction = (float(friction[0]), float(friction[1]))
        self.resize(n)

    def resize(self, n: int) -> None:
        """Workspaces for n runs."""
        self.n = int(n)
        self.trig, self.terms = self.model.workspaces(n)
        self._r = np.empty((2, n))
        self._p = np.empty((2, n))
        self._q = np.empty((2, n))
        self._d = np.empty((4, n))
        if self.integrator == 'rk4':
            self._k = np.empty((4, 4, n))
            self._xs = np.empty((4, n))

    def accel(self, x: np.ndarray, u: np.ndarray, terms: Terms, out: np.ndarray) -> np.ndarray:
        """Write q'' = M^-1 (tau - h) at x (4, N) into out (2, N).

        ``plant.derivative_at``'s operations into workspaces (its own lines, in place: the
        same code on rows would allocate a dozen rows a step; the batch tests hold it equal).
        """
        r, h = self._r, terms.h
        ia = self.model.actuated
        for i in (0, 1):
            # tau_i = -f_i q'_i (+ u on the actuated joint); r_i = tau_i - h_i. With f_i = 0
            # the friction term is a signed zero, which changes no sum.
            f = self.friction[i]
            if f:
                np.multiply(x[2 + i], -f, out=r[i])
                if i == ia:
                    np.add(r[i], u, out=r[i])
                np.subtract(r[i], h[i], out=r[i])
            elif i == ia:
                np.subtract(u, h[i], out=r[i])
            else:
                np.negative(h[i], out=r[i])
        mm = terms.mm
        np.multiply(mm[0:2], r, out=self._p)           # (M22 r1, M11 r2)
        np.multiply(r[::-1], mm[2], out=self._q)       # (M12 r2, M12 r1)
        np.subtract(self._p, self._q, out=out)
        np.divide(out, terms.det, out=out)
        return out

    def _derivative(self, x: np.ndarray, u: np.ndarray, terms: Terms | None, out: np.ndarray) -> None:
        """Write x' = (q', q'') at x (4, N) into out (4, N); ``terms``: the model's at x, if known."""
        if terms is None:
            terms = self.model.terms(x, self.model.trig(x, self.trig), self.terms)
        out[0:2] = x[2:4]
        self.accel(x, u, terms, out[2:4])

    def step(self, x: np.ndarray, u: np.ndarray, terms: Terms | None, out: np.ndarray) -> np.ndarray:
        """One step from x (4, N) with u (N,) held (euler_step / rk4_step), into out (4, N).

        terms: the plant model's terms at x if known (else computed); out must not be x.
        """
        dt = self.dt
        d = self._d
        if self.integrator == 'euler':
            self._derivative(x, u, terms, d)
            np.multiply(d, dt, out=d)
            return np.add(x, d, out=out)                 # x + dt f(x, u)
        k, xs = self._k, self._xs
        h = 0.5 * dt
        self._derivative(x, u, terms, k[0])
        for i, c in ((1, h), (2, h), (3, dt)):
            np.multiply(k[i - 1], c, out=d)
            np.add(x, d, out=xs)
            self._derivative(xs, u, None, k[i])
        np.add(k[1], k[2], out=d)
        np.multiply(d, 2.0, out=d)
        np.add(k[0], d, out=d)
        np.add(d, k[3], out=d)
        np.multiply(d, dt / 6.0, out=d)
        return np.add(x, d, out=out)   # x + w (k1 + 2 (k2 + k3) + k4), w = dt / 6

"""Two-link underactuated arm models (spec section 1, eq. 1).

M(q) q'' + C(q, q') q' + G(q) = tau, with tau = B u for the actuated arm
(plus friction in the plant). Each model has two forms that agree to 1e-12:

- a matrix form (``inertia``, ``bias``, ``accel_matrix``) in numpy, for
  analysis and tests (``inertia`` puts the fast form's entries in a matrix);
- a fast form (``terms``: the functions ``trig_of`` and ``terms_of``) with
  hand-expanded algebra, on Python floats for the 1 kHz loop, on arrays for a
  batch of runs, compiled by numba for the batch kernel.

Angles in rad, velocities in rad/s, torques in N m, lumped parameters in
kg m^2 (inertial) and N m (gravity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = [
    'ACROBOT',
    'ACROBOT_DEFAULT',
    'ACROBOT_PRINTED',
    'PLANAR',
    'PLANAR_DEFAULT',
    'Acrobot',
    'Model',
    'PhysicalParams',
    'Planar',
    'UnphysicalModelError',
    'make_model',
    'terms_of',
    'trig_of',
]


class UnphysicalModelError(ValueError):
    """The inertia matrix is not positive definite (Property 1 fails)."""


ACROBOT = 0
"""Model kind of eq. 31 (actuated joint 2), the first argument of ``trig_of`` and ``terms_of``."""
PLANAR = 1
"""Model kind of eq. 37 (actuated joint 1)."""


# -- the fast form, written once: the single run calls these on floats, the batch
#    (uaman_sim.batch) on arrays of N states, numba compiles them (uaman_sim.compiled)
def trig_of(kind: int, q1: float, q2: float) -> tuple[float, float, float, float]:
    """Return (sin q1, sin q2, sin(q1 + q2), cos q2) (the planar arm: 0, sin q2, 0, cos q2)."""
    if kind == ACROBOT:
        return math.sin(q1), math.sin(q2), math.sin(q1 + q2), math.cos(q2)
    return 0.0, math.sin(q2), 0.0, math.cos(q2)


def terms_of(kind: int, p: Any, s1: Any, s2: Any, s12: Any, c2: Any, dq1: Any,
             dq2: Any) -> tuple[Any, Any, Any, Any, Any]:
    """Return (M11, M12, M22, h1, h2) (kg m^2, N m) of eq. 31 (ACROBOT) or 37 (PLANAR).

    p: the lumped parameters a1..a5 (the planar arm reads a1..a3); s1..c2 as ``trig_of``.
    Every argument a float, or an array (shape (N,), broadcast) for N states at once: the
    same operations in the same order either way.
    """
    if kind == ACROBOT:
        a1, a2, a3, a4, a5 = p[0], p[1], p[2], p[3], p[4]
        m12 = a2 - a3 * c2
        m11 = a1 + a2 - 2.0 * a3 * c2
        g12 = a5 * s12
        a3s2 = a3 * s2
        return (m11, m12, a2, a3s2 * dq2 * (2.0 * dq1 + dq2) - a4 * s1 + g12,
                -a3s2 * dq1 * dq1 + g12)
    a1, a2, a3 = p[0], p[1], p[2]
    a2c = a2 * c2
    a2s = a2 * s2
    return (a1 + 2.0 * a2c, a3 + a2c, a3, -a2s * dq2 * (2.0 * dq1 + dq2), a2s * dq1 * dq1)


@dataclass(frozen=True)
class PhysicalParams:
    """Physical parameters of a two-link arm.

    Masses (kg), lengths (m), centres of mass (m), inertias about the centres of mass
    (kg m^2) and gravity (m/s^2).
    """

    m1: float
    m2: float
    l1: float
    lc1: float
    lc2: float
    i1: float
    i2: float
    g: float = 9.81
    l2: float = 0.0  # only for drawing; 0 means 2 * lc2

    def acrobot(self) -> tuple[float, float, float, float, float]:
        """Lumped (a1, ..., a5) of eq. 31, q2 = pi meaning a straight arm."""
        a1 = self.m1 * self.lc1 ** 2 + self.m2 * self.l1 ** 2 + self.i1
        a2 = self.m2 * self.lc2 ** 2 + self.i2
        a3 = self.m2 * self.l1 * self.lc2
        a4 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g
        a5 = self.m2 * self.lc2 * self.g
        return (a1, a2, a3, a4, a5)

    def planar(self) -> tuple[float, float, float]:
        """Lumped (a1, a2, a3) of eq. 37 (horizontal plane, no gravity): eq. 31's (a1 + a2, a3, a2)."""
        a1, a2, a3 = self.acrobot()[:3]
        return (a1 + a2, a3, a2)


class Model:
    """Common interface of the two-link models.

    ``actuated`` is the index of the actuated joint (B = e_actuated), and
    ``passive`` the other one.
    """

    name: ClassVar[str]
    kind: ClassVar[int]
    n_params: ClassVar[int]
    actuated: ClassVar[int]
    passive: ClassVar[int]
    params: tuple[float, ...]
    label: str

    def __init__(self, params: tuple[float, ...] | list[float] | None = None,
                 *, label: str = '', allow_unphysical: bool = False) -> None:
        default = DEFAULTS[self.name]
        p = tuple(float(a) for a in (default if params is None else params))
        if len(p) != self.n_params:
            raise ValueError(
                f'{self.name} takes {self.n_params} parameters a1..a{self.n_params}, got {len(p)}')
        if not all(math.isfinite(a) for a in p):
            raise ValueError(f'{self.name} parameters must be finite, got {p}')
        self.params = p
        self.label = label or _label(self.name, p)
        self._set_constants()
        if not allow_unphysical:
            self.check_property1()

    def _set_constants(self) -> None:
        raise NotImplementedError

    # -- interface, fast form (trig_of, terms_of) ----------------------------
    def terms(self, q1: float, q2: float, dq1: float, dq2: float) -> tuple[float, float, float, float, float]:
        """(M11, M12, M22, h1, h2) at the state (kg m^2, N m), h = C q' + G."""
        s1, s2, s12, c2 = trig_of(self.kind, q1, q2)
        return terms_of(self.kind, self.params, s1, s2, s12, c2, dq1, dq2)

    def potential(self, q1: float, q2: float) -> float:
        """V(q) with G = dV/dq (N m)."""
        raise NotImplementedError

    # -- matrix form ---------------------------------------------------------
    @property
    def B(self) -> np.ndarray:
        """Input matrix, shape (2,)."""
        b = np.zeros(2)
        b[self.actuated] = 1.0
        return b

    def inertia(self, q: np.ndarray) -> np.ndarray:
        """M(q), shape (2, 2) (kg m^2): ``terms_of``'s entries (they depend on q2 only)."""
        m11, m12, m22 = self._inertia_entries(np.cos(q[1]))
        return np.array([[m11, m12], [m12, m22]])

    def _inertia_entries(self, c2: Any) -> tuple[Any, Any, Any]:
        """(M11, M12, M22) at cos q2 = c2 (a float or an array), by ``terms_of``."""
        return terms_of(self.kind, self.params, 0.0, 0.0, 0.0, c2, 0.0, 0.0)[:3]

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """h(q, q') = C(q, q') q' + G(q), shape (2,) (N m)."""
        raise NotImplementedError

    def inertia_derivative(self, q: np.ndarray) -> np.ndarray:
        """dM/dq2, shape (2, 2) (kg m^2 / rad); M depends on q2 only, so dM/dq1 = 0."""
        raise NotImplementedError

    def bias_jacobians(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dh/dq, dh/dq') of h(q, q') = C q' + G, each shape (2, 2), entry [i, j] = dh_i/d(.)_j."""
        raise NotImplementedError

    def accel_matrix(self, q: np.ndarray, dq: np.ndarray,
                     tau: np.ndarray) -> np.ndarray:
        """Return q'' from eq. 1 by a linear solve, shape (2,)."""
        return np.linalg.solve(self.inertia(q), np.asarray(tau) - self.bias(q, dq))

    def energy(self, q: np.ndarray, dq: np.ndarray) -> float:
        """Return the total energy, kinetic plus potential (J)."""
        dq = np.asarray(dq, dtype=float)
        return float(0.5 * dq @ self.inertia(q) @ dq + self.potential(q[0], q[1]))

    def det_inertia(self, q2: np.ndarray | float) -> np.ndarray | float:
        """Return det M as a function of q2 (vectorised)."""
        m11, m12, m22 = self._inertia_entries(np.cos(q2))
        return m11 * m22 - m12 * m12

    def check_property1(self, samples: int = 3601) -> None:
        """Refuse a non-positive-definite inertia matrix (Property 1).

        Raises UnphysicalModelError naming the parameter set, the fraction of
        q2 where det M <= 0 and the minimum of det M.
        """
        q2 = np.linspace(-math.pi, math.pi, samples)
        det = np.asarray(self.det_inertia(q2))
        m11 = self._inertia_entries(np.cos(q2))[0]
        bad = (det <= 0.0) | (m11 <= 0.0)
        if bad.any():
            k = int(np.argmin(det))
            raise UnphysicalModelError(
                f'{self.label}: the inertia matrix is not positive definite '
                f'(Property 1 fails): det M <= 0 for {100.0 * bad.mean():.0f} % '
                f'of q2 in [-pi, pi], minimum det M = {det[k]:.4e} at '
                f'q2 = {q2[k]:.4f} rad. No masses and lengths produce these '
                'parameters; pass allow_unphysical=True to use them anyway.')

    def det_range(self, samples: int = 3601) -> tuple[float, float]:
        """(min, max) of det M over q2 in [-pi, pi]."""
        det = np.asarray(self.det_inertia(np.linspace(-math.pi, math.pi, samples)))
        return float(det.min()), float(det.max())

    def __repr__(self) -> str:
        return f'{type(self).__name__}({self.params!r})'


class Acrobot(Model):
    """Acrobot, class I (eq. 31): q1 passive from upright, torque on q2.

    q2 = pi is the straight arm (the printed form has -2 a3 cos q2).
    """

    name = 'acrobot'
    kind = ACROBOT
    n_params = 5
    actuated = 1
    passive = 0

    def _set_constants(self) -> None:
        self.a1, self.a2, self.a3, self.a4, self.a5 = self.params

    def potential(self, q1: float, q2: float) -> float:
        """V(q) with G = dV/dq (N m)."""
        return self.a4 * math.cos(q1) - self.a5 * math.cos(q1 + q2)

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """h(q, q') = C(q, q') q' + G(q), shape (2,) (N m), eq. 31."""
        s1, s2, s12 = np.sin(q[0]), np.sin(q[1]), np.sin(q[0] + q[1])
        c = np.array([2 * self.a3 * dq[0] * dq[1] * s2 + self.a3 * dq[1] ** 2 * s2,
                      -self.a3 * dq[0] ** 2 * s2])
        g = np.array([-self.a4 * s1 + self.a5 * s12, self.a5 * s12])
        return c + g

    def inertia_derivative(self, q: np.ndarray) -> np.ndarray:
        """dM/dq2, shape (2, 2) (kg m^2 / rad)."""
        s2 = self.a3 * np.sin(q[1])
        return np.array([[2.0 * s2, s2], [s2, 0.0]])

    def bias_jacobians(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dh/dq, dh/dq'), each shape (2, 2), entry [i, j] = dh_i/d(.)_j."""
        a3, a4, a5 = self.a3, self.a4, self.a5
        s2, c2 = np.sin(q[1]), np.cos(q[1])
        c12 = a5 * np.cos(q[0] + q[1])
        w = dq[1] * (2.0 * dq[0] + dq[1])
        dh_dq = np.array([[-a4 * np.cos(q[0]) + c12, a3 * c2 * w + c12],
                          [c12, -a3 * c2 * dq[0] ** 2 + c12]])
        dh_ddq = np.array([[2.0 * a3 * s2 * dq[1], 2.0 * a3 * s2 * (dq[0] + dq[1])],
                           [-2.0 * a3 * s2 * dq[0], 0.0]])
        return dh_dq, dh_ddq


class Planar(Model):
    """Planar class-II arm (eq. 37): q = (q_a, q_u), torque on q_a, G = 0."""

    name = 'planar'
    kind = PLANAR
    n_params = 3
    actuated = 0
    passive = 1

    def _set_constants(self) -> None:
        self.a1, self.a2, self.a3 = self.params

    def potential(self, q1: float, q2: float) -> float:
        """V(q) with G = dV/dq (N m): 0, no gravity."""
        return 0.0

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """h(q, q') = C(q, q') q' + G(q), shape (2,) (N m), eq. 37."""
        s = np.sin(q[1])
        return np.array([-self.a2 * s * (2 * dq[0] * dq[1] + dq[1] ** 2),
                         self.a2 * s * dq[0] ** 2])

    def inertia_derivative(self, q: np.ndarray) -> np.ndarray:
        """dM/dq2, shape (2, 2) (kg m^2 / rad)."""
        s = self.a2 * np.sin(q[1])
        return np.array([[-2.0 * s, -s], [-s, 0.0]])

    def bias_jacobians(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dh/dq, dh/dq'), each shape (2, 2), entry [i, j] = dh_i/d(.)_j."""
        a2 = self.a2
        s, c = np.sin(q[1]), np.cos(q[1])
        dh_dq = np.array([[0.0, -a2 * c * dq[1] * (2.0 * dq[0] + dq[1])],
                          [0.0, a2 * c * dq[0] ** 2]])
        dh_ddq = np.array([[-2.0 * a2 * s * dq[1], -2.0 * a2 * s * (dq[0] + dq[1])],
                           [2.0 * a2 * s * dq[0], 0.0]])
        return dh_dq, dh_ddq


ACROBOT_DEFAULT = (0.0043, 0.00506, 0.00338, 0.0493, 0.0379)
"""Eq. 32 with the corrected a3 = 0.00338 (spec section 1)."""

ACROBOT_PRINTED = (0.0043, 0.00506, 0.0338, 0.0493, 0.0379)
"""Eq. 32 as printed: unphysical, refused unless explicitly allowed."""

PLANAR_DEFAULT = (0.05653, 0.01081, 0.01341)

DEFAULTS = {'acrobot': ACROBOT_DEFAULT, 'planar': PLANAR_DEFAULT}
MODELS: dict[str, type[Model]] = {'acrobot': Acrobot, 'planar': Planar}


def _label(name: str, params: tuple[float, ...]) -> str:
    if name == 'acrobot' and params == ACROBOT_PRINTED:
        return 'acrobot (printed eq. 32, a3 = 0.0338)'
    if params == DEFAULTS[name]:
        return f'{name} (default)'
    return f'{name} {params}'


def make_model(name: str, params: tuple[float, ...] | list[float] | None = None,
               *, allow_unphysical: bool = False,
               physical: PhysicalParams | None = None) -> Model:
    """Build a model by name from lumped or physical parameters.

    An empty parameter list means the model's default set.
    """
    try:
        cls = MODELS[name]
    except KeyError:
        raise ValueError(f'unknown model {name!r}; choose one of {sorted(MODELS)}') from None
    if physical is not None:
        params = physical.acrobot() if name == 'acrobot' else physical.planar()
    if params is not None and len(params) == 0:
        params = None
    return cls(params, allow_unphysical=allow_unphysical)

"""The laws for N runs at once (beyond the paper): paper, tvlqr and tvlqr_smc on arrays.

``torque(k, x, r)`` takes the measured states x as four arrays of shape (N,),
the shared reference sample r (a list of floats, as Reference.sample) and
returns (u, switch torque), each shape (N,) in N m. The operations repeat
those of ``PaperLaw.torque`` and ``TVLQR.torque`` in the same order, so that
each run equals the single-run law (see uaman_sim.batch).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uaman_control.law import PaperLaw
from uaman_control.tvlqr import TVLQR, TVLQRSMC
from uaman_sim.batch import Arrays, BatchModel, Param, Terms

__all__ = ['BatchPaperLaw', 'BatchTVLQR', 'batch_clip']


def batch_clip(u: np.ndarray, limit: Param) -> np.ndarray:
    """``law.clip`` per run: saturate u to +-limit where limit > 0."""
    if isinstance(limit, np.ndarray):
        on = limit > 0.0
        return np.where(on & (u > limit), limit, np.where(on & (u < -limit), -limit, u))
    if limit > 0.0:
        return np.where(u > limit, limit, np.where(u < -limit, -limit, u))
    return u


class BatchPaperLaw:
    """The paper's discontinuous law (eqs. 4-15) of ``PaperLaw`` on N states.

    Args:
        model: the controller's model (parameters float or shape (N,), e.g. per-run model errors).
        gamma, alpha, eta, boundary_layer: shared floats; torque_limit: float or shape (N,).
    """

    name = 'paper'

    def __init__(self, model: BatchModel, *, gamma: float, alpha: float, eta: float,
                 torque_limit: Param = 0.0, boundary_layer: float = 0.0) -> None:
        PaperLaw(None, gamma=gamma, alpha=alpha, eta=eta,  # type: ignore[arg-type]
                 boundary_layer=boundary_layer)  # the same checks of the gains
        self.model = model
        self.gamma = float(gamma)
        self.alpha = float(alpha)
        self.eta = float(eta)
        self.torque_limit = torque_limit
        self.boundary_layer = float(boundary_layer)
        a2 = model.params[1] if model.actuated == 1 else None
        self._c2sq = None if a2 is None else a2 * a2  # acrobot: column 2 of M ends in M22 = a2

    @classmethod
    def of(cls, law: PaperLaw, model: BatchModel | None = None) -> 'BatchPaperLaw':
        return cls(model or BatchModel.of(law.model), gamma=law.gamma, alpha=law.alpha, eta=law.eta,
                   torque_limit=law.torque_limit, boundary_layer=law.boundary_layer)

    def reset(self) -> None:
        pass

    def torque(self, k: int, x: Arrays, r: Sequence[float],
               terms: Terms | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(u, switch torque) of eq. 8; ``terms``: this law's model terms at x, if known."""
        g, a = self.gamma, self.alpha
        x0, x1, x2, x3 = x
        e1 = x0 - r[0]
        e2 = x1 - r[1]
        de1 = x2 - r[2]
        de2 = x3 - r[3]
        s1 = de1 + g * e1
        s2 = de2 + g * e2
        p1 = -g * de1 - a * s1
        p2 = -g * de2 - a * s2
        m11, m12, m22, h1, h2, det = terms if terms is not None else self.model.terms(x0, x1, x2, x3)
        if self.model.actuated == 0:
            sigma = (m22 * s1 - m12 * s2) / det
            c1, c2, hj = m11, m12, h1
            ncol = np.sqrt(c1 * c1 + c2 * c2)
        else:
            sigma = (m11 * s2 - m12 * s1) / det
            c1, c2, hj = m12, m22, h2
            ncol = np.sqrt(c1 * c1 + self._c2sq)
        eta = self.eta
        # -eta sign(sigma) / |M[:, j]|, 0 where |z| = 0 (ncol > 0 by Property 1): the
        # single law's (-eta (+-1)) / ncol, up to the sign of a zero
        scale = np.sign(sigma) * -eta / ncol
        eps = self.boundary_layer
        if eps > 0.0:
            nz = np.abs(sigma) * ncol
            scale = np.where(nz < eps, -eta * sigma / eps, scale)
        o1 = scale * c1
        o2 = scale * c2
        switch = c1 * o1 + c2 * o2
        u = c1 * (p1 + o1 + r[4]) + c2 * (p2 + o2 + r[5]) + hj
        return batch_clip(u, self.torque_limit), switch


class BatchTVLQR:
    """``TVLQR`` / ``TVLQRSMC`` on N states: u = u_ff,k - K_k e (- eta sign(K_k e)).

    Args:
        laws: one per-step law per gain set (the runs' controller models); all of
            one class and options but their models.
        group: shape (N,) of int, the gain set (index into laws) of each run;
            None: one set for every run.
        torque_limit: float or shape (N,) (N m); default the laws'.
    """

    def __init__(self, laws: Sequence[TVLQR], *, n: int, group: np.ndarray | None = None,
                 torque_limit: Param | None = None) -> None:
        first = laws[0]
        self.name = first.name
        self.smc = isinstance(first, TVLQRSMC)
        if any(type(law) is not type(first) for law in laws):
            raise ValueError('every gain set of a batch belongs to one law')
        self.n = int(n)
        self.dt = first.dt
        self._ia = first.model.actuated
        self._integral = first._integral
        self._last = first._last
        self.torque_limit = first.torque_limit if torque_limit is None else torque_limit
        if isinstance(first, TVLQRSMC):  # self.smc: the attributes only TVLQRSMC has
            self.smc_eta = first.smc_eta
            self.smc_boundary_layer = first.smc_boundary_layer
        if len(laws) == 1:
            self._K: list | np.ndarray = first._K
            self._uff: list | np.ndarray = first._uff
            self._group = None
        else:
            if group is None or len(group) != n:
                raise ValueError('several gain sets need a group index per run')
            # (steps, nk, sets) and (steps, sets): one gather of shape (nk, N) per step
            self._K = np.ascontiguousarray(np.stack([law.gains for law in laws], axis=-1))
            self._uff = np.ascontiguousarray(np.stack([law.u_ff for law in laws], axis=-1))
            self._group = np.asarray(group, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        self._z = np.zeros(self.n)
        self._no_switch = np.zeros(self.n)  # tvlqr has no switching term

    def torque(self, k: int, x: Arrays, r: Sequence[float],
               terms: Terms | None = None) -> tuple[np.ndarray, np.ndarray]:
        i = k if k < self._last else self._last
        if self._group is None:
            K = self._K[i]
            uff = self._uff[i]
        else:
            K = self._K[i][:, self._group]
            uff = self._uff[i][self._group]
        s = (K[0] * (x[0] - r[0]) + K[1] * (x[1] - r[1]) + K[2] * (x[2] - r[2])
             + K[3] * (x[3] - r[3]))
        if self._integral:
            if k == 0:
                self._z = np.zeros(self.n)
            s = s + K[4] * self._z
            ia = self._ia
            self._z = self._z + self.dt * (x[ia] - r[ia])
        if not self.smc:
            return batch_clip(uff - s, self.torque_limit), self._no_switch
        phi, eta = self.smc_boundary_layer, self.smc_eta
        if phi > 0.0:
            y = s / phi
            w = np.where(y > 1.0, -eta * 1.0, np.where(y < -1.0, -eta * -1.0, -eta * y))
        else:
            w = np.where(s > 0.0, -eta, np.where(s < 0.0, eta, 0.0))
        return batch_clip(uff - s + w, self.torque_limit), w

"""The laws for N runs at once (beyond the paper): paper, tvlqr and tvlqr_smc on arrays.

``torque(k, x, r, u, switch)`` takes the measured states x, shape (4, N)
(rows q1, q2, q1', q2'), the shared reference sample r as an array of shape
(7, 1) ([q_r, q_r', q_r'', u_ff] of Reference.sample, one column) and writes
the torque and the switching torque of each run into u and switch, each
shape (N,) (N m). The operations repeat those of ``PaperLaw.torque`` and
``TVLQR.torque`` in the same order, so that each run equals the single-run
law (see uaman_sim.batch); each numpy call works on whole rows, into
preallocated workspaces.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uaman_control.law import PaperLaw
from uaman_control.tvlqr import TVLQR, TVLQRSMC
from uaman_sim.batch import BatchModel, Param, Terms, Trig

__all__ = ['BatchPaperLaw', 'BatchTVLQR', 'batch_clip']


def batch_clip(u: np.ndarray, limit: Param) -> np.ndarray:
    """``law.clip`` per run, in place: saturate u (N,) to +-limit where limit > 0 (N m)."""
    if isinstance(limit, np.ndarray):
        on = limit > 0.0
        np.copyto(u, limit, where=on & (u > limit))
        np.copyto(u, -limit, where=on & (u < -limit))
    elif limit > 0.0:
        np.clip(u, -limit, limit, out=u)   # NaN stays NaN, as clip's comparisons leave it
    return u


class BatchPaperLaw:
    """The paper's discontinuous law (eqs. 4-15) of ``PaperLaw`` on N states.

    Args:
        law: the single-run law whose gains and torque limit it takes.
        model: the controller's model (parameters float or shape (N,), e.g. per-run model errors).
        n: number of runs (the size of the workspaces).
    """

    def __init__(self, law: PaperLaw, model: BatchModel, *, n: int) -> None:
        self.name = law.name
        self.model = model
        self.gamma, self.alpha, self.eta = law.gamma, law.alpha, law.eta
        self.torque_limit: Param = law.torque_limit
        self.boundary_layer = law.boundary_layer
        self.resize(n)

    @classmethod
    def of(cls, laws: Sequence[PaperLaw], *, n: int, group: np.ndarray | None = None,
           plant_model: BatchModel | None = None) -> 'BatchPaperLaw':
        """Return the batch of one law per controller model (the registry's batch form).

        laws: all of one config but their models; group: shape (N,) of int, the law
        (index into laws) of each run (None: one law for every run); plant_model: shared
        where the law's model is the plant's.
        """
        first = laws[0]
        if len(laws) == 1:
            same = plant_model is not None and first.model.params == plant_model.params
            model = plant_model if same else BatchModel.of(first.model)
        else:
            if group is None or len(group) != n:
                raise ValueError('several controller models need a group index per run')
            params = np.array([law.model.params for law in laws])[np.asarray(group)]   # (N, n_params)
            model = BatchModel(first.model.name, list(params.T.copy()))
        return cls(first, model, n=n)  # type: ignore[arg-type]

    def resize(self, n: int) -> None:
        """Workspaces for n runs."""
        self.n = int(n)
        self.trig, self.terms = self.model.workspaces(n)
        self._e = np.empty((4, n))
        self._s = np.empty((2, n))
        self._p = np.empty((2, n))
        self._t = np.empty((2, n))
        self._o = np.empty((2, n))
        self._sigma = np.empty(n)
        self._ncol = np.empty(n)
        self._scale = np.empty(n)
        self._nz = np.empty(n)
        self._mask = np.empty(n, dtype=bool)

    def reset(self) -> None:
        """Nothing to forget: the paper's law keeps nothing from step to step."""

    def torque(self, k: int, x: np.ndarray, r: np.ndarray, u: np.ndarray, switch: np.ndarray, *,
               terms: Terms | None = None, trig: Trig | None = None) -> None:
        """Write u and the switch torque of eq. 8 at the states x (4, N) into u, switch (N,).

        terms: this law's model terms at x, if known; trig: the sines and
        cosines of x, if known (else computed).
        """
        g, a = self.gamma, self.alpha
        e, s, p, t = self._e, self._s, self._p, self._t
        np.subtract(x, r[0:4], out=e)                   # (e1, e2, e1', e2')
        np.multiply(e[0:2], g, out=s)
        np.add(s, e[2:4], out=s)                        # s = e' + gamma e
        np.multiply(e[2:4], -g, out=p)
        np.multiply(s, a, out=t)
        np.subtract(p, t, out=p)                        # phi = -gamma e' - alpha s
        if terms is None:
            terms = self.model.terms(x, trig or self.model.trig(x, self.trig), self.terms)
        mm, det = terms.mm, terms.det
        sigma = self._sigma
        if self.model.actuated == 0:
            np.multiply(mm[0:3:2], s, out=t)            # (M22 s1, M12 s2)
            c, hj = mm[1:3], terms.h[0]                 # column 1 (M11, M12), h1
        else:
            np.multiply(mm[1:3], s[::-1], out=t)        # (M11 s2, M12 s1)
            c, hj = mm[2:4], terms.h[1]                 # column 2 (M12, M22), h2
        np.subtract(t[0], t[1], out=sigma)
        np.divide(sigma, det, out=sigma)                # sigma = (M^-1 s)_j
        ncol = self._ncol
        np.multiply(c, c, out=t)
        np.add(t[0], t[1], out=ncol)
        np.sqrt(ncol, out=ncol)                         # |M[:, j]|
        eta = self.eta
        # -eta sign(sigma) / |M[:, j]|, 0 where |z| = 0 (ncol > 0 by Property 1): the
        # single law's (-eta (+-1)) / ncol, up to the sign of a zero
        scale = self._scale
        np.sign(sigma, out=scale)
        np.multiply(scale, -eta, out=scale)
        np.divide(scale, ncol, out=scale)
        eps = self.boundary_layer
        if eps > 0.0:
            nz = self._nz
            np.abs(sigma, out=nz)
            np.multiply(nz, ncol, out=nz)
            np.less(nz, eps, out=self._mask)
            np.multiply(sigma, -eta, out=nz)
            np.divide(nz, eps, out=nz)
            np.copyto(scale, nz, where=self._mask)      # -eta sigma / eps inside the layer
        o = self._o
        np.multiply(c, scale, out=o)                    # omega's (o1, o2)
        np.multiply(c, o, out=t)
        np.add(t[0], t[1], out=switch)                  # c1 o1 + c2 o2
        np.add(p, o, out=p)
        np.add(p, r[4:6], out=p)
        np.multiply(c, p, out=p)
        np.add(p[0], p[1], out=u)
        np.add(u, hj, out=u)                            # c1 (p1 + o1 + r4) + c2 (...) + hj
        batch_clip(u, self.torque_limit)


class BatchTVLQR:
    """``TVLQR`` / ``TVLQRSMC`` on N states: u = u_ff,k - K_k e (- eta sign(K_k e)).

    Args:
        laws: one per-step law per gain set (the runs' controller models); all of
            one class and options but their models.
        group: shape (N,) of int, the gain set (index into laws) of each run;
            None: one set for every run.
    """

    def __init__(self, laws: Sequence[TVLQR], *, n: int, group: np.ndarray | None = None) -> None:
        first = laws[0]
        self.name = first.name
        self.smc = isinstance(first, TVLQRSMC)
        if any(type(law) is not type(first) for law in laws):
            raise ValueError('every gain set of a batch belongs to one law')
        self.dt = first.dt
        self._ia = first.model.actuated
        self._integral = first._integral
        self._last = first._last
        self.torque_limit = first.torque_limit
        if isinstance(first, TVLQRSMC):  # self.smc: the attributes only TVLQRSMC has
            self.smc_eta = first.smc_eta
            self.smc_boundary_layer = first.smc_boundary_layer
        if len(laws) == 1:
            # (steps, nk, 1) and (steps,): a gain column per step, broadcast over the runs
            self._K = np.ascontiguousarray(np.asarray(first.gains, dtype=float)[:, :, None])
            self._uff = np.asarray(first.u_ff, dtype=float).tolist()
            self._group = None
        else:
            if group is None or len(group) != n:
                raise ValueError('several gain sets need a group index per run')
            # (steps, nk, sets) and (steps, sets): one gather of shape (nk, N) per step
            self._K = np.ascontiguousarray(np.stack([law.gains for law in laws], axis=-1))
            self._uff = np.ascontiguousarray(np.stack([law.u_ff for law in laws], axis=-1))
            self._group = np.asarray(group, dtype=np.int64)
        self.resize(n)

    @classmethod
    def of(cls, laws: Sequence[TVLQR], *, n: int, group: np.ndarray | None = None,
           plant_model: BatchModel | None = None) -> 'BatchTVLQR':
        """Return the batch of one law per controller model (as BatchPaperLaw.of)."""
        return cls(laws, n=n, group=group)

    def resize(self, n: int) -> None:
        """Workspaces for n runs (one gain set: a batch of any size)."""
        if self._group is not None and n != len(self._group):
            raise ValueError(f'these gain sets are grouped for {len(self._group)} runs, not {n}')
        self.n = int(n)
        self._e = np.empty((4, n))
        self._s = np.empty(n)
        self._t = np.empty(n)
        self._mask = np.empty(n, dtype=bool)
        self.reset()

    def reset(self) -> None:
        """Forget the integral action's state (a new batch starts)."""
        self._z = np.zeros(self.n)

    def torque(self, k: int, x: np.ndarray, r: np.ndarray, u: np.ndarray, switch: np.ndarray, *,
               terms: Terms | None = None, trig: Trig | None = None) -> None:
        """Write u and the switch torque at the states x (4, N) into u, switch (N,) (tvlqr: 0)."""
        i = k if k < self._last else self._last
        if self._group is None:
            K = self._K[i]
            uff = self._uff[i]
        else:
            K = self._K[i][:, self._group]
            uff = self._uff[i][self._group]
        e, s = self._e, self._s
        np.subtract(x, r[0:4], out=e)
        np.multiply(e, K[0:4], out=e)                   # K_i (x_i - r_i)
        np.add(e[0], e[1], out=s)
        np.add(s, e[2], out=s)
        np.add(s, e[3], out=s)                          # s = K e
        if self._integral:
            t, z = self._t, self._z
            if k == 0:
                z[...] = 0.0
            np.multiply(z, K[4], out=t)
            np.add(s, t, out=s)
            ia = self._ia
            np.subtract(x[ia], r[ia], out=t)
            np.multiply(t, self.dt, out=t)
            np.add(z, t, out=z)
        np.subtract(uff, s, out=u)
        if not self.smc:
            switch[...] = 0.0                           # tvlqr has no switching term
            batch_clip(u, self.torque_limit)
            return
        phi, eta = self.smc_boundary_layer, self.smc_eta
        if phi > 0.0:
            np.divide(s, phi, out=switch)
            np.clip(switch, -1.0, 1.0, out=switch)      # NaN stays NaN, as the single law's
            np.multiply(switch, -eta, out=switch)       # -eta sat(s / phi)
        else:
            np.sign(s, out=switch)
            np.multiply(switch, -eta, out=switch)       # -eta sign(s), 0 at s = 0 ...
            np.isnan(s, out=self._mask)
            np.copyto(switch, 0.0, where=self._mask)    # ... and where s is NaN, as the single law
        np.add(u, switch, out=u)
        batch_clip(u, self.torque_limit)

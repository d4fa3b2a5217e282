"""The batch's compiled inner loop (beyond the paper): a chunk of paper-law steps per run, in numba.

``batch_loop`` (uaman_studies.batch) steps N runs of the paper's law chunk by
chunk; with numba installed and neither a sensor nor an actuator model in
the loop, ``paper_chunk`` makes the chunk's steps run by run, each step the
single run's arithmetic (``uaman_control.law.paper_torque`` compiled here,
the model's in ``uaman_sim.compiled``): the law at x_k (sharing the plant's sines and
cosines, and its terms where the models are equal), then one Euler or RK4
step. The divergence rule and the metrics stay the batch's (numpy, per
chunk). ``usable`` says when the kernel applies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uaman_control.law import paper_torque as single_paper_torque
from uaman_control.batch import BatchPaperLaw
from uaman_sim.compiled import (AVAILABLE, PLANAR, derivative, derivative_at, jit, terms, trig,
                                using_svml)

__all__ = ['EULER', 'KERNELS', 'RK4', 'PaperChunk', 'paper_chunk', 'usable']

EULER = 0
RK4 = 1

paper_torque = jit(single_paper_torque)
"""``uaman_control.law.paper_torque`` (the arithmetic of ``PaperLaw.torque``) compiled: one source."""

KERNELS = ('auto', 'numba', 'numpy')
"""batch_loop's kernel choices: numba where usable (auto), numba or fail, the numpy steps."""


def usable(law: Any, sensor: Any, actuator: Any) -> str:
    """Return '' when the compiled kernel can run this loop, else why not (one phrase)."""
    if not AVAILABLE:
        return 'numba is not installed'
    if using_svml():
        return ('numba uses Intel SVML here, whose sin and cos are not libm\'s (numba was imported '
                'before uaman: set NUMBA_DISABLE_INTEL_SVML=1)')
    if not isinstance(law, BatchPaperLaw):
        return f'the kernel holds the paper law only, not {law.name}'
    if sensor is not None or actuator is not None:
        return 'the kernel holds no sensor or actuator model'
    if isinstance(law.torque_limit, np.ndarray):
        return 'the kernel holds one torque limit for every run'
    return ''


def _params(model: Any, n: int) -> np.ndarray:
    """Return a model's a1..a5 per run, shape (n, 5) (the planar arm's a4, a5 are 0)."""
    p = np.zeros((n, 5))
    for j, a in enumerate(model.params):
        p[:, j] = a
    return p


class PaperChunk:
    """The compiled paper-law steps of one batch: its constants, then ``run`` per chunk.

    Args:
        plant: the BatchPlant; law: the BatchPaperLaw; n: number of runs.
    """

    def __init__(self, plant: Any, law: Any, n: int) -> None:
        self.kind = plant.model.kind
        if law.model.kind != self.kind:
            raise ValueError('the law and the plant model different arms')
        self.pp = _params(plant.model, n)
        self.same = law.model is plant.model  # make_batch shares the plant's model where equal
        self.lp = self.pp if self.same else _params(law.model, n)
        self.integrator = EULER if plant.integrator == 'euler' else RK4
        self.dt = plant.dt
        self.friction = plant.friction
        self.gains = (law.gamma, law.alpha, law.eta, law.boundary_layer, float(law.torque_limit))

    def run(self, xb: np.ndarray, rows: np.ndarray, k0: int, steps: int, u: np.ndarray,
            switch: np.ndarray) -> None:
        """Step every run ``steps`` times from xb[0]: states into xb[1..], torques into u, switch.

        xb: (>= steps + 1, 4, N) (rad, rad/s); rows: the reference samples (all, 7);
        k0: the step of xb[0]; u, switch: (>= steps, N) (N m).
        """
        g, a, eta, eps, limit = self.gains
        paper_chunk(self.kind, self.pp, self.lp, self.same, self.integrator, self.dt,
                    self.friction[0], self.friction[1], g, a, eta, eps, limit,
                    xb, rows, k0, steps, u, switch)


@jit
def paper_chunk(kind: int, pp: Any, lp: Any, same: bool, integrator: int, dt: float, f1: float,
                f2: float, gamma: float, alpha: float, eta: float, eps: float, limit: float,
                xb: Any, rows: Any, k0: int, steps: int, ub: Any, swb: Any) -> None:
    """Make ``steps`` closed-loop steps of each run (``closed_loop``, paper law, no sensor or actuator).

    pp, lp: the plant's and the law's parameters per run (N, 5); the rest as ``PaperChunk.run``.
    Step by step over all runs (the runs of one step are independent, so their libm calls
    overlap in the CPU; run by run, each step waits for the last: 72 against 68 ns a
    run-step with Euler, 286 against 234 with RK4, N = 1000).
    """
    n = xb.shape[2]
    actuated = 0 if kind == PLANAR else 1
    h = 0.5 * dt
    w = dt / 6.0
    for j in range(steps):
        r = rows[k0 + j]
        for i in range(n):
            p = pp[i]
            q = lp[i]
            x0, x1, x2, x3 = xb[j, 0, i], xb[j, 1, i], xb[j, 2, i], xb[j, 3, i]
            s1, s2, s12, c2 = trig(kind, x0, x1)
            m11, m12, m22, h1, h2 = terms(kind, p, s1, s2, s12, c2, x2, x3)
            # the law's model terms: the plant's where the models are equal
            l11, l12, l22, g1, g2 = ((m11, m12, m22, h1, h2) if same
                                     else terms(kind, q, s1, s2, s12, c2, x2, x3))
            u, sw = paper_torque(actuated, x0, x1, x2, x3, r, gamma, alpha, eta, eps, limit,
                                 l11, l12, l22, g1, g2)
            ub[j, i] = u
            swb[j, i] = sw
            k10, k11, k12, k13 = derivative_at(kind, f1, f2, x2, x3, u, m11, m12, m22, h1, h2)
            if integrator == EULER:
                x0, x1, x2, x3 = x0 + dt * k10, x1 + dt * k11, x2 + dt * k12, x3 + dt * k13
            else:
                k20, k21, k22, k23 = derivative(kind, p, f1, f2, x0 + h * k10, x1 + h * k11,
                                                x2 + h * k12, x3 + h * k13, u)
                k30, k31, k32, k33 = derivative(kind, p, f1, f2, x0 + h * k20, x1 + h * k21,
                                                x2 + h * k22, x3 + h * k23, u)
                k40, k41, k42, k43 = derivative(kind, p, f1, f2, x0 + dt * k30, x1 + dt * k31,
                                                x2 + dt * k32, x3 + dt * k33, u)
                x0 = x0 + w * (k10 + 2.0 * (k20 + k30) + k40)
                x1 = x1 + w * (k11 + 2.0 * (k21 + k31) + k41)
                x2 = x2 + w * (k12 + 2.0 * (k22 + k32) + k42)
                x3 = x3 + w * (k13 + 2.0 * (k23 + k33) + k43)
            xb[j + 1, 0, i] = x0
            xb[j + 1, 1, i] = x1
            xb[j + 1, 2, i] = x2
            xb[j + 1, 3, i] = x3

"""The plant's per-run arithmetic compiled with numba (beyond the paper): model terms, derivatives.

Scalar functions for one run, compiled by ``numba.njit`` when numba is
installed (``AVAILABLE``): the model's fast form is ``uaman_sim.model``'s
own functions compiled, and so is ``uaman_sim.plant.derivative_at`` (one
source); the kernel's integrator steps (uaman_studies.kernel) repeat the
integrators' operations in the same order (the batch tests hold the compiled
runs equal to the single-run simulator). Compiled without fast-math (no reassociation, no
fused multiply-add) and with Intel SVML off: sin and cos are libm's, as
Python's ``math`` and numpy's are here. Model kinds: ACROBOT (eq. 31,
actuated joint 2) and PLANAR (eq. 37, actuated joint 1); parameters p are
a1..a5 (the planar arm uses a1..a3), shape (5,).
"""

from __future__ import annotations

import os
from typing import Any, Callable

from uaman_sim import model, plant
from uaman_sim.model import ACROBOT, PLANAR

os.environ.setdefault('NUMBA_DISABLE_INTEL_SVML', '1')  # libm's sin and cos, not SVML's

numba: Any
try:
    import numba
except ImportError:  # the numpy batch (uaman_sim.batch) does everything without it
    numba = None

__all__ = ['ACROBOT', 'AVAILABLE', 'PLANAR', 'derivative', 'derivative_at', 'jit', 'terms',
           'trig', 'using_svml']

AVAILABLE = numba is not None
"""True when numba is installed and the compiled batch kernel can be used."""


def jit(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Compile fn with ``numba.njit`` (cached, no fast-math); without numba, return it as it is."""
    if numba is None:
        return fn
    return numba.njit(cache=True, fastmath=False, error_model='numpy')(fn)


def using_svml() -> bool:
    """Tell whether numba compiles with Intel SVML (then sin and cos are not libm's)."""
    return numba is not None and bool(getattr(numba.config, 'USING_SVML', False))


trig = jit(model.trig_of)
"""``uaman_sim.model.trig_of`` compiled."""
terms = jit(model.terms_of)
"""``uaman_sim.model.terms_of`` compiled: (M11, M12, M22, h1, h2) as the single run's."""


@jit
def derivative(kind: int, p: Any, f1: float, f2: float, q1: float, q2: float, dq1: float,
               dq2: float, u: float) -> tuple[float, float, float, float]:
    """Return x' = (q', q'') for the torque u (N m) (``Plant.derivative``); f1, f2: friction."""
    s1, s2, s12, c2 = trig(kind, q1, q2)
    m11, m12, m22, h1, h2 = terms(kind, p, s1, s2, s12, c2, dq1, dq2)
    return derivative_at(kind, f1, f2, dq1, dq2, u, m11, m12, m22, h1, h2)


derivative_at = jit(plant.derivative_at)
"""``uaman_sim.plant.derivative_at`` compiled."""

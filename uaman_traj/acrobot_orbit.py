"""The Acrobot's inverted periodic motion (spec section 2, eqs. 33-36).

On the virtual constraint y = 2 q1 + q2 - phi = 0 the unactuated row of
eq. 31 reduces to the corrected zero dynamics

    (a1 - a2) q1'' = a4 sin q1 - a5 sin(phi - q1),

which we integrate with an 8th-order Runge-Kutta scheme (DOP853) at tight
tolerances; q2 = phi - 2 q1 follows exactly.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from uaman_sim.model import Acrobot, Model
from uaman_traj.reference import Reference

__all__ = ['acrobot_orbit', 'continue_orbit', 'u_bar', 'zero_dynamics_accel']


def zero_dynamics_accel(model: Acrobot, q1: np.ndarray | float,
                        phi: float = math.pi) -> np.ndarray | float:
    """q1'' on the virtual constraint (corrected eq. 36)."""
    return (model.a4 * np.sin(q1) - model.a5 * np.sin(phi - q1)) / (model.a1 - model.a2)


def u_bar(model: Model, q: np.ndarray, dq: np.ndarray) -> float:
    """Eq. 34: u = (E M^-1 B)^-1 E M^-1 h with E = -[2, 1]; keeps y'' = 0."""
    e = np.array([-2.0, -1.0])
    m = model.inertia(q)
    minv_b = np.linalg.solve(m, model.B)
    minv_h = np.linalg.solve(m, model.bias(q, dq))
    return float((e @ minv_h) / (e @ minv_b))


def acrobot_orbit(model: Acrobot, *, duration: float, dt: float = 1e-3,
                  q1_0: float = 0.3, dq1_0: float = 0.0, phi: float = math.pi,
                  rtol: float = 1e-12, atol: float = 1e-13) -> Reference:
    """Sample the inverted periodic motion on [0, duration] with period dt.

    The default start is q_r(0) = (0.3, pi - 0.6) at rest.
    """
    if not isinstance(model, Acrobot):
        raise ValueError('the inverted periodic motion is defined for the Acrobot model')
    if not (duration > 0 and dt > 0):
        raise ValueError('duration and dt must be positive')
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt

    def f(_t: float, y: np.ndarray) -> list:
        return [y[1], zero_dynamics_accel(model, y[0], phi)]

    sol = solve_ivp(f, (0.0, t[-1]), [q1_0, dq1_0], method='DOP853', t_eval=t,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f'zero-dynamics integration failed: {sol.message}')
    q1, dq1 = sol.y
    ddq1 = zero_dynamics_accel(model, q1, phi)
    q = np.column_stack([q1, phi - 2.0 * q1])
    dq = np.column_stack([dq1, -2.0 * dq1])
    ddq = np.column_stack([ddq1, -2.0 * ddq1])
    return Reference(model=model, dt=dt, q=q, dq=dq, ddq=ddq,
                     description=f'acrobot inverted periodic motion, q1(0) = {q1_0}, phi = {phi:.6f}',
                     info={'kind': 'acrobot_orbit', 'q1_0': q1_0, 'dq1_0': dq1_0, 'phi': phi})


def continue_orbit(reference: Reference, extra: float) -> Reference:
    """Return the orbit ``reference`` (from ``acrobot_orbit``) continued by ``extra`` s.

    The zero dynamics are integrated on from the last sample (q1, q1'), so the
    motion goes on periodically for as long as it is asked to; every sample
    keeps its feasibility residual (~1e-15 N m). Shapes grow by
    round(extra / dt) samples.
    """
    info = reference.info
    if info.get('kind') != 'acrobot_orbit' or not isinstance(reference.model, Acrobot):
        raise ValueError('only the inverted periodic motion is continued')
    q1, dq1 = float(reference.q[-1, 0]), float(reference.dq[-1, 0])
    more = acrobot_orbit(reference.model, duration=extra, dt=reference.dt, q1_0=q1, dq1_0=dq1,
                         phi=info['phi'])
    return Reference(model=reference.model, dt=reference.dt,
                     q=np.vstack([reference.q, more.q[1:]]), dq=np.vstack([reference.dq, more.dq[1:]]),
                     ddq=np.vstack([reference.ddq, more.ddq[1:]]),
                     u_ff=np.concatenate([reference.u_ff, more.u_ff[1:]]),
                     description=reference.description, info=dict(info))

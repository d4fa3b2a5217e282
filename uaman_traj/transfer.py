"""Class-II transfers between static configurations (spec section 2, eqs. 38-41).

The actuated joint follows a tanh step from q_a0 to q_af plus two sech bumps

    q_a(t) = q_a0 + (q_af - q_a0) (1 + tanh(k (t - t_m))) / 2
             + alpha1 sech(w (t - c1)) + alpha2 sech(w (t - c2)),

with c1 = (t0 + t_m) / 2 and c2 = (t_m + tf) / 2. The spec does not reproduce
the printed constants a4..a9, so uaman reads them as: the step centred at t_m
with k = 20 / (tf - t0) and bumps with w = 40 / (tf - t0), so that every tail
is below 2 e^-10 ~ 1e-4 of its amplitude at t0 and tf. The unactuated joint
follows from the unactuated row (eq. 41),

    q_u'' = -((a3 + a2 cos q_u) q_a'' + a2 q_a'^2 sin q_u) / a3,

and alpha1, alpha2 are solved by shooting on q_u(tf) = q_uf, q_u'(tf) = 0.
Solved plans can be kept in a directory (``cache_dir``; the nodes use
``uaman_traj.cache.reference_cache_dir()``): a kept plan is used only after one
integration shows that it still solves its transfer.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy
from scipy.integrate import solve_ivp
from scipy.optimize import root

from uaman_sim.model import Planar
from uaman_traj import cache
from uaman_traj.reference import Reference

__all__ = ['TABLE1', 'Transfer', 'TransferPlan', 'plan_transfer', 'transfer_sequence']

TABLE1 = {
    'T1': {'start': (-math.pi / 6, math.pi / 6), 'goal': (0.0, 0.0), 't0': 0.0, 'tf': 5.0,
           'alpha': (-0.3189, -0.3775)},
    'T2': {'start': (0.0, 0.0), 'goal': (0.0, math.pi / 2), 't0': 5.0, 'tf': 10.0,
           'alpha': (-0.6204, 0.9552)},
}
"""The paper's Table 1, for comparison only: uaman never uses these alphas."""

_RTOL = 1e-12
_ATOL = 1e-13

_METHOD = 'transfer-v1'  # part of every cache key: change it when the profile or the solver changes
_MEMORY: dict[str, TransferPlan] = {}


@dataclass(frozen=True)
class Transfer:
    """The q_a profile of eqs. 38-40 on [t0, tf] (rad, s)."""

    start: tuple[float, float]
    goal: tuple[float, float]
    t0: float
    tf: float
    alpha: tuple[float, float] = (0.0, 0.0)
    tm: float | None = None

    def __post_init__(self) -> None:
        if not self.tf > self.t0:
            raise ValueError(f'a transfer needs tf > t0, got t0 = {self.t0}, tf = {self.tf}')
        tm = self.t_m
        if not self.t0 < tm < self.tf:
            raise ValueError(f't_m = {tm} must lie inside ({self.t0}, {self.tf})')

    @property
    def t_m(self) -> float:
        return 0.5 * (self.t0 + self.tf) if self.tm is None else float(self.tm)

    def constants(self) -> tuple[float, float, float, float]:
        """(k, w, c1, c2) of the profile."""
        span = self.tf - self.t0
        tm = self.t_m
        return 20.0 / span, 40.0 / span, 0.5 * (self.t0 + tm), 0.5 * (tm + self.tf)

    def actuated(self, t):
        """q_a, q_a', q_a'' at t (scalars or arrays)."""
        k, w, c1, c2 = self.constants()
        d = self.goal[0] - self.start[0]
        th = np.tanh(k * (t - self.t_m))
        sh2 = 1.0 - th * th
        q = self.start[0] + 0.5 * d * (1.0 + th)
        dq = 0.5 * d * k * sh2
        ddq = -d * k * k * sh2 * th
        for a, c in ((self.alpha[0], c1), (self.alpha[1], c2)):
            x = w * (t - c)
            s = 1.0 / np.cosh(x)
            tt = np.tanh(x)
            q = q + a * s
            dq = dq - a * w * s * tt
            ddq = ddq + a * w * w * s * (1.0 - 2.0 * s * s)
        return q, dq, ddq

    def integrate(self, model: Planar, t_eval: np.ndarray | None = None):
        """Integrate eq. 41 from (q_u0, 0); returns the solve_ivp solution."""
        a2, a3 = model.a2, model.a3

        def f(t, y):
            _, dqa, ddqa = self.actuated(t)
            return [y[1], -((a3 + a2 * math.cos(y[0])) * ddqa
                            + a2 * dqa * dqa * math.sin(y[0])) / a3]

        sol = solve_ivp(f, (self.t0, self.tf), [self.start[1], 0.0], method='DOP853',
                        t_eval=t_eval, rtol=_RTOL, atol=_ATOL)
        if not sol.success:
            raise RuntimeError(f'eq. 41 integration failed: {sol.message}')
        return sol

    def end_error(self, model: Planar) -> tuple[float, float]:
        """(q_u(tf) - q_uf, q_u'(tf)): zero when the transfer ends at rest on target."""
        sol = self.integrate(model)
        return float(sol.y[0, -1] - self.goal[1]), float(sol.y[1, -1])


@dataclass(frozen=True)
class TransferPlan:
    """A solved transfer and how it compares with the paper."""

    transfer: Transfer
    residual: tuple[float, float]
    actuated_end_error: tuple[float, float]
    iterations: int


def plan_transfer(model: Planar, *, start: tuple[float, float], goal: tuple[float, float],
                  t0: float, tf: float, tm: float | None = None,
                  guess: tuple[float, float] = (0.0, 0.0), tol: float = 1e-10,
                  cache_dir: str | Path | None = None) -> TransferPlan:
    """Solve alpha1, alpha2 by shooting so that q_u ends at q_uf at rest.

    With ``cache_dir``, a plan solved before for the same inputs (kept in
    this process and in cache_dir) is taken instead, once its residual is
    below ``tol`` again; a new plan is written there.

    Raises RuntimeError when the shooting does not converge to ``tol``.
    """
    if not isinstance(model, Planar):
        raise ValueError('class-II transfers are defined for the planar model')
    base = Transfer(start=tuple(start), goal=tuple(goal), t0=t0, tf=tf, tm=tm)
    if cache_dir is None:
        return _solve(model, base, guess=guess, tol=tol)
    # the library versions too: where several alphas solve a transfer, another scipy may pick another
    key = cache.key(_METHOD, scipy.__version__, np.__version__, model.a2, model.a3, *base.start,
                    *base.goal, base.t0, base.tf, base.t_m, *guess, tol)
    path = Path(cache_dir) / f'transfer-{key}.json'
    plan, solved = _MEMORY.get(key), False
    if plan is None:
        plan = _kept(model, base, cache.read_json(path), tol=tol)
    if plan is None:
        plan, solved = _solve(model, base, guess=guess, tol=tol), True
    _MEMORY[key] = plan
    if solved or not path.exists():  # a damaged file is replaced
        tr = plan.transfer
        doc = {'alpha': list(tr.alpha), 'iterations': plan.iterations, 'residual': list(plan.residual),
               'start': list(tr.start), 'goal': list(tr.goal), 't0': tr.t0, 'tf': tr.tf, 'tm': tr.t_m,
               'method': _METHOD}
        try:
            cache.write_atomically(path, lambda tmp: tmp.write_text(json.dumps(doc, indent=1) + '\n'))
        except OSError:
            pass  # a cache that cannot be written only costs the next start-up its shooting
    return plan


def _kept(model: Planar, base: Transfer, doc, *, tol: float) -> TransferPlan | None:
    """The plan of a cache file, if it still solves the transfer to tol (one integration)."""
    try:
        a1, a2 = (float(a) for a in doc['alpha'])
        plan = _plan(model, base, alpha=(a1, a2), iterations=int(doc['iterations']))
    except (TypeError, KeyError, ValueError, RuntimeError, OverflowError):  # missing or damaged
        return None
    return plan if max(abs(r) for r in plan.residual) < tol else None


def _plan(model: Planar, base: Transfer, *, alpha: tuple[float, float], iterations: int,
          residual: tuple[float, float] | None = None) -> TransferPlan:
    """The plan of base with these alphas; ``residual`` integrated unless given."""
    tr = Transfer(start=base.start, goal=base.goal, t0=base.t0, tf=base.tf, tm=base.tm,
                  alpha=(float(alpha[0]), float(alpha[1])))
    r = tr.end_error(model) if residual is None else residual
    qa_t0 = float(tr.actuated(tr.t0)[0]) - tr.start[0]
    qa_tf = float(tr.actuated(tr.tf)[0]) - tr.goal[0]
    return TransferPlan(transfer=tr, residual=(float(r[0]), float(r[1])),
                        actuated_end_error=(qa_t0, qa_tf), iterations=iterations)


def _solve(model: Planar, base: Transfer, *, guess: tuple[float, float], tol: float) -> TransferPlan:
    """The shooting itself."""
    start, goal, t0, tf, tm = base.start, base.goal, base.t0, base.tf, base.tm

    def err(alpha):
        return np.array(Transfer(start=base.start, goal=base.goal, t0=t0, tf=tf, tm=tm,
                                 alpha=(float(alpha[0]), float(alpha[1]))).end_error(model))

    candidates = [np.asarray(guess, dtype=float)] + _scan(model, base)
    found = []
    for g in candidates:
        sol = root(err, g, method='hybr', tol=1e-13, options={'factor': 0.1})
        r = err(sol.x)
        if np.abs(r).max() < tol:
            found.append((float(np.hypot(*sol.x)), sol, r))
            if len(found) >= 3:
                break
    if not found:
        raise RuntimeError(
            f'shooting did not converge for start {start} -> goal {goal} on [{t0}, {tf}] s')
    # several (alpha1, alpha2) can solve the same transfer: take the smallest
    _, sol, r = min(found, key=lambda f: f[0])
    return _plan(model, base, alpha=(float(sol.x[0]), float(sol.x[1])), iterations=int(sol.nfev),
                 residual=(float(r[0]), float(r[1])))


def _scan(model: Planar, base: Transfer, *, span: float = 2.0, n: int = 17,
          keep: int = 6) -> list[np.ndarray]:
    """Starting points for the shooting: the end errors of an n x n grid of
    alphas in [-span, span]^2, integrated together with a coarse fixed-step
    RK4; returns the ``keep`` grid points with the smallest end error."""
    a = np.linspace(-span, span, n)
    A1, A2 = (x.ravel() for x in np.meshgrid(a, a))
    k, w, c1, c2 = base.constants()
    steps = 1000
    h = (base.tf - base.t0) / steps
    a2, a3 = model.a2, model.a3

    def f(t, qu, dqu):
        _, dqa0, ddqa0 = base.actuated(t)  # base has alpha = 0: the step alone
        x1, x2 = w * (t - c1), w * (t - c2)
        s1, s2 = 1.0 / math.cosh(x1), 1.0 / math.cosh(x2)
        dqa = dqa0 - A1 * w * s1 * math.tanh(x1) - A2 * w * s2 * math.tanh(x2)
        ddqa = ddqa0 + A1 * w * w * s1 * (1 - 2 * s1 * s1) + A2 * w * w * s2 * (1 - 2 * s2 * s2)
        return dqu, -((a3 + a2 * np.cos(qu)) * ddqa + a2 * dqa * dqa * np.sin(qu)) / a3

    qu = np.full(A1.shape, float(base.start[1]))
    dqu = np.zeros(A1.shape)
    t = base.t0
    with np.errstate(all='ignore'):
        for _ in range(steps):
            k1 = f(t, qu, dqu)
            k2 = f(t + h / 2, qu + h / 2 * k1[0], dqu + h / 2 * k1[1])
            k3 = f(t + h / 2, qu + h / 2 * k2[0], dqu + h / 2 * k2[1])
            k4 = f(t + h, qu + h * k3[0], dqu + h * k3[1])
            qu = qu + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            dqu = dqu + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            t += h
        cost = np.hypot(qu - base.goal[1], dqu)
    cost[~np.isfinite(cost)] = np.inf
    order = np.argsort(cost)[:keep]
    return [np.array([A1[i], A2[i]]) for i in order]


def transfer_sequence(model: Planar, *, waypoints: list[tuple[float, float]],
                      times: list[float], dt: float = 1e-3,
                      duration: float | None = None, cache_dir: str | Path | None = None) -> Reference:
    """Chain solved transfers through waypoints at the given times.

    waypoints[i] -> waypoints[i + 1] on [times[i], times[i + 1]]; after the
    last time the reference holds the goal at rest. By default T1 then T2.
    cache_dir: kept plans (plan_transfer).
    """
    if len(waypoints) < 2 or len(times) != len(waypoints):
        raise ValueError('a sequence needs at least two waypoints and one time per waypoint')
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f'times must increase, got {times}')
    end = times[-1] if duration is None else duration
    n = int(round(end / dt)) + 1
    t = np.arange(n) * dt
    q = np.empty((n, 2))
    dq = np.empty((n, 2))
    ddq = np.empty((n, 2))
    # before the first transfer and after the last: at rest
    q[:] = waypoints[0]
    dq[:] = 0.0
    ddq[:] = 0.0
    plans = []
    for i in range(len(waypoints) - 1):
        plan = plan_transfer(model, start=tuple(waypoints[i]), goal=tuple(waypoints[i + 1]),
                             t0=times[i], tf=times[i + 1], cache_dir=cache_dir)
        plans.append(plan)
        tr = plan.transfer
        last = i == len(waypoints) - 2
        sel = (t >= times[i] - 1e-12) & ((t < times[i + 1] - 1e-12) | (last & (t <= times[i + 1] + 1e-12)))
        ts = t[sel]
        qa, dqa, ddqa = tr.actuated(ts)
        sol = tr.integrate(model, t_eval=ts)
        qu, dqu = sol.y
        a2, a3 = model.a2, model.a3
        ddqu = -((a3 + a2 * np.cos(qu)) * ddqa + a2 * dqa ** 2 * np.sin(qu)) / a3
        q[sel] = np.column_stack([qa, qu])
        dq[sel] = np.column_stack([dqa, dqu])
        ddq[sel] = np.column_stack([ddqa, ddqu])
    after = t > times[-1] + 1e-12
    q[after] = waypoints[-1]
    dq[after] = 0.0
    ddq[after] = 0.0
    info = {'kind': 'transfers', 'waypoints': [list(w) for w in waypoints], 'times': list(times),
            'alphas': [list(p.transfer.alpha) for p in plans],
            'shooting_residuals': [list(p.residual) for p in plans]}
    return Reference(model=model, dt=dt, q=q, dq=dq, ddq=ddq, info=info,
                     description=f'class-II transfers through {len(waypoints)} waypoints')

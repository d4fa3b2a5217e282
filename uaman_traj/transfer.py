"""Class-II transfers between static configurations (spec section 2, eqs. 38-41).

The actuated joint follows the paper's profile exactly as printed (eq. 38),
with t the absolute time:

    q_a(t) = q_a0 + (q_af - q_a0) (1 + tanh(a4 t - a4 a5)) / 2
             + alpha1 / cosh(a6 t - a7) - alpha2 / cosh(a8 t - a9),

    a4 = 8 / (tf - t0),      a5 = (t0 + tf) / 2,
    a6 = 18 / (t_m - t0),    a7 = 9 (t0 + t_m) / (t_m - t0),
    a8 = 18 / (tf - t_m),    a9 = 9 (t_m + tf) / (tf - t_m),

t_m the midpoint (t0 + tf) / 2 unless given (the paper does not give it).
So the step is centred at a5 with slope a4, the first bump (+alpha1) at
(t0 + t_m) / 2 and the second (-alpha2, the printed minus sign) at
(t_m + tf) / 2, each 9 of its widths from t0, t_m and tf. q_a' and q_a''
(eqs. 39-40) are the exact derivatives of eq. 38.

The tails are not zero at t0 and tf: tanh(-4) = -0.999329, so q_a(t0) misses
q_a0 (and q_a(tf) misses q_af) by 3.35e-4 of the step q_af - q_a0, and
q_a'(t0) = q_a'(tf) = 2 a4 (q_af - q_a0) e^-8 (1 + O(e^-8)) is not exactly 0;
the bumps leave 2 e^-9 = 2.5e-4 of alpha there. TransferPlan.actuated_end_error
reports the position misses. The unactuated joint follows from the unactuated
row (eq. 41),

    q_u'' = -((a3 + a2 cos q_u) q_a'' + a2 q_a'^2 sin q_u) / a3,

integrated from q_u(t0) = q_u0 at rest (DOP853, rtol 1e-12), and alpha1,
alpha2 are solved by shooting on q_u(tf) = q_uf, q_u'(tf) = 0 (plan_transfer
says which root it takes), or given (``alpha``: the end residual they leave is
reported). Solved plans can be kept in a directory (``cache_dir``; the nodes
use ``uaman_traj.cache.reference_cache_dir()``): a kept plan is used only after
one integration shows that it still solves its transfer.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypedDict, cast

import numpy as np
import scipy
from scipy.integrate import solve_ivp
from scipy.optimize import OptimizeResult, root

from uaman_sim.model import Planar
from uaman_traj import cache
from uaman_traj.reference import Reference

__all__ = ['TABLE1', 'Transfer', 'TransferPlan', 'given_plan', 'plan_transfer', 'table1_case',
           'transfer_report', 'transfer_sequence']


class _Table1Case(TypedDict):
    """One case of Table 1 (rad, s)."""

    start: tuple[float, float]
    goal: tuple[float, float]
    t0: float
    tf: float
    alpha: tuple[float, float]


TABLE1: dict[str, _Table1Case] = {
    'T1': {'start': (-math.pi / 6, math.pi / 6), 'goal': (0.0, 0.0), 't0': 0.0, 'tf': 5.0,
           'alpha': (-0.3189, -0.3775)},
    'T2': {'start': (0.0, 0.0), 'goal': (0.0, math.pi / 2), 't0': 5.0, 'tf': 10.0,
           'alpha': (-0.6204, 0.9552)},
}
"""The paper's Table 1. Its alphas are the shooting's start for T1 and T2
(plan_transfer) and, as printed, the ``alphas`` option of a sequence."""

_RTOL = 1e-12
_ATOL = 1e-13

_METHOD = 'transfer-v2-eq38-printed'  # in every cache key: change it with the profile or the solver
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
        """Switching time (s): the given one, else the middle of [t0, tf]."""
        return 0.5 * (self.t0 + self.tf) if self.tm is None else float(self.tm)

    def constants(self) -> tuple[float, float, float, float, float, float]:
        """Return the profile's a4..a9 of eq. 38 (1/s, s, 1/s, -, 1/s, -)."""
        t0, tf, tm = self.t0, self.tf, self.t_m
        return (8.0 / (tf - t0), 0.5 * (t0 + tf), 18.0 / (tm - t0), 9.0 * (t0 + tm) / (tm - t0),
                18.0 / (tf - tm), 9.0 * (tm + tf) / (tf - tm))

    def actuated(self, t: float | np.ndarray) -> tuple[Any, Any, Any]:
        """q_a, q_a', q_a'' (rad, rad/s, rad/s^2) at t (s; scalar or array): eqs. 38-40."""
        a4, a5, a6, a7, a8, a9 = self.constants()
        d = self.goal[0] - self.start[0]
        th = np.tanh(a4 * t - a4 * a5)
        sh2 = 1.0 - th * th  # sech^2
        q = self.start[0] + 0.5 * d * (1.0 + th)
        dq = 0.5 * d * a4 * sh2
        ddq = -d * a4 * a4 * sh2 * th
        # alpha1 sech(a6 t - a7) - alpha2 sech(a8 t - a9)
        for amp, w, c in ((self.alpha[0], a6, a7), (-self.alpha[1], a8, a9)):
            x = w * t - c
            s = 1.0 / np.cosh(x)
            tt = np.tanh(x)
            q = q + amp * s
            dq = dq - amp * w * s * tt
            ddq = ddq + amp * w * w * s * (tt * tt - s * s)
        return q, dq, ddq

    def integrate(self, model: Planar, t_eval: np.ndarray | None = None) -> OptimizeResult:
        """Integrate eq. 41 from (q_u0, 0); returns the solve_ivp solution."""
        a2, a3 = model.a2, model.a3
        a4, a5, a6, a7, a8, a9 = self.constants()
        d = self.goal[0] - self.start[0]
        b1, b2 = self.alpha[0], -self.alpha[1]
        tanh, cosh, cos, sin = math.tanh, math.cosh, math.cos, math.sin

        def f(t: float, y: np.ndarray) -> list[float]:
            # eqs. 39-40 in scalar form (actuated() is the array form; tested equal)
            th = tanh(a4 * t - a4 * a5)
            x1, x2 = a6 * t - a7, a8 * t - a9
            s1, s2 = 1.0 / cosh(x1), 1.0 / cosh(x2)
            t1, t2 = tanh(x1), tanh(x2)
            sh2 = 1.0 - th * th
            dqa = 0.5 * d * a4 * sh2 - b1 * a6 * s1 * t1 - b2 * a8 * s2 * t2
            ddqa = (-d * a4 * a4 * sh2 * th + b1 * a6 * a6 * s1 * (t1 * t1 - s1 * s1)
                    + b2 * a8 * a8 * s2 * (t2 * t2 - s2 * s2))
            return [y[1], -((a3 + a2 * cos(y[0])) * ddqa + a2 * dqa * dqa * sin(y[0])) / a3]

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
    """A transfer with its alphas, the end residual they leave and where they came from.

    residual: (q_u(tf) - q_uf, q_u'(tf)) (rad, rad/s); actuated_end_error:
    (q_a(t0) - q_a0, q_a(tf) - q_af) (rad), the tails of eq. 38; root: how
    the alphas were chosen ('given', or the shooting's rule); table1: the
    Table 1 case this transfer is ('T1', 'T2') or ''.
    """

    transfer: Transfer
    residual: tuple[float, float]
    actuated_end_error: tuple[float, float]
    iterations: int
    root: str = ''
    table1: str = ''


def _pair(p: Sequence[float]) -> tuple[float, float]:
    """tuple(p), typed as the pair it is (its items kept as they are)."""
    return cast('tuple[float, float]', tuple(p))


_STARTS = ((0.0, 0.0),)
"""Fixed shooting starts of a transfer outside Table 1, besides the best points of _scan."""


def table1_case(*, start: tuple[float, float], goal: tuple[float, float], t0: float, tf: float,
                tm: float | None = None, tol: float = 1e-7) -> str:
    """'T1' or 'T2' when the transfer is that Table 1 case (t_m the midpoint), else ''."""
    if tm is not None and abs(tm - 0.5 * (t0 + tf)) > tol:
        return ''
    for name, c in TABLE1.items():
        given = (*start, *goal, t0, tf)
        printed = (*c['start'], *c['goal'], c['t0'], c['tf'])
        if all(abs(float(a) - b) <= tol for a, b in zip(given, printed)):
            return name
    return ''


def given_plan(model: Planar, *, start: tuple[float, float], goal: tuple[float, float],
               t0: float, tf: float, alpha: tuple[float, float],
               tm: float | None = None) -> TransferPlan:
    """Return the transfer with these alphas as they are (no shooting) and the end residual they leave."""
    if not isinstance(model, Planar):
        raise ValueError('class-II transfers are defined for the planar model')
    base = Transfer(start=_pair(start), goal=_pair(goal), t0=t0, tf=tf, tm=tm)
    return _plan(model, base, alpha=alpha, iterations=0, root='given',
                 table1=table1_case(start=start, goal=goal, t0=t0, tf=tf, tm=tm))


def plan_transfer(model: Planar, *, start: tuple[float, float], goal: tuple[float, float],
                  t0: float, tf: float, tm: float | None = None,
                  guess: tuple[float, float] | None = None, tol: float = 1e-10,
                  cache_dir: str | Path | None = None) -> TransferPlan:
    """Solve alpha1, alpha2 by shooting so that q_u ends at q_uf at rest (residual < tol).

    Which root (several alphas solve a transfer): for T1 and T2 of Table 1
    the one the shooting (scipy's hybr) reaches from Table 1's alphas; from
    ``guess`` when given; otherwise the smallest |alpha| (Euclidean norm)
    among the roots reached from a fixed set of starts: (0, 0) and the 3
    points of a 17 x 17 grid over [-2, 2]^2 with the smallest end error
    (_scan). TransferPlan.root says which rule applied.

    With ``cache_dir``, a plan solved before for the same inputs (kept in
    this process and in cache_dir) is taken instead, once its residual is
    below ``tol`` again; a new plan is written there.

    Raises RuntimeError when the shooting does not converge to ``tol``.
    """
    if not isinstance(model, Planar):
        raise ValueError('class-II transfers are defined for the planar model')
    base = Transfer(start=_pair(start), goal=_pair(goal), t0=t0, tf=tf, tm=tm)
    case = table1_case(start=base.start, goal=base.goal, t0=t0, tf=tf, tm=tm)
    if cache_dir is None:
        return _solve(model, base, guess=guess, case=case, tol=tol)
    # the library versions too: where several alphas solve a transfer, another scipy may pick another
    key = cache.key(_METHOD, scipy.__version__, np.__version__, model.a2, model.a3, *base.start,
                    *base.goal, base.t0, base.tf, base.t_m, *(guess or ('none', 'none')), case, tol)
    path = Path(cache_dir) / f'transfer-{key}.json'
    plan, solved = _MEMORY.get(key), False
    if plan is None:
        plan = _kept(model, base, cache.read_json(path), tol=tol)
    if plan is None:
        plan, solved = _solve(model, base, guess=guess, case=case, tol=tol), True
    _MEMORY[key] = plan
    if solved or not path.exists():  # a damaged file is replaced
        tr = plan.transfer
        doc = {'alpha': list(tr.alpha), 'iterations': plan.iterations, 'residual': list(plan.residual),
               'root': plan.root, 'table1': plan.table1,
               'start': list(tr.start), 'goal': list(tr.goal), 't0': tr.t0, 'tf': tr.tf, 'tm': tr.t_m,
               'method': _METHOD}
        try:
            cache.write_atomically(path, lambda tmp: tmp.write_text(json.dumps(doc, indent=1) + '\n'))
        except OSError:
            pass  # a cache that cannot be written only costs the next start-up its shooting
    return plan


def _kept(model: Planar, base: Transfer, doc: Any, *, tol: float) -> TransferPlan | None:
    """Return the plan of a cache file, if it still solves the transfer to tol (one integration)."""
    try:
        a1, a2 = (float(a) for a in doc['alpha'])
        plan = _plan(model, base, alpha=(a1, a2), iterations=int(doc['iterations']), root=str(doc['root']),
                     table1=str(doc['table1']))
    except (TypeError, KeyError, ValueError, RuntimeError, OverflowError):  # missing or damaged
        return None
    return plan if max(abs(r) for r in plan.residual) < tol else None


def _plan(model: Planar, base: Transfer, *, alpha: tuple[float, float], iterations: int, root: str,
          table1: str, residual: tuple[float, float] | None = None) -> TransferPlan:
    """Return the plan of base with these alphas; ``residual`` integrated unless given."""
    tr = replace(base, alpha=(float(alpha[0]), float(alpha[1])))
    r = tr.end_error(model) if residual is None else residual
    qa_t0 = float(tr.actuated(tr.t0)[0]) - tr.start[0]
    qa_tf = float(tr.actuated(tr.tf)[0]) - tr.goal[0]
    return TransferPlan(transfer=tr, residual=(float(r[0]), float(r[1])),
                        actuated_end_error=(qa_t0, qa_tf), iterations=iterations, root=root, table1=table1)


def _solve(model: Planar, base: Transfer, *, guess: tuple[float, float] | None, case: str,
           tol: float) -> TransferPlan:
    """Run the shooting itself (the root rule of plan_transfer)."""

    def err(alpha: np.ndarray) -> np.ndarray:
        return np.array(replace(base, alpha=(float(alpha[0]), float(alpha[1]))).end_error(model))

    def shoot(g: Sequence[float] | np.ndarray) -> tuple[OptimizeResult, np.ndarray] | None:
        sol = root(err, np.asarray(g, dtype=float), method='hybr', tol=1e-13, options={'factor': 0.1})
        r = err(sol.x)
        return (sol, r) if np.all(np.isfinite(r)) and np.abs(r).max() < tol else None

    first = guess if guess is not None else (TABLE1[case]['alpha'] if case else None)
    if first is not None:
        got = shoot(first)
        if got is not None:
            how = f'from guess {tuple(first)}' if guess is not None else f'from Table 1 {case}'
            return _found(model, base, got, root_rule=how, case=case)
    starts = [np.asarray(g, dtype=float) for g in _STARTS] + _scan(model, base)
    found = [got for got in map(shoot, starts) if got is not None]
    if not found:
        raise RuntimeError(f'shooting did not converge for start {base.start} -> goal {base.goal} '
                           f'on [{base.t0}, {base.tf}] s')
    got = min(found, key=lambda f: float(np.hypot(*f[0].x)))
    return _found(model, base, got, case=case,
                  root_rule=f'smallest |alpha| of {len(found)} roots from {len(starts)} fixed starts')


def _found(model: Planar, base: Transfer, got: tuple[OptimizeResult, np.ndarray], *, root_rule: str,
           case: str) -> TransferPlan:
    sol, r = got
    return _plan(model, base, alpha=(float(sol.x[0]), float(sol.x[1])), iterations=int(sol.nfev),
                 root=root_rule, table1=case, residual=(float(r[0]), float(r[1])))


def _scan(model: Planar, base: Transfer, *, span: float = 2.0, n: int = 17,
          keep: int = 3) -> list[np.ndarray]:
    """Find starting points for the shooting on an n x n grid of alphas in [-span, span]^2.

    The end errors of the grid are integrated together with a coarse fixed-step RK4; returns
    the ``keep`` grid points with the smallest end error.
    """
    a = np.linspace(-span, span, n)
    A1, A2 = (x.ravel() for x in np.meshgrid(a, a))
    _, _, w1, c1, w2, c2 = base.constants()
    steps = 1000
    h = (base.tf - base.t0) / steps
    a2, a3 = model.a2, model.a3

    def f(t: float, qu: np.ndarray, dqu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, dqa0, ddqa0 = base.actuated(t)  # base has alpha = 0: the step alone
        x1, x2 = w1 * t - c1, w2 * t - c2
        s1, s2 = 1.0 / math.cosh(x1), 1.0 / math.cosh(x2)
        # eqs. 39-40 of the bumps, +alpha1 and -alpha2
        dqa = dqa0 - A1 * w1 * s1 * math.tanh(x1) + A2 * w2 * s2 * math.tanh(x2)
        ddqa = ddqa0 + A1 * w1 * w1 * s1 * (1 - 2 * s1 * s1) - A2 * w2 * w2 * s2 * (1 - 2 * s2 * s2)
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
                      duration: float | None = None, cache_dir: str | Path | None = None,
                      alphas: list[tuple[float, float]] | None = None) -> Reference:
    """Chain transfers through waypoints at the given times, sampled every dt on [0, duration].

    waypoints[i] -> waypoints[i + 1] on [times[i], times[i + 1]], each
    segment integrated from its own start (waypoints[i], at rest); after the
    last time the reference holds the goal at rest. alphas: one (alpha1,
    alpha2) per transfer, run as they are (given_plan; q_u then need not end
    on its goal, and the next segment still starts from its waypoint); None:
    solved (plan_transfer, cache_dir keeps the plans). info holds the alphas,
    their source and the end residuals (q_u(tf) - q_uf, q_u'(tf)) per transfer.
    """
    if len(waypoints) < 2 or len(times) != len(waypoints):
        raise ValueError('a sequence needs at least two waypoints and one time per waypoint')
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f'times must increase, got {times}')
    if alphas is not None and len(alphas) != len(waypoints) - 1:
        raise ValueError(f'alphas must hold one (alpha1, alpha2) pair per transfer ({len(waypoints) - 1}), '
                         f'got {len(alphas)}')
    end = times[-1] if duration is None else duration
    n = int(round(end / dt)) + 1
    t = np.arange(n) * dt
    # before the first transfer and after the last: at rest
    q = np.full((n, 2), waypoints[0], dtype=float)
    dq = np.zeros((n, 2))
    ddq = np.zeros((n, 2))
    plans = []
    for i in range(len(waypoints) - 1):
        if alphas is None:
            plan = plan_transfer(model, start=_pair(waypoints[i]), goal=_pair(waypoints[i + 1]),
                                 t0=times[i], tf=times[i + 1], cache_dir=cache_dir)
        else:
            plan = given_plan(model, start=_pair(waypoints[i]), goal=_pair(waypoints[i + 1]),
                              t0=times[i], tf=times[i + 1], alpha=_pair(alphas[i]))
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
    q[t > times[-1] + 1e-12] = waypoints[-1]  # no segment wrote there: q' and q'' are still 0
    info = {'kind': 'transfers', 'waypoints': [list(w) for w in waypoints], 'times': list(times),
            'alphas': [list(p.transfer.alpha) for p in plans],
            'alphas_source': 'solved' if alphas is None else 'given',
            'roots': [p.root for p in plans],
            'end_residuals': [list(p.residual) for p in plans]}
    return Reference(model=model, dt=dt, q=q, dq=dq, ddq=ddq, info=info,
                     description=f'class-II transfers through {len(waypoints)} waypoints'
                     + ('' if alphas is None else ' (alphas given)'))


def transfer_report(info: dict) -> list[str]:
    """One line per transfer of a sequence's info: its alphas, their source and the end residual."""
    if info.get('kind') != 'transfers':
        return []
    w, times = info['waypoints'], info['times']
    return [f"transfer {i + 1} {tuple(w[i])} -> {tuple(w[i + 1])} on [{times[i]}, {times[i + 1]}] s: "
            f"alpha = ({a[0]:.6f}, {a[1]:.6f}) ({root}); end residual "
            f"q_u(tf) - q_uf = {r[0]:.3e} rad, q_u'(tf) = {r[1]:.3e} rad/s"
            for i, (a, root, r) in enumerate(zip(info['alphas'], info['roots'], info['end_residuals']))]

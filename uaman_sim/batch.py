"""Vectorised plant parts: N runs of one arm stepped together as numpy arrays (beyond the paper).

Each function repeats the floating-point operations of its per-step
counterpart (``uaman_sim.model``, ``integrators``, ``imperfections``) in the
same order, so that each run of a batch equals the single run: numpy's
float64 +, -, *, /, sqrt, sin and cos round as Python's do (the batch tests
check the whole loop to 1e-12); a negation moved onto a product or a sum,
or the operands of a + or * swapped, are the only rearrangements (both
exact). The states of N runs are one array of shape (4, N), rows
(q1, q2, q1', q2') (rad, rad/s); a parameter is a float (shared by every
run) or an array of shape (N,) (one value per run). The functions write
into workspaces allocated once per batch (``out=``), each numpy call on a
whole row or a stack of rows: a step of the plant, the sensor and the laws
allocates no array of N values but the actuator's delay-line gather, the
gather of per-run TVLQR gain sets and the masks of per-run limits.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np

from uaman_sim.model import Model, UnphysicalModelError

__all__ = ['BatchActuator', 'BatchModel', 'BatchPlant', 'BatchSensor', 'Terms', 'Trig',
           'check_property1']

Param = float | np.ndarray


def _rows(a: Param, b: Param) -> np.ndarray:
    """Two coefficients as rows: shape (2, 1) for floats, (2, N) if either is per run."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.ascontiguousarray(np.stack(np.broadcast_arrays(a, b)), dtype=float)
    return np.array([[a], [b]], dtype=float)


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
        self._t2 = np.empty((2, n))   # scratch
        self._a = np.empty((2, n))
        self._t1 = np.empty(n)
        self._g = np.empty(n)


class BatchModel:
    """M(q) and h(q, q') of a two-link model for N states at once (eqs. 31, 37).

    The state of N runs is an array of shape (4, N): rows q1, q2, q1', q2'
    (rad, rad/s). ``trig`` and ``terms`` write into preallocated workspaces
    (``Trig``, ``Terms``), each numpy call on whole rows.

    Args:
        name: 'acrobot' or 'planar'.
        params: the lumped parameters a1..an, each a float or shape (N,).
    """

    def __init__(self, name: str, params: Sequence[Param]) -> None:
        if name not in ('acrobot', 'planar'):
            raise ValueError(f'unknown model {name!r}; choose acrobot or planar')
        n = 5 if name == 'acrobot' else 3
        if len(params) != n:
            raise ValueError(f'{name} takes {n} parameters, got {len(params)}')
        self.name = name
        self.actuated = 1 if name == 'acrobot' else 0
        self.params = tuple(p if isinstance(p, np.ndarray) else float(p) for p in params)
        if name == 'acrobot':
            a1, a2, a3, a4, a5 = self.params
            # (M11, M12) = (a1 + a2, a2) - (2 a3, a3) cos q2, as Acrobot.inertia_terms
            self._ca = _rows(a1 + a2, a2)
            self._cb = _rows(2.0 * a3, a3)
            self._a43 = _rows(a4, a3)   # (a4, a3) * (sin q1, sin q2)
            self._a5 = a5
            self.m22: Param = a2
        else:
            a1, a2, a3 = self.params
            # (M11, M12) = (a1, a3) + (2 a2, a2) cos q2: 2 (a2 c) = (2 a2) c exactly
            self._ca = _rows(a1, a3)
            self._cb = _rows(2.0 * a2, a2)
            self._a2 = a2
            self.m22 = a3

    @classmethod
    def of(cls, model: Model) -> 'BatchModel':
        """Return the batch form of a per-step model (shared parameters)."""
        return cls(model.name, model.params)

    def trig(self, x: np.ndarray, out: Trig) -> Trig:
        """Write the sines and cosines of the states x, shape (4, N), into ``out``."""
        if self.name == 'acrobot':
            np.sin(x[0:2], out=out.s)
            np.add(x[0], x[1], out=out.q12)
            np.sin(out.q12, out=out.s12)
        else:
            np.sin(x[1], out=out.s[1])
        np.cos(x[1], out=out.c2)
        return out

    def terms(self, x: np.ndarray, trig: Trig, out: Terms) -> Terms:
        """M, h and det M at the states x, shape (4, N), whose ``trig`` is given, into ``out``.

        The operations of ``inertia_terms``, ``bias_terms`` and ``accel``, in
        their order (a negation moved onto a product or a sum, which is exact).
        """
        m = out.mm[1:3]
        h, a, t = out.h, out._a, out._t1
        np.multiply(self._cb, trig.c2, out=m)
        dq1, dq2 = x[2], x[3]
        np.multiply(dq1, 2.0, out=t)
        np.add(t, dq2, out=t)                           # 2 q1' + q2'
        if self.name == 'acrobot':
            np.subtract(self._ca, m, out=m)              # (M11, M12)
            g12 = out._g
            np.multiply(trig.s12, self._a5, out=g12)     # a5 sin(q1 + q2)
            na = out._t2
            np.multiply(self._a43, trig.s, out=na)       # (a4 sin q1, a3 sin q2)
            np.multiply(x[2:4], na[1], out=a)            # a3 s2 (q1', q2')
            np.multiply(a[1], t, out=h[0])
            np.subtract(h[0], na[0], out=h[0])
            np.add(h[0], g12, out=h[0])                  # a3 s2 q2' (2 q1' + q2') - a4 s1 + g12
            np.multiply(a[0], dq1, out=h[1])
            np.subtract(g12, h[1], out=h[1])             # -a3 s2 q1' q1' + g12
        else:
            np.add(self._ca, m, out=m)                   # (M11, M12)
            a2s = out._g
            np.multiply(trig.s[1], self._a2, out=a2s)    # a2 sin q2
            np.multiply(x[2:4], a2s, out=a)              # a2 s2 (q1', q2')
            np.multiply(a[1], t, out=h[0])
            np.negative(h[0], out=h[0])                  # -a2 s2 q2' (2 q1' + q2')
            np.multiply(a[0], dq1, out=h[1])             # a2 s2 q1' q1'
        mm = out.mm
        np.multiply(mm[1], mm[0], out=out.det)
        np.multiply(mm[2], mm[2], out=t)
        np.subtract(out.det, t, out=out.det)             # M11 M22 - M12 M12
        return out

    def workspaces(self, n: int) -> tuple[Trig, Terms]:
        """Fresh workspaces for N states."""
        return Trig(n), Terms(self, n)


def check_property1(name: str, params: Sequence[np.ndarray], *, samples: int = 3601) -> None:
    """Refuse any run whose parameters give a non-positive-definite M (Model.check_property1).

    params: a1..an, each shape (N,). Raises UnphysicalModelError naming the first bad run.
    """
    c = np.cos(np.linspace(-math.pi, math.pi, samples))[:, None]
    p = [np.asarray(a, dtype=float)[None, :] for a in params]
    if name == 'acrobot':
        a1, a2, a3 = p[0], p[1], p[2]
        det = a1 * a2 - a3 ** 2 * c ** 2
        m11 = a1 + a2 - 2.0 * a3 * c
    else:
        a1, a2, a3 = p
        det = (a1 + 2 * a2 * c) * a3 - (a3 + a2 * c) ** 2
        m11 = a1 + 2.0 * a2 * c
    bad = ((det <= 0.0) | (m11 <= 0.0)).any(axis=0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UnphysicalModelError(
            f'{name} run {i} with parameters {[float(a[0, i]) for a in p]}: the inertia matrix is '
            f'not positive definite (Property 1 fails); {int(bad.sum())} of {bad.size} runs do so')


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
        """Write q'' = M^-1 (tau - h) (Plant.derivative, Model.accel) at x (4, N) into out (2, N)."""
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
            if terms is None:
                terms = self.model.terms(x, self.model.trig(x, self.trig), self.terms)
            np.multiply(x[2:4], dt, out=d[0:2])
            self.accel(x, u, terms, d[2:4])
            np.multiply(d[2:4], dt, out=d[2:4])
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


_TWOPI = 2.0 * math.pi  # random.TWOPI


class BatchSensor:
    """N sensors (``imperfections.Sensor``): seeded angle noise and filtered velocities.

    Each run's noise is the stream of random.Random(seed).gauss that the
    single-run Sensor draws (two Box-Muller values per step, q1 then q2): the
    Mersenne Twister state of random.Random(seed) is handed to numpy's
    RandomState, whose uniforms are Python's bit for bit; the logarithm is
    math.log's (numpy's may differ in the last bit).

    Args:
        dt: control period (s). n: number of runs.
        position_noise_std: sigma per run (rad), float or shape (N,).
        velocity_filter: cut-off f_c per run (Hz), float or shape (N,); 0: exact velocities.
        seeds: noise seed per run, shape (N,) of int.
    """

    def __init__(self, dt: float, *, n: int, position_noise_std: Param = 0.0,
                 velocity_filter: Param = 0.0, seeds: Sequence[int] | np.ndarray = ()) -> None:
        self.dt = float(dt)
        self.n = int(n)
        self.sd = np.broadcast_to(np.asarray(position_noise_std, dtype=float), (n,)).copy()
        self.fc = np.broadcast_to(np.asarray(velocity_filter, dtype=float), (n,)).copy()
        if (self.sd < 0).any() or (self.fc < 0).any() or not (
                np.isfinite(self.sd).all() and np.isfinite(self.fc).all()):
            raise ValueError('position_noise_std and velocity_filter must be finite and >= 0')
        seeds = np.broadcast_to(np.asarray(seeds if len(seeds) else 0, dtype=np.int64), (n,))
        self.seeds = [int(s) for s in seeds]
        w = 2.0 * math.pi * self.fc * self.dt
        self._a = w / (1.0 + w)
        self._filtered = self.fc > 0.0
        self._any_filter = bool(self._filtered.any())
        self._all_filtered = bool(self._filtered.all())
        self._noisy = np.flatnonzero(self.sd > 0.0)
        self.reset()

    @property
    def active(self) -> bool:
        """Whether any run has position noise or a velocity filter (else the exact state passes)."""
        return bool(len(self._noisy)) or self._any_filter

    def reset(self) -> None:
        """Restart every run's noise stream and velocity filter."""
        self._rngs = []
        for i in self._noisy:
            mt = random.Random(self.seeds[i]).getstate()[1]
            rs = np.random.RandomState()
            # the legacy 3-tuple form: no cached Gaussian (has_gauss 0, gauss 0.0)
            rs.set_state(('MT19937', np.array(mt[:624], dtype=np.uint32), int(mt[624]), 0, 0.0))
            self._rngs.append(rs)
        n = self.n
        self._started = False
        self._v = np.empty((2, n))      # filtered velocities
        self._prev = np.empty((2, n))   # the last measured angles
        self._t = np.empty((2, n))
        self._out = np.empty((4, n))
        self._noise: np.ndarray | None = None
        self._row = 0

    def draw(self, steps: int) -> None:
        """Draw the noise of the next ``steps`` calls of ``measure``, shape (steps, 2, N)."""
        noise = np.zeros((steps, 2, self.n))
        if len(self._noisy):
            uni = np.stack([rs.random_sample(2 * steps) for rs in self._rngs])  # (noisy, 2 steps)
            x2pi = uni[:, 0::2] * _TWOPI
            one_minus = (1.0 - uni[:, 1::2]).ravel()
            log = np.fromiter(map(math.log, one_minus.tolist()), float, len(one_minus))
            g2rad = np.sqrt(-2.0 * log.reshape(x2pi.shape))
            sd = self.sd[self._noisy][:, None]
            noise[:, 0, self._noisy] = (0.0 + np.cos(x2pi) * g2rad * sd).T  # mu + z sigma, mu = 0
            noise[:, 1, self._noisy] = (0.0 + np.sin(x2pi) * g2rad * sd).T
        self._noise = noise
        self._row = 0

    def measure(self, x: np.ndarray) -> np.ndarray:
        """Return the measured states, shape (4, N), of the exact states x, shape (4, N).

        Call once per step, after ``draw``; the result is a workspace that the
        next call overwrites.
        """
        x = np.asarray(x)
        out = self._out
        q = out[0:2]
        if len(self._noisy):
            noise = self._noise
            if noise is None:
                raise TypeError('measure needs draw first')
            np.add(x[0:2], noise[self._row], out=q)
            self._row += 1
        else:
            q[...] = x[0:2]
        if not self._any_filter:
            out[2:4] = x[2:4]
            return out
        v = self._v
        if not self._started:
            v[...] = x[2:4]
            self._started = True
        else:
            t = self._t
            np.subtract(q, self._prev, out=t)
            np.multiply(t, 1.0 / self.dt, out=t)
            np.subtract(t, v, out=t)
            np.multiply(t, self._a, out=t)
            np.add(v, t, out=v)      # v + a ((q - q_prev) / dt - v)
        self._prev[...] = q
        if self._all_filtered:
            out[2:4] = v
        else:
            out[2:4] = x[2:4]
            np.copyto(out[2:4], v, where=self._filtered)
        return out


class BatchActuator:
    """N actuators (``imperfections.Actuator``): a delay of d_i steps and a saturation per run.

    Args:
        n: number of runs. delay_steps: int or shape (N,) of int >= 0.
        torque_limit: +-limit per run (N m), float or shape (N,); 0: none.
    """

    def __init__(self, *, n: int, delay_steps: int | np.ndarray = 0,
                 torque_limit: Param = 0.0) -> None:
        d = np.broadcast_to(np.asarray(delay_steps), (n,))
        if d.dtype.kind not in 'iu' or (d < 0).any():
            raise ValueError('delay_steps must be integers >= 0')
        self.delay = d.astype(np.int64)
        self.limit = np.broadcast_to(np.asarray(torque_limit, dtype=float), (n,)).copy()
        if not np.isfinite(self.limit).all() or (self.limit < 0).any():
            raise ValueError('torque_limit must be finite and >= 0 N m')
        self._cols = np.arange(n)
        self._len = int(self.delay.max(initial=0)) + 1
        self._limited = self.limit > 0.0
        self._any_limit = bool(self._limited.any())
        self.reset()

    @property
    def active(self) -> bool:
        """Whether any run has a delay or a torque limit (else the torque passes through)."""
        return self._len > 1 or self._any_limit

    def reset(self) -> None:
        """Empty the delay lines (zero torques); zero the counts of saturated steps."""
        self._line = np.zeros((self._len, len(self.delay)))
        self.saturated_steps = np.zeros(len(self.delay), dtype=np.int64)

    def apply(self, k: int, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Push the torques commanded at step k, return those applied at step k (N m).

        out: where to write them, shape (N,) (default a new array); u is not changed.
        """
        if self._len > 1:
            n = self._len
            self._line[k % n] = u
            u = self._line[(k - self.delay) % n, self._cols]  # slots not yet written hold 0
        if out is None:
            out = np.array(u, dtype=float)
        elif out is not u:
            out[...] = u
        if self._any_limit:
            lim = self.limit
            hi = self._limited & (out > lim)
            lo = self._limited & (out < -lim)
            self.saturated_steps += hi | lo
            np.copyto(out, lim, where=hi)
            np.copyto(out, -lim, where=lo)
        return out

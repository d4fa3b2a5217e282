"""Vectorised plant parts: N runs of one arm stepped together as numpy arrays (beyond the paper).

Each function repeats the floating-point operations of its per-step
counterpart (``uaman_sim.model``, ``integrators``, ``imperfections``) in the
same order, so that each run of a batch equals the single run: numpy's
float64 +, -, *, /, sqrt, sin and cos round as Python's do (the batch tests
check the whole loop to 1e-12). A state is a tuple of four arrays
(q1, q2, q1', q2'), each shape (N,) (rad, rad/s); a parameter is a float
(shared by every run) or an array of shape (N,) (one value per run).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np

from uaman_sim.model import Model, UnphysicalModelError

__all__ = ['BatchActuator', 'BatchModel', 'BatchPlant', 'BatchSensor', 'Terms', 'check_property1']

Arrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
Terms = tuple
"""(m11, m12, m22, h1, h2, det M) of a state, each float or shape (N,)."""

Param = float | np.ndarray


class BatchModel:
    """M(q) and h(q, q') of a two-link model for N states at once (eqs. 31, 37).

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
            a1, a2, a3, _, _ = self.params
            self._a12 = a1 + a2    # M11 = (a1 + a2) - (2 a3) cos q2, as Acrobot.inertia_terms
            self._2a3 = 2.0 * a3

    @classmethod
    def of(cls, model: Model) -> 'BatchModel':
        """The batch form of a per-step model (shared parameters)."""
        return cls(model.name, model.params)

    def terms(self, q1: np.ndarray, q2: np.ndarray, dq1: np.ndarray, dq2: np.ndarray) -> Terms:
        """(M11, M12, M22, h1, h2, det M) as ``inertia_terms``, ``bias_terms`` and ``accel``."""
        if self.name == 'acrobot':
            _, a2, a3, a4, a5 = self.params
            c2 = np.cos(q2)
            m12 = a2 - a3 * c2
            m11 = self._a12 - self._2a3 * c2
            m22 = a2
            s2 = np.sin(q2)
            g12 = a5 * np.sin(q1 + q2)
            a3s2 = a3 * s2
            h1 = a3s2 * dq2 * (2.0 * dq1 + dq2) - a4 * np.sin(q1) + g12
            h2 = -a3s2 * dq1 * dq1 + g12
        else:
            a1, a2, a3 = self.params
            a2c = a2 * np.cos(q2)
            m11 = a1 + 2.0 * a2c
            m12 = a3 + a2c
            m22 = a3
            a2s = a2 * np.sin(q2)
            h1 = -a2s * dq2 * (2.0 * dq1 + dq2)
            h2 = a2s * dq1 * dq1
        return m11, m12, m22, h1, h2, m11 * m22 - m12 * m12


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
    """

    def __init__(self, model: BatchModel, *, integrator: str, dt: float,
                 friction: Sequence[float] = (0.0, 0.0)) -> None:
        if integrator not in ('euler', 'rk4'):
            raise ValueError(f'unknown integrator {integrator!r}; choose euler or rk4')
        self.model = model
        self.integrator = integrator
        self.dt = float(dt)
        self.friction = (float(friction[0]), float(friction[1]))

    def derivative(self, x: Arrays, u: np.ndarray, terms: Terms | None = None) -> Arrays:
        """x' = (q', q'') as Plant.derivative; ``terms``: the model's terms at x, if known."""
        q1, q2, dq1, dq2 = x
        m11, m12, m22, h1, h2, det = terms if terms is not None else self.model.terms(q1, q2, dq1, dq2)
        f1, f2 = self.friction
        # tau_i = -f_i q'_i (+ u on the actuated joint); r = tau - h. With f_i = 0 the
        # friction term is a signed zero, which changes no sum.
        tau1 = -f1 * dq1 if f1 else None
        tau2 = -f2 * dq2 if f2 else None
        if self.model.actuated == 0:
            tau1 = u if tau1 is None else tau1 + u
        else:
            tau2 = u if tau2 is None else tau2 + u
        r1 = -h1 if tau1 is None else tau1 - h1
        r2 = -h2 if tau2 is None else tau2 - h2
        return dq1, dq2, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def step(self, x: Arrays, u: np.ndarray, terms: Terms | None = None) -> Arrays:
        """One step with u held (euler_step / rk4_step); returns new arrays."""
        dt = self.dt
        x0, x1, x2, x3 = x
        k1 = self.derivative(x, u, terms)
        if self.integrator == 'euler':
            return (x0 + dt * k1[0], x1 + dt * k1[1], x2 + dt * k1[2], x3 + dt * k1[3])
        h = 0.5 * dt
        k2 = self.derivative((x0 + h * k1[0], x1 + h * k1[1], x2 + h * k1[2], x3 + h * k1[3]), u)
        k3 = self.derivative((x0 + h * k2[0], x1 + h * k2[1], x2 + h * k2[2], x3 + h * k2[3]), u)
        k4 = self.derivative((x0 + dt * k3[0], x1 + dt * k3[1], x2 + dt * k3[2], x3 + dt * k3[3]), u)
        w = dt / 6.0
        return (x0 + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                x1 + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                x2 + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
                x3 + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]))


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
        self._noisy = np.flatnonzero(self.sd > 0.0)
        self.reset()

    @property
    def active(self) -> bool:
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
        self._prev: tuple[np.ndarray, np.ndarray] | None = None
        self._v: tuple[np.ndarray, np.ndarray] | None = None
        self._noise: tuple[np.ndarray, np.ndarray] | None = None
        self._row = 0

    def draw(self, steps: int) -> None:
        """Draw the noise of the next ``steps`` calls of ``measure`` (rows of shape (N,))."""
        z1 = np.zeros((steps, self.n))
        z2 = np.zeros((steps, self.n))
        if len(self._noisy):
            uni = np.stack([rs.random_sample(2 * steps) for rs in self._rngs])  # (noisy, 2 steps)
            x2pi = uni[:, 0::2] * _TWOPI
            one_minus = (1.0 - uni[:, 1::2]).ravel()
            log = np.fromiter(map(math.log, one_minus.tolist()), float, len(one_minus))
            g2rad = np.sqrt(-2.0 * log.reshape(x2pi.shape))
            sd = self.sd[self._noisy][:, None]
            z1[:, self._noisy] = (0.0 + np.cos(x2pi) * g2rad * sd).T  # mu + z sigma, mu = 0
            z2[:, self._noisy] = (0.0 + np.sin(x2pi) * g2rad * sd).T
        self._noise = (z1, z2)
        self._row = 0

    def measure(self, x: Arrays) -> Arrays:
        """The measured states of the exact states x (call once per step, after ``draw``)."""
        q1, q2 = x[0], x[1]
        if len(self._noisy):
            noise = self._noise
            if noise is None:
                raise TypeError('measure needs draw first')
            j = self._row
            q1 = q1 + noise[0][j]
            q2 = q2 + noise[1][j]
            self._row = j + 1
        if not self._any_filter:
            return (q1, q2, x[2], x[3])
        if self._prev is None or self._v is None:  # set together: both None or neither
            v1, v2 = x[2], x[3]
        else:
            a, inv = self._a, 1.0 / self.dt
            v1, v2 = self._v
            v1 = v1 + a * ((q1 - self._prev[0]) * inv - v1)
            v2 = v2 + a * ((q2 - self._prev[1]) * inv - v2)
        self._prev = (q1, q2)
        self._v = (v1, v2)
        f = self._filtered
        return (q1, q2, np.where(f, v1, x[2]), np.where(f, v2, x[3]))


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
        return self._len > 1 or self._any_limit

    def reset(self) -> None:
        """Empty the delay lines (zero torques); zero the counts of saturated steps."""
        self._line = np.zeros((self._len, len(self.delay)))
        self.saturated_steps = np.zeros(len(self.delay), dtype=np.int64)

    def apply(self, k: int, u: np.ndarray) -> np.ndarray:
        """Push the torques commanded at step k, return those applied at step k (N m)."""
        if self._len > 1:
            n = self._len
            self._line[k % n] = u
            u = self._line[(k - self.delay) % n, self._cols]  # slots not yet written hold 0
        if self._any_limit:
            lim = self.limit
            hi = self._limited & (u > lim)
            lo = self._limited & (u < -lim)
            self.saturated_steps += hi | lo
            u = np.where(hi, lim, np.where(lo, -lim, u))
        return u

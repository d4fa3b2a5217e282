"""Measurement and actuator imperfections of the simulated loop (beyond the paper).

All are off by default; the offline simulator (``uaman_studies.simulate``)
puts a ``Sensor`` between the plant's state and the law and an ``Actuator``
between the law's torque and the plant:

    x_k --Sensor.measure--> x_meas,k --law--> u_k --Actuator.apply--> u_applied,k --plant-->

- Sensor: white Gaussian noise on the measured angles (seeded), and
  velocities estimated by differences of the measured angles through a
  first-order low-pass instead of the exact velocities.
- Actuator: a delay of N control steps (zero torque until the first command
  arrives) and a saturation of the applied torque.

Per-step methods work on plain floats (no numpy), for the 1 kHz loop. Each
imperfection has its batch form next to it (N runs as arrays, each run equal
to the single form), and IMPERFECTIONS registers both with the plant's config
keys that build them (``imperfection_from``); a test walks it.
Angles in rad, velocities in rad/s, torques in N m, times in s.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uaman_sim.batch import Param

__all__ = ['Actuator', 'BatchActuator', 'BatchSensor', 'IMPERFECTIONS', 'Imperfection', 'Sensor',
           'imperfection_from']


class Sensor:
    """What the controller measures of the state x = (q1, q2, q1', q2').

    Args:
        dt: control period (s).
        position_noise_std: sigma of N(0, sigma^2) noise added to each angle (rad); 0: none.
        velocity_filter: cut-off f_c of the velocity estimate (Hz); 0: exact velocities.
            The estimate is v_k = v_k-1 + a (d_k - v_k-1) with the difference
            d_k = (q_meas,k - q_meas,k-1) / dt and a = w dt / (1 + w dt), w = 2 pi f_c;
            it starts from the exact initial velocity.
        seed: seed of the noise generator (the same seed gives the same noise).
    """

    def __init__(self, dt: float, *, position_noise_std: float = 0.0, velocity_filter: float = 0.0,
                 seed: int = 0) -> None:
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be a positive finite step in s, got {dt}')
        if not (math.isfinite(position_noise_std) and position_noise_std >= 0.0):
            raise ValueError(f'position_noise_std must be >= 0 rad, got {position_noise_std}')
        if not (math.isfinite(velocity_filter) and velocity_filter >= 0.0):
            raise ValueError(f'velocity_filter must be a cut-off >= 0 Hz, got {velocity_filter}')
        self.dt = float(dt)
        self.position_noise_std = float(position_noise_std)
        self.velocity_filter = float(velocity_filter)
        self.seed = int(seed)
        w = 2.0 * math.pi * self.velocity_filter * self.dt
        self._a = w / (1.0 + w)
        self.reset()

    @property
    def active(self) -> bool:
        """True when the measurement differs from the exact state."""
        return self.position_noise_std > 0.0 or self.velocity_filter > 0.0

    def reset(self) -> None:
        """Restart the noise sequence and the velocity filter."""
        self._rng = random.Random(self.seed)
        self._prev: tuple[float, float] | None = None
        self._v = (0.0, 0.0)

    def measure(self, x: Sequence[float]) -> tuple[float, float, float, float]:
        """Return the measured state (q1, q2, q1', q2') of the exact state x (call once per step)."""
        sd = self.position_noise_std
        if sd > 0.0:
            gauss = self._rng.gauss
            q1 = x[0] + gauss(0.0, sd)
            q2 = x[1] + gauss(0.0, sd)
        else:
            q1, q2 = x[0], x[1]
        if self.velocity_filter <= 0.0:
            return (q1, q2, x[2], x[3])
        if self._prev is None:
            v1, v2 = x[2], x[3]
        else:
            a, inv = self._a, 1.0 / self.dt
            v1, v2 = self._v
            v1 += a * ((q1 - self._prev[0]) * inv - v1)
            v2 += a * ((q2 - self._prev[1]) * inv - v2)
        self._prev = (q1, q2)
        self._v = (v1, v2)
        return (q1, q2, v1, v2)


class Actuator:
    """What the plant receives of the commanded torque.

    Args:
        delay_steps: the torque commanded at step k is applied at step k + N
            (0 N m for the first N steps); 0: none.
        torque_limit: saturation +-limit of the applied torque (N m); 0: none.
    """

    def __init__(self, *, delay_steps: int = 0, torque_limit: float = 0.0) -> None:
        if isinstance(delay_steps, bool) or not isinstance(delay_steps, int) or delay_steps < 0:
            raise ValueError(f'delay_steps must be an integer >= 0, got {delay_steps!r}')
        if not (math.isfinite(torque_limit) and torque_limit >= 0.0):
            raise ValueError(f'torque_limit must be >= 0 N m, got {torque_limit}')
        self.delay_steps = delay_steps
        self.torque_limit = float(torque_limit)
        self.reset()

    @property
    def active(self) -> bool:
        """Whether there is a delay or a torque limit (else the torque passes through)."""
        return self.delay_steps > 0 or self.torque_limit > 0.0

    def reset(self) -> None:
        """Empty the delay line (zero torques); zero the count of saturated steps."""
        self._line: deque[float] = deque([0.0] * self.delay_steps)
        self.saturated_steps = 0

    def apply(self, u: float) -> float:
        """Push the commanded torque u, return the torque applied this step (N m)."""
        if self.delay_steps:
            self._line.append(u)
            u = self._line.popleft()
        lim = self.torque_limit
        if lim > 0.0 and not -lim <= u <= lim:
            self.saturated_steps += 1
            return lim if u > lim else -lim
        return u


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
        seed: noise seed per run, int or shape (N,) of int.
    """

    def __init__(self, dt: float, *, n: int, position_noise_std: Param = 0.0,
                 velocity_filter: Param = 0.0, seed: int | Sequence[int] | np.ndarray = 0) -> None:
        self.dt = float(dt)
        self.n = int(n)
        self.sd = np.broadcast_to(np.asarray(position_noise_std, dtype=float), (n,)).copy()
        self.fc = np.broadcast_to(np.asarray(velocity_filter, dtype=float), (n,)).copy()
        if (self.sd < 0).any() or (self.fc < 0).any() or not (
                np.isfinite(self.sd).all() and np.isfinite(self.fc).all()):
            raise ValueError('position_noise_std and velocity_filter must be finite and >= 0')
        self.seeds = [int(s) for s in np.broadcast_to(np.asarray(seed, dtype=np.int64), (n,))]
        w = 2.0 * math.pi * self.fc * self.dt
        self._a = w / (1.0 + w)
        self._filtered = self.fc > 0.0
        self._any_filter = bool(self._filtered.any())
        self._all_filtered = bool(self._filtered.all())
        self._noisy = np.flatnonzero(self.sd > 0.0)
        self.reset()

    @property
    def active(self) -> bool:
        """Tell whether any run's sensor changes what it measures."""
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
        """Tell whether any run's actuator delays or saturates the torque."""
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


@dataclass(frozen=True)
class Imperfection:
    """One imperfection of the loop in both forms.

    Args:
        name: where it stands: 'sensor' (between the plant's state and the law: ``measure``)
            or 'actuator' (between the law's torque and the plant: ``apply``).
        single: the single-run form; batch: the form for N runs, which takes the same keyword
            arguments (each a float or shape (N,)) plus n.
        keys: argument -> the plant section's config key that gives it.
    """

    name: str
    single: type
    batch: type
    keys: dict[str, str]


IMPERFECTIONS: dict[str, Imperfection] = {s.name: s for s in (
    Imperfection('sensor', Sensor, BatchSensor, {'dt': 'dt', 'position_noise_std': 'position_noise_std',
                                                 'velocity_filter': 'velocity_filter', 'seed': 'noise_seed'}),
    Imperfection('actuator', Actuator, BatchActuator, {'delay_steps': 'delay_steps',
                                                       'torque_limit': 'actuator_torque_limit'}),
)}


def imperfection_from(name: str, p: Mapping[str, Any], *, n: int | None = None,
                      per_run: Mapping[str, Any] | None = None) -> Any:
    """Return the imperfection ``name`` of the plant section p, or None when it is off.

    n None: the single-run form; else the batch form for n runs, where ``per_run`` maps
    a config key to its values per run, shape (N,) (None: p's value for every run).
    """
    spec = IMPERFECTIONS[name]
    over = per_run or {}
    kw = {arg: p[key] if over.get(key) is None else over[key] for arg, key in spec.keys.items()}
    part = spec.single(**kw) if n is None else spec.batch(n=n, **kw)
    return part if part.active else None

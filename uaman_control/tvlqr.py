"""Time-varying LQR about the reference, and its sliding-mode redesign (spec section 4).

Beyond the paper. The full 4-state model x' = f(x, u) of eq. 1 (the
controller's model, without friction),

    f(x, u) = (q', M(q)^-1 (B u - h(q, q'))),     x = (q1, q2, q1', q2'),

is linearised along the reference (x_r,k, u_ref,k) with analytic Jacobians
(``linearise``), discretised for the plant's integrator (``discretise``:
explicit Euler A_d = I + dt A, B_d = dt B; or the exact zero-order hold
exp([[A, B], [0, 0]] dt) for an RK4 plant) and a backward Riccati recursion
on the control grid gives one gain row K_k per step (``riccati_gains``):

    S_k = R + B_k^T P_k+1 B_k,   K_k = S_k^-1 B_k^T P_k+1 A_k,
    P_k = Q + A_k^T P_k+1 A_k - K_k^T S_k K_k,     P_N = Q.

A prescribed decay rate beta scales the discretised model by exp(beta dt),
so that the closed loop decays at least like exp(-beta t). The horizon runs
``horizon_extension`` seconds past the end of the reference (its last sample
held), so that gains do not collapse at the end of a run. Optional integral
action augments the state with z = integral of the actuated joint's error.

The laws, on the error e = x - x_r (plain differences, angles included):

    tvlqr:      u = u_ff,k - K_k e                                    (LQR)
    tvlqr_smc:  s = K_k e,  u = u_ff,k - K_k e - eta sign(s)          (Lyapunov redesign)
                (eta sat(s / phi) with a boundary layer phi > 0)

where u_ff,k is the actuated row of eq. 1 evaluated with the controller's
own model along the reference (it equals the reference's u_ff when the
controller's model is the nominal one). Gains are computed once per
reference before the run (cached in memory, and on disk when a cache
directory is given); the per-step ``torque`` only reads plain-float lists.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import scipy.linalg

from uaman_control.law import clip, gain
from uaman_sim.model import Model
from uaman_traj.cache import write_atomically
from uaman_traj.reference import Reference, feedforward

__all__ = ['DISCRETISATIONS', 'GainCache', 'MEMORY', 'TVLQR', 'TVLQRSMC', 'discretise', 'linearise',
           'riccati_gains', 'state_weights', 'tracking_gains']

DISCRETISATIONS = ('euler', 'zoh')
"""'euler' matches an explicit-Euler plant, 'zoh' (exact zero-order hold) an RK4 plant."""

CACHE_ENV = 'UAMAN_GAIN_CACHE'
"""Environment variable naming a directory for the on-disk gain cache (read by uaman_config)."""


class GainCache:
    """Gains kept in memory and, with a ``directory``, on disk (one ``tvlqr-<key>.npz`` each).

    Keys hash the model, the reference arrays and the options (``_hash``), so a
    kept entry is only ever the gains of the same inputs.
    """

    def __init__(self, directory: str | Path | None = None) -> None:
        self.directory = Path(directory) if directory else None
        self._memory: dict[str, dict[str, np.ndarray]] = {}

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        """Return the gains kept under ``key`` ('u_ff' (N,), 'K' (N, 4|5)), or None."""
        if key in self._memory:
            return self._memory[key]
        path = self._path(key)
        if path is None or not path.exists():
            return None
        with np.load(path) as data:
            out = {'u_ff': data['u_ff'], 'K': data['K']}
        self._memory[key] = out
        return out

    def put(self, key: str, gains: dict[str, np.ndarray]) -> None:
        """Keep ``gains`` under ``key`` (written atomically where there is a directory)."""
        self._memory[key] = gains
        path = self._path(key)
        if path is not None:
            write_atomically(path, lambda tmp: np.savez(tmp, u_ff=gains['u_ff'], K=gains['K']))

    def keep_from(self, other: GainCache) -> None:
        """Keep in memory every gain set that ``other`` holds in memory (same keys, same gains)."""
        self._memory.update(other._memory)

    def _path(self, key: str) -> Path | None:
        return None if self.directory is None else self.directory / f'tvlqr-{key}.npz'


MEMORY = GainCache()
"""The process's gain cache in memory, used when no other is given."""


# -- linearisation -------------------------------------------------------------
def linearise(model: Model, x: Sequence[float] | np.ndarray, u: float, *,
              minv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians of f(x, u) = (q', M^-1 (B u - h)) at (x, u).

    With q'' = M^-1 (B u - h):
        d q'' / d q_j  = -M^-1 (dM/dq_j q'' + dh/dq_j),
        d q'' / d q'_j = -M^-1 dh/dq'_j,     d q'' / d u = M^-1 B.

    Args:
        model: the controller's model (no friction).
        x: state (q1, q2, q1', q2'), rad and rad/s.
        u: torque on the actuated joint (N m).
        minv: M(q)^-1, shape (2, 2), if known (``np.linalg.inv`` of ``model.inertia(q)``).

    Returns:
        A, shape (4, 4) (1/s, 1/s^2), and B, shape (4,) (1/(kg m^2)).
    """
    xa = np.asarray(x, dtype=float)
    q, dq = xa[:2], xa[2:4]
    if minv is None:
        minv = np.linalg.inv(model.inertia(q))
    ddq = minv @ (model.B * u - model.bias(q, dq))
    dh_dq, dh_ddq = model.bias_jacobians(q, dq)
    dm2 = model.inertia_derivative(q)  # M depends on q2 only
    rhs_q = dh_dq.copy()
    rhs_q[:, 1] += dm2 @ ddq
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2:, :2] = -minv @ rhs_q
    a[2:, 2:] = -minv @ dh_ddq
    b = np.zeros(4)
    b[2:] = minv @ model.B
    return a, b


def discretise(a: np.ndarray, b: np.ndarray, dt: float, method: str = 'euler',
               beta: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Discrete model of x' = A x + B u with u held over dt, scaled by exp(beta dt).

    Args:
        a: shape (N, n, n) or (n, n); b: shape (N, n) or (n,).
        dt: step (s). method: 'euler' (A_d = I + dt A, B_d = dt B) or 'zoh'
            (exp of the augmented matrix [[A, B], [0, 0]] dt).
        beta: prescribed decay rate (1/s); both A_d and B_d are multiplied by
            exp(beta dt).

    Returns:
        A_d and B_d with the shapes of a and b.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    single = a.ndim == 2
    if single:
        a, b = a[None], b[None]
    n = a.shape[-1]
    if method == 'euler':
        ad = np.eye(n) + dt * a
        bd = dt * b
    elif method == 'zoh':
        aug = np.zeros((len(a), n + 1, n + 1))
        aug[:, :n, :n] = a * dt
        aug[:, :n, n] = b * dt
        e = scipy.linalg.expm(aug)
        ad = e[:, :n, :n]
        bd = e[:, :n, n]
    else:
        raise ValueError(f'unknown discretisation {method!r}; choose one of {list(DISCRETISATIONS)}')
    if beta:
        g = math.exp(beta * dt)
        ad = ad * g
        bd = bd * g
    return (ad[0], bd[0]) if single else (ad, bd)


def riccati_gains(ad: np.ndarray, bd: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """Backward Riccati recursion of the discrete LQR, one gain row per step.

    Minimises sum_k x_k^T Q x_k + R u_k^2 for x_k+1 = A_k x_k + B_k u_k.

    Args:
        ad: shape (N, n, n); bd: shape (N, n); q: shape (n, n), also the terminal cost P_N; r > 0.

    Returns:
        K, shape (N, n): u_k = -K_k x_k.
    """
    n_steps, n = bd.shape
    p = np.array(q, dtype=float)
    gains = np.empty((n_steps, n))
    for k in range(n_steps - 1, -1, -1):
        a = ad[k]
        b = bd[k]
        pb = p @ b
        s = r + b @ pb
        kk = (pb @ a) / s
        p = q + a.T @ p @ a - s * np.outer(kk, kk)
        p = 0.5 * (p + p.T)
        gains[k] = kk
    return gains


def _hash(model: Model, reference: Reference, options: dict) -> str:
    h = hashlib.sha256()
    h.update(repr((type(model).__name__, model.params, float(reference.dt),
                   sorted(options.items()))).encode())
    for arr in (reference.q, reference.dq, reference.ddq):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    return h.hexdigest()[:32]


def tracking_gains(model: Model, reference: Reference, *, q_weights: Sequence[float],
                   r_weight: float, beta: float = 0.0, horizon_extension: float = 0.0,
                   discretisation: str = 'euler', integral_weight: float = 0.0,
                   cache: GainCache = MEMORY) -> dict[str, np.ndarray]:
    """Feedforward and TVLQR gains along a reference (computed once, kept in ``cache``).

    The cost is Q = diag(q_weights[, integral_weight]) dt, R = r_weight dt.
    The grid covers every sample of the reference plus round(horizon_extension
    / dt) held copies of its last sample.

    Returns a dict with 'u_ff' (shape (N,), N m, the actuated row of eq. 1 on
    ``model``) and 'K' (shape (N, 4) or (N, 5) with integral action).
    """
    dt = float(reference.dt)
    n_ext = int(round(horizon_extension / dt))
    options = {'q_weights': tuple(float(w) for w in q_weights), 'r_weight': float(r_weight),
               'beta': float(beta), 'n_ext': n_ext, 'discretisation': discretisation,
               'integral_weight': float(integral_weight)}
    key = _hash(model, reference, options)
    kept = cache.get(key)
    if kept is not None:
        return kept

    n_ref = len(reference)
    idx = np.minimum(np.arange(n_ref + n_ext), n_ref - 1)
    q_r, dq_r, ddq_r = reference.q[idx], reference.dq[idx], reference.ddq[idx]
    u_ff = feedforward(model, q_r[:n_ref], dq_r[:n_ref], ddq_r[:n_ref])[idx]
    n_grid = len(idx)
    a = np.empty((n_grid, 4, 4))
    b = np.empty((n_grid, 4))
    # linearise once per distinct reference sample (the held extension repeats the last);
    # M^-1 of every sample by one stacked inv (the same LAPACK solve per matrix as one by one)
    minv = np.linalg.inv(np.array([model.inertia(q_r[k]) for k in range(n_ref)]))
    for k in range(n_ref):
        a[k], b[k] = linearise(model, np.concatenate([q_r[k], dq_r[k]]), u_ff[k], minv=minv[k])
    a[n_ref:] = a[n_ref - 1]
    b[n_ref:] = b[n_ref - 1]
    ad, bd = discretise(a, b, dt, discretisation, beta)
    qw = [float(w) for w in q_weights]
    if integral_weight > 0.0:
        # z_k+1 = z_k + dt e_actuated,k, scaled by exp(beta dt) like the rest
        g = math.exp(beta * dt)
        ad5 = np.zeros((n_grid, 5, 5))
        ad5[:, :4, :4] = ad
        ad5[:, 4, model.actuated] = dt * g
        ad5[:, 4, 4] = g
        bd5 = np.zeros((n_grid, 5))
        bd5[:, :4] = bd
        ad, bd = ad5, bd5
        qw.append(float(integral_weight))
    gains = riccati_gains(ad, bd, np.diag(qw) * dt, float(r_weight) * dt)
    out = {'u_ff': u_ff, 'K': gains}
    cache.put(key, out)
    return out


# -- laws ----------------------------------------------------------------------
def state_weights(q_weights: Sequence[float]) -> list[float]:
    """Return the 4 state weights (q1, q2, dq1, dq2) as floats: all >= 0, one > 0 (else ValueError)."""
    if isinstance(q_weights, (str, bytes)) or len(q_weights) != 4:
        raise ValueError(f'q_weights must hold 4 weights (q1, q2, dq1, dq2), got {q_weights!r}')
    qw = [gain('q_weights entry', w) for w in q_weights]
    if not any(w > 0.0 for w in qw):
        raise ValueError(f'q_weights must have at least one positive entry, got {qw}')
    return qw


class TVLQR:
    """Time-varying LQR about the reference: u = u_ff,k - K_k (x - x_r,k).

    Args:
        model: the controller's model (it may differ from the plant's).
        reference: the reference to track (gains are computed along it).
        q_weights: 4 state weights (q1, q2, q1', q2'); Q = diag(q_weights) dt.
        r_weight: input weight; R = r_weight dt (> 0).
        beta: prescribed decay rate (1/s), >= 0.
        horizon_extension: horizon past the reference's end (s).
        discretisation: 'euler' or 'zoh' (see ``discretise``).
        integral_weight: weight of z = integral of the actuated joint's error
            (rad s); 0 turns integral action off.
        torque_limit: saturate u to +-limit (N m); 0: no limit.
        cache: where the gains are kept (default: the process's memory, MEMORY).

    The keys' defaults are the registry's (uaman_control.registry; ``make_law`` fills them).
    """

    name: str  # its registry name, set by make_law

    def __init__(self, model: Model, reference: Reference, *, q_weights: Sequence[float],
                 r_weight: float, beta: float, horizon_extension: float, discretisation: str,
                 integral_weight: float, torque_limit: float, cache: GainCache = MEMORY) -> None:
        self.q_weights = qw = state_weights(q_weights)
        self.r_weight = gain('r_weight', r_weight, positive=True)
        self.beta = gain('beta', beta)
        self.horizon_extension = gain('horizon_extension', horizon_extension)
        if discretisation not in DISCRETISATIONS:
            raise ValueError(f'discretisation must be one of {list(DISCRETISATIONS)}, '
                             f'got {discretisation!r}')
        self.discretisation = discretisation
        self.integral_weight = gain('integral_weight', integral_weight)
        self.torque_limit = gain('torque_limit', torque_limit)
        self.model = model
        self.reference = reference
        self.dt = float(reference.dt)
        g = tracking_gains(model, reference, q_weights=qw, r_weight=self.r_weight, beta=self.beta,
                           horizon_extension=self.horizon_extension,
                           discretisation=discretisation, integral_weight=self.integral_weight,
                           cache=cache)
        self.gains = g['K']
        self.u_ff = g['u_ff']
        # plain floats for the 1 kHz loop
        self._K: list[list[float]] = g['K'].tolist()
        self._uff: list[float] = g['u_ff'].tolist()
        self._last = len(self._K) - 1
        self._ia = model.actuated
        self._integral = self.integral_weight > 0.0
        self._z = 0.0
        self.switch_torque = 0.0

    def feedback(self, k: int, x: Sequence[float], r: Sequence[float]) -> tuple[float, float]:
        """(u_ff,k, K_k e) at step k (N m); updates the integral state."""
        i = k if k < self._last else self._last
        K = self._K[i]
        s = (K[0] * (x[0] - r[0]) + K[1] * (x[1] - r[1]) + K[2] * (x[2] - r[2])
             + K[3] * (x[3] - r[3]))
        if self._integral:
            if k == 0:
                self._z = 0.0
            s += K[4] * self._z
            ia = self._ia
            self._z += self.dt * (x[ia] - r[ia])
        return self._uff[i], s

    def torque(self, k: int, x: Sequence[float], r: Sequence[float]) -> float:
        """Return the torque u_k (N m) for step k, state x and reference sample r."""
        uff, s = self.feedback(k, x, r)
        return clip(uff - s, self.torque_limit)


class TVLQRSMC(TVLQR):
    """TVLQR with the paper's switching moved onto the LQR surface s = K_k e.

        u = u_ff,k - K_k e - eta sign(s)   (phi = 0)
        u = u_ff,k - K_k e - eta sat(s / phi)   (boundary layer phi > 0)

    ``switch_torque`` is the switching term. Args as ``TVLQR`` plus
    smc_eta (N m) and smc_boundary_layer phi (N m, the units of K e).
    """

    def __init__(self, model: Model, reference: Reference, *, smc_eta: float,
                 smc_boundary_layer: float, **kwargs: Any) -> None:
        self.smc_eta = gain('smc_eta', smc_eta)
        self.smc_boundary_layer = gain('smc_boundary_layer', smc_boundary_layer)
        super().__init__(model, reference, **kwargs)

    def torque(self, k: int, x: Sequence[float], r: Sequence[float]) -> float:
        """Return the torque u_k (N m) for step k, state x and reference sample r."""
        uff, s = self.feedback(k, x, r)
        phi = self.smc_boundary_layer
        if phi > 0.0:
            w = -self.smc_eta * clip(s / phi, 1.0)
        else:
            w = -self.smc_eta if s > 0.0 else (self.smc_eta if s < 0.0 else 0.0)
        self.switch_torque = w
        return clip(uff - s + w, self.torque_limit)

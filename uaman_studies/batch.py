"""The batch closed loop: N offline runs of one config stepped together as arrays (beyond the paper).

The runs share the plant's model, the reference and the law's gains; each
run has its own initial state, noise seed, controller model error, actuator
delay and actuator torque limit (``Runs``). Per control step k, for every run
at once, exactly as ``uaman_studies.simulate.closed_loop``:

    x_k --BatchSensor.measure--> law --u_k--> BatchActuator.apply --> BatchPlant.step

Each run of a batch equals the single-run simulator to the last bits (the
tests check 1e-12 on every sample). The divergence rule (uaman_sim.metrics.DivergenceRule: non-finite state,
|error| > bound rad, non-finite torque) and the metrics of
``uaman_sim.metrics.metrics`` are evaluated per run on chunks of steps; a
run that diverges stops counting at its divergence sample while the others
go on (its arrays keep stepping on a harmless state until the batch ends).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uaman_config.config import Config, law_from
from uaman_control.batch import BatchPaperLaw, BatchTVLQR
from uaman_control.registry import LAWS
from uaman_sim.batch import BatchModel, BatchPlant
from uaman_sim.imperfections import BatchActuator, BatchSensor, imperfection_from
from uaman_sim.metrics import DivergenceRule, RunningMetrics
from uaman_sim.model import UnphysicalModelError
from uaman_sim.trace import Trace
from uaman_studies.kernel import KERNELS, PaperChunk, usable
from uaman_traj.reference import Reference

__all__ = ['BatchResult', 'Runs', 'batch_loop', 'make_batch', 'simulate_batch']


@dataclass
class Runs:
    """Per-run settings of a batch; None: the config's value for every run.

    Attributes:
        initial_state: (q1, q2, q1', q2') of each run, shape (N, 4) (rad, rad/s).
        noise_seed: plant.noise_seed per run, shape (N,) of int.
        model_error: controller.model_error per run, shape (N, n_params) (relative).
        delay_steps: plant.delay_steps per run, shape (N,) of int.
        torque_limit: plant.actuator_torque_limit per run, shape (N,) (N m).
        labels: a label per run (default 'run i').
    """

    initial_state: np.ndarray
    noise_seed: np.ndarray | None = None
    model_error: np.ndarray | None = None
    delay_steps: np.ndarray | None = None
    torque_limit: np.ndarray | None = None
    labels: list[str] | None = None

    def __post_init__(self) -> None:
        self.initial_state = np.atleast_2d(np.asarray(self.initial_state, dtype=float))
        n = len(self.initial_state)
        if self.initial_state.shape != (n, 4) or not np.isfinite(self.initial_state).all():
            raise ValueError(f'initial_state must be finite, shape (N, 4), got {self.initial_state.shape}')
        for name in ('noise_seed', 'delay_steps', 'torque_limit'):
            v = getattr(self, name)
            if v is not None and np.shape(v) != (n,):
                raise ValueError(f'{name} must hold one value per run ({n}), got shape {np.shape(v)}')
        if self.model_error is not None:
            self.model_error = np.atleast_2d(np.asarray(self.model_error, dtype=float))
            if len(self.model_error) != n:
                raise ValueError(f'model_error must hold one row per run ({n}), '
                                 f'got {len(self.model_error)}')
        if self.labels is not None and len(self.labels) != n:
            raise ValueError(f'labels must hold one label per run ({n})')

    def __len__(self) -> int:
        return len(self.initial_state)


@dataclass
class BatchResult:
    """What a batch produced: per-run metrics (and traces when recorded).

    Attributes:
        metrics: one dict per run, the keys and values of ``metrics(trace)``.
        traces: one Trace per run (record=True), else None.
        end: index of each run's last sample, shape (N,).
        diverged: shape (N,) bool.
        window_max: name -> max |e| per joint over t >= t_from, shape (N, 2); NaN where
            no sample (or a non-finite one) lies in the window.
        settle: threshold -> settling time (s), shape (N,), NaN where none (or diverged).
        wall_s, cpu_s: wall and CPU (process) time of the loop (s); steps: control steps of a
            full run.
    """

    metrics: list[dict[str, Any]]
    end: np.ndarray
    diverged: np.ndarray
    window_max: dict[str, np.ndarray]
    settle: dict[float, np.ndarray]
    steps: int
    wall_s: float
    cpu_s: float = 0.0
    traces: list[Trace] | None = None
    extra: dict = field(default_factory=dict)

    @property
    def run_steps(self) -> int:
        """Control steps the runs made in all (diverged runs up to their divergence)."""
        return int(self.end.sum())


class _Stats:
    """Per-run divergence rule and metrics (uaman_sim.metrics.RunningMetrics), over chunks of samples."""

    def __init__(self, n: int, *, steps: int, dt: float, bound: float,
                 windows: dict[str, float], record: bool) -> None:
        self.n, self.steps, self.dt, self.bound = n, steps, dt, bound
        self.rule = DivergenceRule(bound)
        self.metrics = RunningMetrics(n, windows=windows)
        self.end = np.full(n, -1, dtype=np.int64)         # -1: still running
        self.reason = [''] * n
        self.cols = np.arange(n)
        self.chunks: list | None = [] if record else None

    @property
    def running(self) -> np.ndarray:
        return self.end < 0

    def add(self, k0: int, xs: np.ndarray, us: np.ndarray, laws: np.ndarray, sws: np.ndarray,
            rows: np.ndarray) -> None:
        """Take the samples k0.. of a chunk (a run that stops in it counts up to its end).

        States xs (m, 4, N), reference rows (m, 7), torques us and the law's
        torques laws (mu, N) with mu = m or m - 1, switch torques sws (mu, N).
        """
        m = xs.shape[0]
        mu = len(us)                                      # samples with a torque (m or m - 1)
        ks = np.arange(k0, k0 + m)
        t = ks * self.dt
        running = self.running
        full = bool(running.all())
        cols = self.cols if full else np.flatnonzero(running)   # the runs still counting
        if self.chunks is not None:
            pad = np.full((m - mu, self.n), np.nan)
            self.chunks.append((k0, np.moveaxis(xs, 1, -1).copy(), np.array(rows),
                                np.concatenate([us, pad]), np.concatenate([sws, pad])))
        if full:
            q, u, u_law, sw = xs, us, laws, sws
        else:
            q, u, u_law, sw = xs[..., cols], us[:, cols], laws[:, cols], sws[:, cols]
        e = q[:, 0:2] - rows[:, 0:2, None]                # (m, 2, N): e1, e2
        # candidates of the divergence rule (a superset: a sum of finite values may
        # overflow), then the exact rule per candidate
        ok = (np.abs(e).max() <= self.bound and math.isfinite(q[:, 2:4].sum())
              and math.isfinite(u_law.sum()))
        end = np.full(len(cols), -1, dtype=np.int64)
        if not ok:
            flag = ~(np.abs(e) <= self.bound).all(axis=1) | ~np.isfinite(q[:, 2] + q[:, 3])
            flag[:mu] |= ~np.isfinite(u_law)
            for c in np.flatnonzero(flag.any(axis=0)):
                j, why = self.rule.first(q[:, :, c], rows, u_law[:, c])
                if j is not None:
                    end[c] = k0 + j
                    self.reason[cols[c]] = why
        if ks[-1] == self.steps:
            end[end < 0] = self.steps
        stop = end >= 0
        if not stop.any():   # every sample of the chunk counts for every run
            self.metrics.add(slice(None) if full else cols, ks, t, e, u, sw)
            return
        go = ~stop
        if go.any():
            self.metrics.add(cols[go], ks, t, e[..., go], u[:, go], sw[:, go])
        # samples up to each run's end count, its end has no torque
        self.metrics.add(cols[stop], ks, t, e[..., stop], u[:, stop], sw[:, stop], nvalid=end[stop] - k0 + 1)
        self.end[cols[stop]] = end[stop]

    def result(self, labels: list[str], wall_s: float) -> BatchResult:
        diverged = np.array([bool(r) for r in self.reason])
        time_of = lambda k: k * self.dt  # noqa: E731
        out = self.metrics.result(labels, self.end, time_of, diverged, self.reason)
        res = BatchResult(metrics=out, end=self.end.copy(), diverged=diverged,
                          window_max=self.metrics.window_max(),
                          settle=self.metrics.settle(self.end, time_of, diverged), steps=self.steps,
                          wall_s=wall_s)
        if self.chunks is not None:
            res.traces = self._traces(labels, diverged)
        return res

    def _traces(self, labels: list[str], diverged: np.ndarray) -> list[Trace]:
        x = np.concatenate([c[1] for c in self.chunks])    # (samples, N, 4)
        r = np.concatenate([c[2] for c in self.chunks])
        u = np.concatenate([c[3] for c in self.chunks])
        sw = np.concatenate([c[4] for c in self.chunks])
        traces = []
        for i in range(self.n):
            n = int(self.end[i]) + 1
            t = np.arange(n) * self.dt
            ui, si = u[:n, i].copy(), sw[:n, i].copy()
            ui[-1] = si[-1] = np.nan  # no torque at the last sample
            traces.append(Trace(t=t, x=x[:n, i], r=r[:n, :6], u=ui, switch=si,
                                diverged=bool(diverged[i]),
                                divergence_time=float(t[-1]) if diverged[i] else None,
                                divergence_reason=self.reason[i], label=labels[i]))
        return traces


def batch_loop(plant: BatchPlant, reference: Reference, law: BatchPaperLaw | BatchTVLQR,
               initial_state: np.ndarray, *, steps: int, bound: float,
               sensor: BatchSensor | None = None, actuator: BatchActuator | None = None,
               record: bool = False, windows: dict[str, float] | None = None,
               labels: list[str] | None = None, chunk: int | None = None,
               kernel: str = 'auto') -> BatchResult:
    """Run N closed loops of ``steps`` control steps together (``closed_loop`` per run).

    Args:
        initial_state: shape (N, 4) (rad, rad/s).
        bound: the divergence bound on |error| (rad).
        record: keep every sample (Trace per run); off, only the metrics are kept.
        windows: extra name -> t_from (s): max |e| per joint over t >= t_from per run
            (BatchResult.window_max); 'after_0_5s' (0.5 s) is always there.
        chunk: samples per evaluation of the divergence rule and the metrics.
        kernel: 'auto' (the compiled paper-law steps of uaman_studies.kernel where they
            apply, else numpy's), 'numba' (those or ValueError saying why not), 'numpy'.
            BatchResult.extra['kernel'] says which ran.
    """
    import time

    x0 = np.asarray(initial_state, dtype=float)
    n = len(x0)
    labels = labels or [f'run {i}' for i in range(n)]
    windows = {'after_0_5s': 0.5, **(windows or {})}
    chunk = chunk or int(max(16, min(1000, 2 ** 16 // max(n, 1))))  # cache-sized
    rows = np.array([reference.sample(k) for k in range(steps + 1)], dtype=float)
    rcol = rows[:, :, None]                  # (steps + 1, 7, 1): a column per sample
    stats = _Stats(n, steps=steps, dt=plant.dt, bound=bound, windows=windows, record=record)
    for part in (plant, law):
        if part.n != n:
            part.resize(n)
    law.reset()
    if sensor is not None:
        sensor.reset()
    if actuator is not None:
        actuator.reset()
    if kernel not in KERNELS:
        raise ValueError(f'unknown kernel {kernel!r}; choose one of {", ".join(KERNELS)}')
    why = usable(law, sensor, actuator) if kernel != 'numpy' else 'numpy asked for'
    if why and kernel == 'numba':
        raise ValueError(f'the compiled kernel cannot run this batch: {why}')
    compiled = None if why else PaperChunk(plant, law, n)
    paper = isinstance(law, BatchPaperLaw)
    # the law's model terms are the plant's where it sees the exact state through the
    # plant's model; its sines and cosines are wherever it sees the exact state
    share_terms = paper and sensor is None and law.model is plant.model
    share_trig = paper and sensor is None and not share_terms
    model = plant.model
    ptrig, pterms = plant.trig, plant.terms
    xb = np.empty((chunk + 1, 4, n))         # a chunk's states (and the next chunk's first)
    xb[0] = x0.T
    ulb = np.empty((chunk, n))               # the law's torques
    ub = np.empty((chunk, n)) if actuator is not None else ulb  # the applied ones
    swb = np.zeros((chunk, n))               # switch torques (0 for tvlqr)
    t0, c0 = time.perf_counter(), time.process_time()
    with np.errstate(all='ignore'):  # diverged runs may overflow until the chunk ends
        for k0 in range(0, steps + 1, chunk):
            k1 = min(k0 + chunk, steps + 1)
            if sensor is not None:
                sensor.draw(k1 - k0)
            mu = min(k1, steps) - k0               # steps with a torque in this chunk
            if compiled is not None:
                compiled.run(xb, rows, k0, mu, ulb, swb)
            else:
                for j in range(mu):
                    k = k0 + j
                    x = xb[j]
                    terms = model.terms(x, model.trig(x, ptrig), pterms)
                    if sensor is not None:
                        law.torque(k, sensor.measure(x), rcol[k], ulb[j], swb[j])
                    elif share_terms:
                        law.torque(k, x, rcol[k], ulb[j], swb[j], terms=terms)
                    else:
                        law.torque(k, x, rcol[k], ulb[j], swb[j], trig=ptrig if share_trig else None)
                    u = ulb[j]
                    if actuator is not None:
                        u = actuator.apply(k, u, out=ub[j])
                    plant.step(x, u, terms, out=xb[j + 1])
            m = k1 - k0
            stats.add(k0, xb[:m], ub[:mu], ulb[:mu], swb[:mu], rows[k0:k1])
            running = stats.running
            if not running.any():
                break
            xb[0] = xb[m]
            if not running.all():  # park the stopped runs on a finite state
                xb[0][:, ~running] = 0.0
    res = stats.result(labels, time.perf_counter() - t0)
    res.cpu_s = time.process_time() - c0
    res.extra['kernel'] = 'numba' if compiled is not None else 'numpy'
    return res


def make_batch(cfg: Config, runs: Runs) -> dict[str, Any]:
    """Build the batch parts of a config (as ``simulate``): plant, reference, law, sensor, actuator.

    The law is its registry entry's batch form (uaman_control.registry), built from one
    single-run law per distinct controller model error of the runs.
    """
    n = len(runs)
    p, c = cfg.plant, cfg.controller
    plant_model = BatchModel.of(cfg.model('plant'))
    plant = BatchPlant(plant_model, integrator=p['integrator'], dt=p['dt'], friction=p['friction'],
                       n=n)
    reference = cfg.make_reference()
    sections: list[dict[str, Any]] = [c]
    group = np.zeros(n, dtype=np.int64)
    if runs.model_error is not None:
        rows, group = np.unique(runs.model_error, axis=0, return_inverse=True)
        group = np.asarray(group).reshape(-1)
        sections = [c | {'model_error': [float(v) for v in row]} for row in rows]
    laws = []
    for i, section in enumerate(sections):
        try:
            laws.append(law_from(section, reference, plant_integrator=p['integrator']))
        except UnphysicalModelError as e:
            raise UnphysicalModelError(f'run {int(np.flatnonzero(group == i)[0])}: {e}') from None
    law = LAWS[c['law']].batch.of(laws, n=n, group=group if len(laws) > 1 else None, plant_model=plant_model)
    over = {'noise_seed': runs.noise_seed, 'delay_steps': runs.delay_steps,
            'actuator_torque_limit': runs.torque_limit}
    return {'plant': plant, 'reference': reference, 'law': law,
            'sensor': imperfection_from('sensor', p, n=n, per_run=over),
            'actuator': imperfection_from('actuator', p, n=n, per_run=over)}


def default_state(cfg: Config) -> list[float]:
    """Return the config's initial (q1, q2, q1', q2')."""
    return list(cfg.plant['initial_position']) + list(cfg.plant['initial_velocity'])


def simulate_batch(cfg: Config, runs: Runs | None = None, *, duration: float | None = None,
                   record: bool = False, windows: dict[str, float] | None = None,
                   chunk: int | None = None, kernel: str = 'auto') -> BatchResult:
    """``simulate`` for N runs of one config at once (default: one run, the config's own).

    kernel: as ``batch_loop``'s.
    """
    duration = cfg.run['duration'] if duration is None else duration
    if duration > cfg.run['duration']:
        cfg = cfg.with_overrides('run', duration=duration)
    runs = runs if runs is not None else Runs(initial_state=[default_state(cfg)])
    parts = make_batch(cfg, runs)
    steps = int(round(duration / parts['plant'].dt))
    return batch_loop(parts['plant'], parts['reference'], parts['law'], runs.initial_state,
                      steps=steps, bound=cfg.run['divergence_bound'], sensor=parts['sensor'],
                      actuator=parts['actuator'], record=record, windows=windows,
                      labels=runs.labels, chunk=chunk, kernel=kernel)

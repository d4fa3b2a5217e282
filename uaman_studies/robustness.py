"""Robustness as a probability: scenarios whose parameters are drawn over N samples (beyond the paper).

A study scenario with ``samples: N`` and a ``draw`` mapping runs N samples of
each law, each with its own draw of

    model_error: {uniform: w[, parameters: [i, ...]]}   controller a_i (1 + U(-w, w)),
                                                        independent (default every a_i)
    noise_seed:  {integers: [lo, hi]}                   plant.noise_seed, uniform integer
    delay_steps: {integers: [lo, hi]} or {choice: [...]}  plant.delay_steps

on top of the scenario's fixed settings (plant, controller, run, drift), from
the random generator numpy.random.default_rng(seed) (``seed``, default 0).
A sample succeeds when it converges by the study's rule; the report gives the
success rate k / N with its 95 % Wilson score interval (scipy.stats.binomtest).
The samples run in the batch simulator (``uaman_studies.batch``), in chunks of
plain data (``robustness_chunk``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ['DRAW_KEYS', 'check_draw', 'draw_samples', 'robustness_chunk', 'run_judged', 'wilson']

DRAW_KEYS = ('model_error', 'noise_seed', 'delay_steps')


def check_draw(spec: Any, *, samples: Any, where: str) -> None:
    """Refuse a malformed draw (ValueError naming ``where`` and the key)."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f'{where}: samples must be an integer >= 1, got {samples!r}')
    if not isinstance(spec, dict) or not spec:
        raise ValueError(f'{where}: draw must map some of {list(DRAW_KEYS)} to distributions')
    bad = set(spec) - set(DRAW_KEYS)
    if bad:
        raise ValueError(f'{where}: draw: unknown keys {sorted(bad)}; known: {list(DRAW_KEYS)}')
    me = spec.get('model_error')
    if me is not None:
        if not isinstance(me, dict) or not isinstance(me.get('uniform'), (int, float)) or not (
                0.0 <= me['uniform'] < 1.0):
            raise ValueError(f'{where}: draw: model_error needs uniform: w with 0 <= w < 1 '
                             f'(relative half-width), got {me!r}')
    for key in ('noise_seed', 'delay_steps'):
        d = spec.get(key)
        if d is None:
            continue
        ok = isinstance(d, dict) and len(d) == 1 and (
            ('integers' in d and len(d['integers']) == 2 and 0 <= d['integers'][0] <= d['integers'][1])
            or ('choice' in d and len(d['choice']) > 0))
        if not ok:
            raise ValueError(f'{where}: draw: {key} needs integers: [lo, hi] (0 <= lo <= hi) or '
                             f'choice: [...], got {d!r}')


def _ints(rng: np.random.Generator, d: dict, n: int) -> np.ndarray:
    if 'integers' in d:
        lo, hi = (int(v) for v in d['integers'])
        return rng.integers(lo, hi + 1, size=n)
    return rng.choice(np.asarray(d['choice'], dtype=np.int64), size=n)


def draw_samples(spec: dict, *, samples: int, seed: int, n_params: int) -> dict[str, list]:
    """Draw the per-sample values: model_error (N, n_params), noise_seed (N,), delay_steps (N,)."""
    rng = np.random.default_rng(seed)
    out: dict[str, list] = {}
    for key in DRAW_KEYS:   # a fixed order: each key's draws do not depend on the others'
        d = spec.get(key)
        if d is None:
            continue
        if key == 'model_error':
            w = float(d['uniform'])
            idx = [int(i) - 1 for i in d.get('parameters', range(1, n_params + 1))]
            if any(not 0 <= i < n_params for i in idx):
                raise ValueError(f'model_error parameters are 1-based indices up to {n_params}, '
                                 f'got {d.get("parameters")}')
            err = np.zeros((samples, n_params))
            err[:, idx] = rng.uniform(-w, w, size=(samples, len(idx)))
            out[key] = err.tolist()
        else:
            out[key] = _ints(rng, d, samples).tolist()
    return out


def robustness_chunk(case: dict, draws: dict[str, list]) -> dict[str, list]:
    """Run the samples of one chunk (a pure function of plain data).

    Per sample: converged, diverged, final_max_error (rad, or None).
    """
    from uaman_studies.batch import Runs, default_state
    from uaman_studies.cases import case_config

    cfg = case_config(case)
    n = len(next(iter(draws.values())))
    states = np.tile(np.asarray(default_state(cfg), dtype=float), (n, 1))
    runs = Runs(initial_state=states,
                noise_seed=np.asarray(draws['noise_seed']) if 'noise_seed' in draws else None,
                model_error=np.asarray(draws['model_error']) if 'model_error' in draws else None,
                delay_steps=np.asarray(draws['delay_steps']) if 'delay_steps' in draws else None)
    res, judged = run_judged(case, cfg, runs)
    return {**judged, 'diverged': res.diverged.tolist()}


def run_judged(case: dict, cfg: Any, runs: Any) -> tuple[Any, dict[str, list]]:
    """Run a case's batch (``runs``) and judge each run by the study's rule: converged, final_max_error."""
    from uaman_studies.batch import simulate_batch

    duration = case['duration']
    t_end = int(round(duration / cfg.plant['dt'])) * cfg.plant['dt']
    res = simulate_batch(cfg, runs, duration=duration, windows={'final': t_end - case['window'] - 1e-9})
    final = res.window_max['final'].max(axis=1)
    ran = ~res.diverged
    return res, {'converged': (ran & (final < case['threshold'])).tolist(),
                 'final_max_error': [float(f) if r and math.isfinite(f) else None
                                     for f, r in zip(final, ran)]}


def wilson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (scipy.stats.binomtest)."""
    from scipy.stats import binomtest

    test = binomtest(int(successes), int(trials))
    ci = test.proportion_ci(confidence_level=confidence, method='wilson')
    return float(ci.low), float(ci.high)

"""``uaman basin``: maps of the initial errors from which each law recovers (beyond the paper).

For each law of a study file (or the one law of a config file), a grid of
initial errors (e1, e2) around q_r(0), the plant starting with the config's
initial velocity (at rest in the shipped configs), runs the batch closed
loop (``uaman_studies.batch``) for ``duration`` seconds and classifies each
cell:

    settles   not diverged and |e| < 0.01 rad on both joints from some time
              (the settling time, drawn as the shade) to the end of the run;
    bounded   ran to the end without diverging, but did not settle;
    diverges  left |e| <= run.divergence_bound, or became non-finite.

Each cell also carries the study's convergence rule (max |e| over the last
``window`` seconds below ``threshold``), so that the map can be read against
the bisection basin of ``uaman study``. The grid is cut into chunks of runs,
each a pure function of plain data (``basin_chunk``), run by
``uaman_studies.chunks`` (a process pool or Dask).

Writes DIR/basin.json and DIR/basin.png.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['OUTCOMES', 'basin_chunk', 'basin_map', 'figure', 'load_target']

OUTCOMES = ('settles', 'bounded', 'diverges')
SETTLE_THRESHOLD = 0.01
"""rad: 'settles' means |e| < this on both joints from the settling time to the end."""


def load_target(path: str | Path):
    """Read a study file (with laws) or a config file (its own law) as a Study."""
    from uaman_config.config import ConfigError, read_yaml, resolve
    from uaman_studies.study import Study, StudyError

    path = Path(path)
    try:
        data = read_yaml(path, what='study or config') or {}
    except ConfigError as exc:
        raise StudyError(str(exc)) from None
    if isinstance(data, dict) and 'laws' in data:
        return Study(data, str(path))
    cfg = resolve(data, str(path))
    return Study({'base': path.name, 'duration': cfg.run['duration'],
                  'laws': {cfg.controller['law']: {}}}, str(path))


def basin_chunk(case: dict, drifts: list[list[float]]) -> dict[str, list]:
    """Run one chunk of a map: the case's config from each initial error (e1, e2) (rad).

    A pure function of plain data. Returns per run: outcome, settle_s (or None),
    converged (the study's rule), final_max_error (rad, or None) and
    divergence_time (s, or None).
    """
    from uaman_studies.batch import Runs, default_state
    from uaman_studies.cases import case_config, reference_start
    from uaman_studies.robustness import run_judged

    cfg = case_config(case)
    q0 = reference_start(cfg.trajectory)
    v0 = default_state(cfg)[2:]
    d = np.asarray(drifts, dtype=float).reshape(-1, 2)
    states = np.column_stack([q0[0] + d[:, 0], q0[1] + d[:, 1],
                              np.full(len(d), v0[0]), np.full(len(d), v0[1])])
    res, judged = run_judged(case, cfg, Runs(initial_state=states))
    settle = res.settle[SETTLE_THRESHOLD]
    outcome = np.where(res.diverged, 'diverges', np.where(np.isfinite(settle), 'settles', 'bounded'))
    return {
        'outcome': outcome.tolist(),
        'settle_s': [None if not math.isfinite(s) else float(s) for s in settle],
        **judged,
        'divergence_time': [m['divergence_time'] for m in res.metrics],
        'run_steps': res.run_steps,
    }


def basin_map(study, *, grid: tuple[int, int] = (41, 41), span: tuple[float, float] = (0.6, 1.2),
              laws: list[str] | None = None, duration: float | None = None, chunk: int = 256,
              scheduler: str = 'auto', workers: int | None = None, progress: Any = True,
              cache_dir: str | Path | None = None) -> dict:
    """Map every law: cells e1 in [-span1, span1] x e2 in [-span2, span2] (rad).

    grid: points per axis (odd keeps e = 0). duration: s per run (default the
    study's basin duration, else its duration). chunk: runs per chunk.
    cache_dir: TVLQR gain cache shared by the workers (when UAMAN_GAIN_CACHE is unset).
    """
    from uaman_studies.chunks import run_chunks, shared_gains

    laws = laws or list(study.laws)
    for law in laws:
        if law not in study.laws:
            raise ValueError(f'{study.source}: no law {law!r}; the study has {list(study.laws)}')
    n1, n2 = int(grid[0]), int(grid[1])
    if n1 < 2 or n2 < 2 or not all(s > 0 and math.isfinite(s) for s in span):
        raise ValueError(f'grid needs at least 2 points per axis and span > 0 rad, got {grid}, {span}')
    if chunk < 1:
        raise ValueError(f'chunk must be >= 1 run, got {chunk}')
    if duration is None:
        duration = study.basin['duration'] if study.basin else study.duration
    e1 = np.linspace(-span[0], span[0], n1)
    e2 = np.linspace(-span[1], span[1], n2)
    cells = [[float(a), float(b)] for b in e2 for a in e1]   # row-major: e2 rows, e1 columns
    calls = []
    for law in laws:
        case = study.case(law, 'nominal', duration=duration)
        case['settings'].pop('drift', None)
        for i in range(0, len(cells), chunk):
            calls.append((case, cells[i:i + chunk]))
    t0 = time.perf_counter()
    with shared_gains(cache_dir):
        results, where = run_chunks(basin_chunk, calls, scheduler=scheduler, workers=workers,
                                    progress=progress, label='uaman basin')
    maps: dict[str, dict[str, Any]] = {}
    per_law = len(range(0, len(cells), chunk))
    for j, law in enumerate(laws):
        part = results[j * per_law:(j + 1) * per_law]
        merged: dict[str, list] = {k: sum((p[k] for p in part), []) for k in part[0] if k != 'run_steps'}
        maps[law] = {k: np.array(v, dtype=object).reshape(n2, n1).tolist() for k, v in merged.items()}
        maps[law]['counts'] = {o: merged['outcome'].count(o) for o in OUTCOMES}
        maps[law]['run_steps'] = sum(p['run_steps'] for p in part)
    return {'study': study.source, 'base': study.base_path, 'duration_s': duration,
            'settle_threshold_rad': SETTLE_THRESHOLD,
            'convergence': {'threshold_rad': study.threshold, 'window_s': study.window},
            'e1': e1.tolist(), 'e2': e2.tolist(), 'laws': {law: study.laws[law] for law in laws},
            'maps': maps, 'chunks': len(calls), 'ran_on': where,
            'wall_s': time.perf_counter() - t0}


def write(report: dict, out: str | Path) -> list[Path]:
    """DIR/basin.json and DIR/basin.png."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'basin.json').write_text(json.dumps(report, indent=1) + '\n')
    return [out / 'basin.json', figure(report, out / 'basin.png')]


def figure(report: dict, path: Path) -> Path:
    """One panel per law: green shades settle (darker: sooner), grey bounded, red diverges."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    laws = list(report['maps'])
    e1, e2 = np.array(report['e1']), np.array(report['e2'])
    fig, axes = plt.subplots(1, len(laws), figsize=(4.2 * len(laws) + 1.2, 4.4), squeeze=False,
                             sharey=True)
    dur = report['duration_s']
    extent = (e1[0] - 0.5 * (e1[1] - e1[0]), e1[-1] + 0.5 * (e1[1] - e1[0]),
              e2[0] - 0.5 * (e2[1] - e2[0]), e2[-1] + 0.5 * (e2[1] - e2[0]))
    im = None
    for ax, law in zip(axes[0], laws):
        m = report['maps'][law]
        outcome = np.array(m['outcome'])
        settle = np.array([[np.nan if v is None else v for v in row] for row in m['settle_s']], float)
        fixed = np.where(outcome == 'diverges', 1.0, np.where(outcome == 'bounded', 0.0, np.nan))
        ax.imshow(fixed, origin='lower', extent=extent, aspect='auto',
                  cmap=ListedColormap(['0.75', '#d62728']), vmin=0, vmax=1, interpolation='nearest')
        im = ax.imshow(np.where(outcome == 'settles', settle, np.nan), origin='lower', extent=extent,
                       aspect='auto', cmap='Greens_r', vmin=0.0, vmax=dur, interpolation='nearest')
        ax.plot(0, 0, 'k+', ms=8)
        c = m['counts']
        ax.set_title(f"{law}: {c['settles']} settle, {c['bounded']} bounded, {c['diverges']} diverge",
                     fontsize=9)
        ax.set_xlabel('initial e1 (rad)')
    axes[0][0].set_ylabel('initial e2 (rad)')
    assert im is not None  # one image per law, at least one law
    fig.colorbar(im, ax=axes[0].tolist(), label=f'settling time to |e| < {report["settle_threshold_rad"]} '
                 'rad (s)', shrink=0.85)
    axes[0][-1].legend(handles=[Patch(color='0.75', label='bounded'),
                                Patch(color='#d62728', label='diverges')],
                       loc='upper right', fontsize=8)
    fig.suptitle(f"Basins of the laws, {Path(report['base']).name}, runs of {dur:g} s", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)
    return path

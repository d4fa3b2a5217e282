"""``uaman study``: an offline robustness study of laws x scenarios (beyond the paper).

A study file (YAML, not a ROS parameter file) names a base config, the laws
(controller overrides), the scenarios (drift, plant and controller overrides
such as noise, delay, torque limit, friction and model error, and generated
model-error vertices) and a basin search. Every case is a pure function
``run_case(case) -> metrics dict`` of plain data, run in a
``concurrent.futures.ProcessPoolExecutor``; the basin of each law is the
largest drift c along a direction d (initial error c d) from which the run
still converges, found by bisection (which assumes the converging drifts
form an interval [0, c*]).

A run *converges* when it does not diverge (|error| > run.divergence_bound)
and max |e| over its last ``window`` seconds stays below ``threshold``.

Writes DIR/study.json, DIR/study.md and DIR/study.png.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from uaman_config.config import ConfigError, read_yaml
from uaman_studies.cases import case_config

__all__ = ['Study', 'StudyError', 'basin_search', 'fmt', 'load_study', 'run_case', 'run_study']


class StudyError(ValueError):
    """A study file is refused; the message names the file and the key."""


_STUDY_KEYS = {'base', 'duration', 'after', 'convergence', 'laws', 'scenarios',
               'model_error_vertices', 'basin', 'workers'}
_SCENARIO_KEYS = {'drift', 'plant', 'controller', 'run', 'samples', 'seed', 'draw'}
ROBUST_CHUNK = 10
"""Samples per chunk of a drawn scenario (uaman_studies.robustness)."""


class Study:
    """A parsed study file: plain data, picklable.

    Attributes:
        source: the study file.
        base: the base config as parsed YAML (a ROS parameter file), and base_path.
        duration: length of every run (s); after: start of the late-error window (s).
        threshold, window: the convergence rule (rad, s).
        laws: name -> controller overrides; scenarios: name -> scenario dict.
        basin: None or {'direction': [d1, d2], 'max': c_max, 'tolerance': tol, 'duration': s}.
    """

    def __init__(self, data: dict[str, Any], source: str) -> None:
        self.source = source
        if not isinstance(data, dict):
            raise StudyError(f'{source}: a study file is a mapping')
        unknown = set(data) - _STUDY_KEYS
        if unknown:
            raise StudyError(f'{source}: unknown keys {sorted(unknown)}; known: {sorted(_STUDY_KEYS)}')
        if 'base' not in data:
            raise StudyError(f'{source}: "base" (the config file the cases start from) is required')
        self.base_path = str((Path(source).parent / data['base']).resolve())
        try:
            self.base = read_yaml(self.base_path) or {}
        except ConfigError as exc:
            raise StudyError(f'{source}: cannot read the base config {self.base_path}: {exc}') from None
        self.duration = float(data.get('duration', 10.0))
        self.after = float(data.get('after', 2.0))
        conv = data.get('convergence', {}) or {}
        self.threshold = float(conv.get('threshold', 0.01))
        self.window = float(conv.get('window', 1.0))
        self.workers = data.get('workers')
        laws = data.get('laws') or {}
        if not isinstance(laws, dict) or not laws:
            raise StudyError(f'{source}: "laws" must map law names to controller parameters')
        self.laws = {str(k): dict(v or {}) for k, v in laws.items()}
        scen = data.get('scenarios') or {'nominal': {}}
        if not isinstance(scen, dict):
            raise StudyError(f'{source}: "scenarios" must map names to scenario settings')
        self.scenarios: dict[str, dict] = {}
        for name, s in scen.items():
            s = dict(s or {})
            bad = set(s) - _SCENARIO_KEYS
            if bad:
                raise StudyError(f'{source}: scenario {name!r}: unknown keys {sorted(bad)}; '
                                 f'known: {sorted(_SCENARIO_KEYS)}')
            if 'samples' in s or 'draw' in s:  # drawn over N samples: uaman_studies.robustness
                from uaman_studies.robustness import check_draw
                try:
                    check_draw(s.get('draw'), samples=s.get('samples'), where=f'scenario {name!r}')
                except ValueError as exc:
                    raise StudyError(f'{source}: {exc}') from None
            self.scenarios[str(name)] = s
        for spec in data.get('model_error_vertices') or []:
            self.scenarios.update(_vertices(spec, source))
        basin = data.get('basin')
        self.basin = None
        if basin:
            self.basin = {'direction': [float(v) for v in basin.get('direction', [1.0, 2.0])],
                          'max': float(basin.get('max', 0.5)),
                          'tolerance': float(basin.get('tolerance', 0.01)),
                          'duration': float(basin.get('duration', self.duration))}
        # validate every case's parameters now, not in a worker
        for law, scenario in itertools.product(self.laws, self.scenarios):
            try:
                case_config(self.case(law, scenario))
            except (ConfigError, ValueError) as exc:
                raise StudyError(f'{source}: law {law!r}, scenario {scenario!r}: {exc}') from None

    def case(self, law: str, scenario: str, drift: list[float] | None = None,
             duration: float | None = None) -> dict[str, Any]:
        """Return the plain-data description of one run."""
        s = copy.deepcopy(self.scenarios[scenario]) if scenario in self.scenarios else {}
        if drift is not None:
            s['drift'] = drift
        return {'law': law, 'scenario': scenario, 'base': self.base, 'base_path': self.base_path,
                'law_params': dict(self.laws[law]), 'settings': s,
                'duration': self.duration if duration is None else duration, 'after': self.after,
                'threshold': self.threshold, 'window': self.window}


def _vertices(spec: dict, source: str) -> dict[str, dict]:
    """Scenarios at the vertices of a box of relative model errors.

    spec: {'parameters': [indices of a_i, from 1], 'size': relative half-width,
    'n_params': number of model parameters}.
    """
    try:
        idx = [int(i) for i in spec['parameters']]
        size = float(spec['size'])
        n = int(spec.get('n_params', 5))
    except (KeyError, TypeError, ValueError):
        raise StudyError(f'{source}: model_error_vertices entries need parameters (1-based '
                         'indices) and size (relative error)') from None
    out = {}
    for signs in itertools.product((1, -1), repeat=len(idx)):
        err = [0.0] * n
        for i, sg in zip(idx, signs):
            err[i - 1] = sg * size
        name = 'model ' + ' '.join(f'a{i}{"+" if sg > 0 else "-"}{100 * size:g}%'
                                   for i, sg in zip(idx, signs))
        out[name] = {'controller': {'model_error': err}}
    return out


def load_study(path: str | Path) -> Study:
    """Read a study file (laws x scenarios); StudyError names the file and key of a bad one."""
    path = Path(path)
    try:
        data = read_yaml(path, what='study')
    except ConfigError as exc:
        raise StudyError(str(exc)) from None
    return Study(data or {}, str(path))


# -- one case -------------------------------------------------------------------------------------
def run_case(case: dict) -> dict[str, Any]:
    """Run one (law, scenario) case; a pure function of its plain-data description.

    Returns the law and scenario names, the metrics of ``uaman_sim.metrics``,
    max_abs_error_late (over [after, end], rad), final_max_error (over the
    last ``window`` s, rad), converged, and the wall time (s); or an 'error'.
    """
    from uaman_sim.metrics import metrics
    from uaman_studies.simulate import simulate

    t0 = time.perf_counter()
    out: dict[str, Any] = {'law': case['law'], 'scenario': case['scenario'],
                           'drift': case['settings'].get('drift')}
    try:
        cfg = case_config(case)
        tr = simulate(cfg, duration=case['duration'], label=f"{case['law']} / {case['scenario']}")
    except (ValueError, RuntimeError) as exc:
        out.update(error=str(exc), converged=False, wall_s=time.perf_counter() - t0)
        return out
    m = metrics(tr)
    e = np.abs(tr.error)
    late = tr.t >= case['after'] - 1e-9
    final = tr.t >= tr.t[-1] - case['window'] - 1e-9
    ran_to_end = not tr.diverged and tr.t[-1] >= case['duration'] - 1e-9
    final_max = e[final].max(axis=0).tolist() if ran_to_end else None
    m.update(out, max_abs_error_late=e[late].max(axis=0).tolist() if late.any() and ran_to_end else None,
             final_max_error=final_max,
             converged=bool(final_max is not None and max(final_max) < case['threshold']),
             wall_s=time.perf_counter() - t0)
    return m


def basin_search(study: Study, law: str) -> dict[str, Any]:
    """Find the largest drift c from which ``law`` still converges.

    The initial error is c d, d the study's direction; bisection on [0, max]
    to the tolerance.
    """
    assert study.basin is not None, 'the study has no basin section'
    b: dict[str, Any] = study.basin
    d = b['direction']

    def ok(c: float) -> bool:
        return run_case(study.case(law, 'nominal', drift=[c * d[0], c * d[1]],
                                   duration=b['duration']))['converged']

    runs = 1
    if ok(b['max']):
        return {'law': law, 'direction': d, 'c': b['max'], 'at_least': True, 'runs': runs}
    lo, hi = 0.0, b['max']
    while hi - lo > b['tolerance']:
        mid = 0.5 * (lo + hi)
        runs += 1
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return {'law': law, 'direction': d, 'c': lo, 'c_fails': hi, 'at_least': False, 'runs': runs}


def _robust_calls(study: Study, drawn: list[str]) -> list[tuple[tuple[str, str], tuple]]:
    """((law, scenario), chunk call) of every drawn scenario, ROBUST_CHUNK samples a chunk."""
    from uaman_studies.robustness import draw_samples, robustness_chunk

    out = []
    for scenario in drawn:
        spec = study.scenarios[scenario]
        n = spec['samples']
        for law in study.laws:
            case = study.case(law, scenario)
            n_params = len(case_config(case).model('controller').params)
            draws = draw_samples(spec['draw'], samples=n, seed=int(spec.get('seed', 0)),
                                 n_params=n_params)
            for i in range(0, n, ROBUST_CHUNK):
                part = {k: v[i:i + ROBUST_CHUNK] for k, v in draws.items()}
                out.append(((law, scenario), (robustness_chunk, case, part)))
    return out


def _robust_report(calls: list, results: list) -> list[dict[str, Any]]:
    from uaman_studies.robustness import wilson

    merged: dict[tuple[str, str], dict[str, list]] = {}
    for (key, _), res in zip(calls, results):
        m = merged.setdefault(key, {'converged': [], 'diverged': []})
        m['converged'] += res['converged']
        m['diverged'] += res['diverged']
    out = []
    for (law, scenario), m in merged.items():
        n, k = len(m['converged']), sum(m['converged'])
        out.append({'law': law, 'scenario': scenario, 'samples': n, 'successes': k, 'rate': k / n,
                    'ci95': list(wilson(k, n)), 'diverged': sum(m['diverged'])})
    return out


# -- the study ------------------------------------------------------------------------------------
def run_study(study: Study, out: str | Path, *, workers: int | None = None,
              progress: Any = True, scheduler: str = 'auto') -> dict[str, Any]:
    """Run every case and basin search in a process pool or on Dask; write tables and figure.

    progress: True writes a progress bar on stderr, a file object writes it there,
    False or None writes none. scheduler: see uaman_studies.chunks.run_chunks.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    drawn = [s for s, v in study.scenarios.items() if 'samples' in v]
    cases = [study.case(law, s) for law in study.laws for s in study.scenarios if s not in drawn]
    n_basin = len(study.laws) if study.basin else 0
    t0 = time.perf_counter()
    workers = workers or study.workers or os.cpu_count() or 1
    from uaman_studies.chunks import apply, run_chunks, shared_gains

    calls: list[tuple] = [(basin_search, study, law) for law in (study.laws if study.basin else ())]
    calls += [(run_case, c) for c in cases]  # the basin searches, the longest jobs, first
    robust, n_case = _robust_calls(study, drawn), len(calls)
    calls += [c for _, c in robust]
    with shared_gains(out / 'gain_cache'):  # share TVLQR gains between the worker processes
        done, where = run_chunks(apply, calls, scheduler=scheduler, workers=workers,
                                 progress=progress, label='uaman study')
    basins, results = done[:n_basin], done[n_basin:n_case]
    robustness = _robust_report(robust, done[n_case:])
    order = {(c['law'], c['scenario']): i for i, c in enumerate(cases)}
    results.sort(key=lambda r: order[(r['law'], r['scenario'])])
    basins.sort(key=lambda b: list(study.laws).index(b['law']))
    report = {'study': study.source, 'base': study.base_path, 'duration_s': study.duration,
              'after_s': study.after, 'convergence': {'threshold_rad': study.threshold,
                                                      'window_s': study.window},
              'laws': study.laws, 'scenarios': study.scenarios, 'cases': results, 'basin': basins,
              'robustness': robustness,
              'wall_s': time.perf_counter() - t0, 'workers': workers, 'ran_on': where}
    (out / 'study.json').write_text(json.dumps(_clean(report), indent=2) + '\n')
    (out / 'study.md').write_text(markdown(report))
    figure(report, out / 'study.png')
    return report


def _clean(v):
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating, np.integer)):
        return _clean(v.item())
    return v


def fmt(v: Any, f: str = '{:.4f}') -> str:
    """Format a number with f, a list of them as 'a / b', None as '-' (the reports' tables)."""
    if v is None:
        return '-'
    if isinstance(v, (list, tuple)):
        return ' / '.join(fmt(x, f) for x in v)
    return f.format(v)


def _status(r: dict) -> str:
    if r['diverged']:
        return f"diverged at {r['divergence_time']:.3f} s"
    return 'converged' if r['converged'] else 'not converged'


def _cell(r: dict) -> str:
    if r.get('error'):
        return 'error'
    if r['diverged']:
        return f"diverges ({r['divergence_time']:.2f} s)"
    if r['converged']:
        st = r.get('settling_time_0_01')
        return 'tracks' + ('' if st is None else f', < 0.01 rad from {st:.2f} s')
    return f"does not converge (last 1 s: {fmt(r['final_max_error'])} rad)"


def by_scenario(report: dict) -> list[str]:
    """Markdown table: one row per scenario, one column per law (the README's "which law")."""
    laws = list(dict.fromkeys(r['law'] for r in report['cases']))
    scenarios = list(dict.fromkeys(r['scenario'] for r in report['cases']))
    cells = {(r['law'], r['scenario']): _cell(r) for r in report['cases']}
    lines = ['| scenario | ' + ' | '.join(laws) + ' |', '|---' * (len(laws) + 1) + '|']
    for sc in scenarios:
        lines.append(f'| {sc} | ' + ' | '.join(cells.get((law, sc), '-') for law in laws) + ' |')
    if report['basin']:
        lines.append('| basin: largest drift c (1, 2) that converges | '
                     + ' | '.join(next((f"{'>= ' if x['at_least'] else ''}{x['c']:.3f} rad"
                                        for x in report['basin'] if x['law'] == law), '-')
                                  for law in laws) + ' |')
    return lines


def markdown(report: dict) -> str:
    """Write the study's tables (laws by scenario, one row per case, the basins) in Markdown."""
    lines = [f"# uaman study: {report['study']}", '',
             f"Base config `{report['base']}`; runs of {report['duration_s']:g} s; late window "
             f"t >= {report['after_s']:g} s; converged: not diverged and max |e| < "
             f"{report['convergence']['threshold_rad']:g} rad over the last "
             f"{report['convergence']['window_s']:g} s.", '', '## Laws by scenario', '',
             *by_scenario(report), '', '## Every case', '',
             '| law | scenario | result | max abs e late (rad) | max abs e last window (rad) | '
             'settle 0.01 (s) | peak abs u (N m) | switches/s |',
             '|---|---|---|---|---|---|---|---|']
    for r in report['cases']:
        if r.get('error'):
            lines.append(f"| {r['law']} | {r['scenario']} | error: {r['error']} | | | | | |")
            continue
        sw = r.get('switches_per_second')
        lines.append(f"| {r['law']} | {r['scenario']} | {_status(r)} | {fmt(r['max_abs_error_late'])} | "
                     f"{fmt(r['final_max_error'])} | {fmt(r.get('settling_time_0_01'), '{:.3f}')} | "
                     f"{fmt(r.get('peak_torque'), '{:.3f}')} | {'-' if not sw else f'{sw:.0f}'} |")
    if report.get('robustness'):
        lines += ['', '## Robustness over drawn parameters', '',
                  '| law | scenario | samples | converged | success rate | 95 % CI (Wilson) | diverged |',
                  '|---|---|---|---|---|---|---|']
        for r in report['robustness']:
            lines.append(f"| {r['law']} | {r['scenario']} | {r['samples']} | {r['successes']} | "
                         f"{r['rate']:.3f} | {r['ci95'][0]:.3f} - {r['ci95'][1]:.3f} | {r['diverged']} |")
    if report['basin']:
        lines += ['', '## Basin along the drift direction', '',
                  '| law | direction | largest converging c (rad) | first failing c | runs |',
                  '|---|---|---|---|---|']
        for b in report['basin']:
            c = f">= {b['c']:.4f}" if b['at_least'] else f"{b['c']:.4f}"
            lines.append(f"| {b['law']} | {tuple(b['direction'])} | {c} | "
                         f"{'-' if b['at_least'] else format(b['c_fails'], '.4f')} | {b['runs']} |")
    lines += ['', f"{len(report['cases'])} cases on {report['workers']} workers in "
              f"{report['wall_s']:.1f} s.", '']
    return '\n'.join(lines)


def figure(report: dict, path: Path) -> Path:
    """Draw grouped bars of the worst late error of each case, per scenario and law (log scale).

    Diverged cases are drawn at the divergence bound and hatched.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    laws = list(report['laws'])
    scen = list(dict.fromkeys(r['scenario'] for r in report['cases']))
    by = {(r['law'], r['scenario']): r for r in report['cases']}
    fig, ax = plt.subplots(figsize=(max(8, 0.9 * len(scen) + 2), 4.5))
    width = 0.8 / len(laws)
    lates = [max(r['max_abs_error_late']) for r in report['cases'] if r.get('max_abs_error_late')]
    top = 1.5 * max([1.0] + lates)  # diverged cases reach the top
    for i, law in enumerate(laws):
        for j, s in enumerate(scen):
            r = by.get((law, s), {})
            late = r.get('max_abs_error_late')
            bad = late is None
            v = top if bad else max(late)
            ax.bar(j + (i - (len(laws) - 1) / 2) * width, v, width, color=f'C{i}',
                   hatch='//' if bad else None, edgecolor='k' if bad else None,
                   label=law if j == 0 else None, alpha=0.5 if bad else 1.0)
    ax.axhline(report['convergence']['threshold_rad'], color='k', ls=':', lw=0.8)
    ax.set_yscale('log')
    ax.set_xticks(range(len(scen)))
    ax.set_xticklabels(scen, rotation=30, ha='right', fontsize=8)
    ax.set_ylabel(f"max |e| for t >= {report['after_s']:g} s (rad)")
    ax.set_title('Robustness study (hatched: diverged or error)')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis='y')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""``uaman score``: a scorecard of controllers over a fixed suite of runs through the nodes.

In the manner of RealAIGym's leaderboards (criteria of tracking, torque and
robustness, and one weighted score), but every entrant runs over the real
message path: uaman's laws (``paper``, ``tvlqr``, ``tvlqr_smc``) and an external
controller (any node, ``--controller-cmd``). Each entrant runs every case of
CASES: lockstep for determinism, one case in real time. Each run is analysed
from its bag as ``uaman analyze`` does.

Criteria per run (on the analysed trace, up to a divergence): max |e| after
0.5 s (rad, both joints), settle time (s, |e| < 0.01 rad from then on), peak
and integrated |u| (N m, N m s), torque smoothness (std of the step-to-step
change of u, N m), bounded (not diverged, the run not failed). The score
(0..1, higher is better): WEIGHTS['bounded'] x the fraction of cases bounded,
plus for each other criterion its weight x the mean over the cases of
1 - min(value / NORMS[criterion], 1), where only a case that settled earns it (a
controller that does not track earns nothing for a small torque).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uaman_config.config import Config, load_config
from uaman_bags.analyze import Analysis, analyze_bag
from uaman_bags import BagError
from uaman_tools.options import columns
from uaman_tools.runner import run

__all__ = ['CASES', 'CRITERIA', 'LAWS', 'NORMS', 'WEIGHTS', 'criteria_of', 'score', 'scorecard', 'table']

LAWS = ('paper', 'tvlqr', 'tvlqr_smc')
"""uaman's entrants, each on the config's own controller keys with ``law`` set."""

CASES: dict[str, tuple[str, dict[str, Any]]] = {
    'nominal': ('lockstep', {}),
    'model error +5 %': ('lockstep', {'model_error': 0.05}),
    'sensor noise 1 mrad': ('lockstep', {'plant.position_noise_std': 0.001, 'plant.velocity_filter': 50.0,
                                         'plant.noise_seed': 1}),
    'actuator delay 2 steps': ('lockstep', {'plant.delay_steps': 2}),
    'torque limit 2 N m': ('lockstep', {'plant.actuator_torque_limit': 2.0}),
    'real time': ('realtime', {}),
}
"""Case -> (mode, changes of the config). model_error: the plant's a1 and a2 that much larger than
the model every controller assumes (the plant's own model_parameters)."""

CRITERIA = ('max_error', 'settle_time', 'peak_torque', 'integrated_torque', 'smoothness')
NORMS = {'max_error': 1.0, 'settle_time': None, 'peak_torque': 5.0, 'integrated_torque': 20.0,
         'smoothness': 0.1}
"""The value of a criterion that earns nothing (settle time: the run's duration)."""
WEIGHTS = {'bounded': 0.4, 'max_error': 0.2, 'settle_time': 0.1, 'peak_torque': 0.1,
           'integrated_torque': 0.1, 'smoothness': 0.1}


def case_config(path: str | Path, *, law: str | None, changes: dict[str, Any]) -> Config:
    """Return the config of one run: the file, the entrant's law (None: external), the case's changes."""
    sets = [f'controller.law={law}'] if law else []
    sets += [f'{k}={json.dumps(v)}' for k, v in changes.items() if k != 'model_error']
    cfg = load_config(path, sets)
    if 'model_error' in changes:
        a = list(cfg.model().params)
        a[0], a[1] = a[0] * (1 + changes['model_error']), a[1] * (1 + changes['model_error'])
        cfg = cfg.with_overrides('plant', model_parameters=a)
    return cfg


def criteria_of(a: Analysis) -> dict[str, float | None]:
    """Return the criteria of one analysed run (see the module docstring); None where not defined.

    The torque criteria take the applied torque of every recorded state up to the trace's end
    (the state's effort: in real time the plant publishes its latest state, not every one), the
    integral over the time between states, the smoothness over consecutive steps only.
    """
    st, dt = a.recording.streams['state'], a.config.plant['dt']
    assert st.stamp_ns is not None and st.values is not None  # a state stream has both
    ks, first = np.unique(st.stamp_ns // int(round(dt * 1e9)), return_index=True)
    end = round(a.trace.t[-1] / dt) if a.trace.t.size else -1
    keep = ks <= end
    ks, u = ks[keep], st.values[first[keep], 4 + a.config.model().actuated]
    err = a.metrics.get('max_abs_error_after_0_5s')
    return {'max_error': max(err) if err and None not in err else None,
            'settle_time': a.metrics.get('settling_time_0_01'),
            'peak_torque': float(np.abs(u).max()) if u.size else None,
            'integrated_torque': float(np.sum(np.abs(u[1:]) * np.diff(ks)) * dt) if u.size > 1 else None,
            'smoothness': float(np.std(np.diff(u)[np.diff(ks) == 1])) if np.sum(np.diff(ks) == 1) > 1
            else None}


def scorecard(rows: Sequence[dict], *, duration: float) -> dict[str, dict]:
    """Entrant -> {robustness, score, criteria means} from the rows of its runs."""
    out: dict[str, dict] = {}
    for name in dict.fromkeys(r['entrant'] for r in rows):
        mine = [r for r in rows if r['entrant'] == name]
        bounded = [r['bounded'] for r in mine]
        total = WEIGHTS['bounded'] * float(np.mean(bounded))
        for c in CRITERIA:
            norm = NORMS[c] or duration
            credit = [1.0 - min(r[c] / norm, 1.0) if r['bounded'] and r['settle_time'] is not None
                      and r[c] is not None else 0.0 for r in mine]
            total += WEIGHTS[c] * float(np.mean(credit))
        out[name] = {'robustness': float(np.mean(bounded)), 'score': total, 'cases': len(mine)}
    return out


def score(config: str | Path, *, out: Path, laws: Sequence[str] = LAWS,
          controller_cmd: str | None = None, controller: str | None = None,
          duration: float | None = None, cases: Sequence[str] | None = None, log=print) -> dict:
    """Run every entrant through every case; write out/scorecard.json and return it."""
    for given in laws:
        if given not in LAWS:
            raise ValueError(f'--laws: unknown law {given!r}; choose from {", ".join(LAWS)}')
    chosen = list(CASES) if cases is None else list(cases)
    for c in chosen:
        if c not in CASES:
            raise ValueError(f'unknown case {c!r}; the cases are {", ".join(CASES)}')
    entrants: list[tuple[str, str | None]] = [(law, law) for law in laws]  # (directory, law)
    if controller_cmd is not None or controller is not None:
        entrants.append(('external', None))
    if not entrants:
        raise ValueError('nothing to score: give --laws or --controller-cmd')
    base = load_config(config)
    duration = float(base.run['duration'] if duration is None else duration)
    rows = []
    for name, law in entrants:
        for case in chosen:
            mode, changes = CASES[case]
            cfg = case_config(config, law=law, changes=changes)
            where = out / name / case.replace(' ', '_').replace('%', 'pc').replace('+', '')
            t0 = time.monotonic()
            rep = run(cfg, out=where, mode=mode, duration=duration, log=lambda *a: None,
                      controller=controller if law is None else None,
                      controller_cmd=controller_cmd if law is None else None)
            row: dict[str, Any] = {'entrant': name, 'case': case, 'mode': mode, 'run_ok': rep.ok,
                                   'failed': rep.failed, 'out': str(where)}
            try:
                a = analyze_bag(rep.bag) if rep.bag is not None else None
            except BagError as exc:
                a, row['error'] = None, str(exc)
            if a is not None:
                if law is None:
                    row['entrant'] = a.metrics['controller']  # external (NAME)
                row |= criteria_of(a)
                row['diverged'] = bool(a.metrics['diverged'])
            else:
                row |= {c: None for c in CRITERIA}
                row['diverged'] = None
            row['bounded'] = bool(rep.ok and row['diverged'] is False)
            rows.append(row)
            log(f"{row['entrant']}, {case}: {'bounded' if row['bounded'] else 'NOT bounded'} "
                f'({time.monotonic() - t0:.0f} s)')
    doc = {'config': str(config), 'duration_s': duration, 'weights': WEIGHTS, 'norms': NORMS,
           'rows': rows, 'scorecard': scorecard(rows, duration=duration)}
    out.mkdir(parents=True, exist_ok=True)
    (out / 'scorecard.json').write_text(json.dumps(doc, indent=2, default=float))
    return doc


def _cell(v: Any, fmt: str = '{:.3f}') -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '-'
    return fmt.format(v)


def table(doc: dict) -> str:
    """Make the scorecard's tables: one row per run, then one per entrant with its score."""
    head = ['entrant', 'case', 'max|e| t>0.5 s', 'settle (s)', 'peak |u|', 'int |u| (N m s)',
            'smoothness', 'bounded']
    rows = [head] + [[r['entrant'], r['case'], _cell(r['max_error'], '{:.4f}'), _cell(r['settle_time']),
                      _cell(r['peak_torque']), _cell(r['integrated_torque']),
                      _cell(r['smoothness'], '{:.4f}'),
                      'yes' if r['bounded'] else ('diverged' if r['diverged'] else 'FAILED run')]
                     for r in doc['rows']]
    card = [['entrant', 'robustness', 'score']] + [[n, f"{c['robustness']:.2f}", f"{c['score']:.3f}"]
                                                   for n, c in sorted(doc['scorecard'].items(),
                                                                      key=lambda kv: -kv[1]['score'])]
    weights = ', '.join(f'{k} {w:g}' for k, w in doc['weights'].items())
    norms = ', '.join(f'{k} {v:g}' if v else f'{k} the duration' for k, v in doc['norms'].items())
    legend = f'weights: {weights}; a criterion earns nothing at: {norms}'
    return '\n'.join(columns(rows) + [''] + columns(card) + [legend])

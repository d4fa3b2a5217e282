"""``uaman reproduce``: both of the paper's studies, one row per claim, figures like Figs. 3 and 4.

Runs offline (uaman_studies.simulate) by default: the Acrobot study
(config/acrobot.yaml) and the class-II study with Table 1 read twice, the
alphas solved (config/planar.yaml) and as printed (config/planar_table1.yaml),
each for every eta of ``etas`` (the paper gives none; uaman's configs use 1).
Writes into ``out``:

- ``fig3_acrobot.png``, ``fig4_planar.png``, ``fig4_planar_table1.png``: from
  top to bottom the passive and actuated positions (Fig. 4: actuated first, as
  the paper) against their references, the position errors and the control
  torque, for eta = 1; the run continues to a 10 rad error bound so the
  divergence is visible, and the time the error passes the config's bound
  (1 rad) is marked;
- ``reproduction.md`` (and ``reproduction.json``): one row per claim of the
  paper, what it says, what uaman measures and the command, then the eta
  sweep of both studies.

With ``nodes`` the eta = 1 case of each study also runs through the plant,
trajectory and controller nodes in lockstep (uaman_tools.runner, recorded),
and the bag's samples are compared with the offline run's.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

from uaman_config.config import Config, load_config
from uaman_control import make_law
from uaman_sim.model import make_model
from uaman_sim.metrics import DivergenceRule, metrics
from uaman_studies.simulate import simulate
from uaman_studies.study import fmt
from uaman_sim.trace import Trace
from uaman_traj.reference import Reference
from uaman_traj.transfer import TABLE1, given_plan, plan_transfer

__all__ = ['CASES', 'ETAS', 'config_dir', 'reproduce']

ETAS = (0.0, 1.0, 10.0, 50.0)
"""The eta sweep (rad/s^2): the paper gives no eta."""

CASES = {
    'acrobot': ('acrobot.yaml', 'Acrobot (eq. 31), inverted periodic motion, drift (0.2, 0.4) rad'),
    'planar': ('planar.yaml', 'class II (eq. 37) with friction, T1 then T2, alphas solved'),
    'planar_table1': ('planar_table1.yaml', 'class II (eq. 37) with friction, T1 then T2, '
                      "Table 1's alphas as printed"),
}
"""Case name: (shipped config, what it is)."""

_FIGURES = {'acrobot': 'fig3_acrobot.png', 'planar': 'fig4_planar.png',
            'planar_table1': 'fig4_planar_table1.png'}
_FIGURE_BOUND = 10.0  # rad: the figures' runs go on past the 1 rad rule to show the divergence


def config_dir() -> Path:
    """Return the shipped config directory: the source tree's, else the installed share/uaman/config."""
    here = Path(__file__).resolve().parents[1] / 'config'
    if (here / 'acrobot.yaml').exists():
        return here
    return Path(sys.prefix) / 'share' / 'uaman' / 'config'


# -- the claims -----------------------------------------------------------------------------

def _property1() -> dict:
    printed = make_model('acrobot', [0.0043, 0.00506, 0.0338, 0.0493, 0.0379], allow_unphysical=True)
    q2 = np.linspace(-math.pi, math.pi, 3601)
    det = np.asarray(printed.det_inertia(q2))
    lo, hi = make_model('acrobot').det_range()
    return {'claim': 'Property 1: M(q) symmetric positive definite for all q (Acrobot, eq. 32)',
            'paper': 'a3 = 0.0338 kg m^2 (eq. 32)',
            'uaman': f'with the printed a3, det M < 0 for {100 * (det < 0).mean():.0f} % of q2 '
                     f'(min {det.min():.4e}): not an inertia matrix; a3 = 0.00338 gives det M in '
                     f'[{lo:.4e}, {hi:.4e}] (the default)',
            'holds': False, 'det_min_printed': float(det.min()), 'det_range_corrected': [lo, hi]}


def _eq36() -> dict:
    """Integrate the unactuated row of eq. 31 along the zero dynamics with the printed and corrected sign."""
    model = make_model('acrobot')
    a1, a2, a4, a5 = model.a1, model.a2, model.a4, model.a5
    out = {}
    for name, sign in (('printed', 1.0), ('corrected', -1.0)):
        def f(_t, y, sign=sign):
            return [y[1], (a4 * math.sin(y[0]) + sign * a5 * math.sin(math.pi - y[0])) / (a1 - a2)]
        t = np.arange(3001) * 1e-3
        sol = solve_ivp(f, (0.0, 3.0), [0.3, 0.0], t_eval=t, method='DOP853', rtol=1e-12, atol=1e-13)
        q1, dq1 = sol.y
        ddq1 = np.array([f(0.0, y)[1] for y in sol.y.T])
        ref = Reference(model=model, dt=1e-3, q=np.column_stack([q1, math.pi - 2 * q1]),
                        dq=np.column_stack([dq1, -2 * dq1]), ddq=np.column_stack([ddq1, -2 * ddq1]))
        out[name] = float(np.abs(ref.residual()).max())
    return {'claim': 'eq. 36: the zero dynamics on 2 q1 + q2 = phi are feasible (satisfy eq. 31)',
            'paper': "q1'' = (a4 sin q1 + a5 sin(phi - q1)) / (a1 - a2)",
            'uaman': f"unactuated row of eq. 31 along it over 3 s: {out['printed']:.2e} N m as printed; "
                     f"{out['corrected']:.1e} N m with -a5 (q1'' = -15.000 sin q1), the reference used",
            'holds': False, 'residual_printed': out['printed'], 'residual_corrected': out['corrected']}


def _table1() -> list[dict]:
    model = make_model('planar')
    rows = []
    for name, c in TABLE1.items():
        kw = dict(start=c['start'], goal=c['goal'], t0=c['t0'], tf=c['tf'])
        solved = plan_transfer(model, **kw)
        printed = given_plan(model, alpha=c['alpha'], **kw)
        a = solved.transfer.alpha
        diff = max(abs(x - y) for x, y in zip(a, c['alpha']))
        same = all(math.copysign(1, x) == math.copysign(1, y) for x, y in zip(a, c['alpha']))
        r = printed.residual
        rows.append({
            'claim': f'Table 1, {name}: {c["start"][0]:.4f}, {c["start"][1]:.4f} -> {c["goal"][0]:.4f}, '
                     f'{c["goal"][1]:.4f} on [{c["t0"]:g}, {c["tf"]:g}] s ends at rest on target '
                     '(eqs. 38-41)',
            'paper': f'alpha = ({c["alpha"][0]}, {c["alpha"][1]})',
            'uaman': f'the printed alphas leave q_u(tf) - q_uf = {r[0]:.3e} rad, '
                     f'q_u\'(tf) = {r[1]:.3e} rad/s; '
                     f'shooting from them: ({a[0]:.4f}, {a[1]:.4f}), within {diff:.4f} of Table 1, '
                     f'{"same" if same else "different"} signs, '
                     f'residual {max(map(abs, solved.residual)):.1e}',
            'holds': diff < 0.02 and same, 'solved': list(a), 'printed_residual': list(r),
            'solved_residual': list(solved.residual)})
    return rows


def _coupling(traces: dict[str, Trace], cfgs: dict[str, Config]) -> list[dict]:
    """Eq. 17/18 and the bound on D, along the states of the eta = 1 runs (every 10th sample)."""
    worst_sv, worst_proj = 0.0, 0.0
    eq18 = {'printed': 0.0, 'corrected': 0.0}
    scale = 0.0
    for case, tr in traces.items():
        c = cfgs[case].controller
        model = cfgs[case].model('controller')
        law = make_law(model, law='paper', gamma=c['gamma'], alpha=c['alpha'], eta=c['eta'])
        g, a = c['gamma'], c['alpha']
        for k in range(0, len(tr.t) - 1, 10):
            x, r = tr.x[k], tr.r[k]
            m = law.internals(x, list(r) + [0.0])
            D = m['D']
            worst_sv = max(worst_sv, float(np.linalg.svd(D, compute_uv=False)[-1]))
            worst_proj = max(worst_proj, float(np.abs(D @ D - D).max()))
            # s' of the nominal model under the law's torque, against eq. 18
            ddq = model.accel_matrix(x[:2], x[2:4], model.B * m['u'])
            ds = ddq - r[4:6] + g * m['de']
            minv_h = np.linalg.solve(model.inertia(x[:2]), model.bias(x[:2], x[2:4]))
            printed = (D - np.eye(2)) @ (r[4:6] + minv_h - (g + a) * m['e'] - a * g * m['e'])
            for name, delta in (('printed', printed), ('corrected', m['delta'])):
                eq18[name] = max(eq18[name], float(np.abs(ds - (-a * m['s'] + D @ m['omega'] + delta)).max()))
            scale = max(scale, float(np.abs(ds).max()))
    return [
        {'claim': "eq. 17/18: s' = -alpha s + D omega + delta with delta of eq. 17",
         'paper': 'delta = (D - I)(q_r\'\' + M^-1 h - (gamma + alpha) e - alpha gamma e)',
         'uaman': f"along the runs' states, max |s' - eq. 18| = {eq18['printed']:.3e} with the printed delta "
                  f"(max |s'| {scale:.3e}); {eq18['corrected']:.1e} with (gamma + alpha) e' in place of the "
                  '(gamma + alpha) e, i.e. delta = (D - I)(q_r\'\' + M^-1 h + phi)',
         'holds': False, 'eq18_printed': eq18['printed'], 'eq18_corrected': eq18['corrected']},
        {'claim': 'the proof of Theorem 1: mu_D <= ||D(q)||, used with eta >= ||delta|| / mu_D (eq. 16), '
                  'as if ||D^T s|| >= mu_D ||s||',
         'paper': 'D = M^-1 B B_bar M bounded below by mu_D > 0',
         'uaman': f'D is a rank-one projector: max |D^2 - D| = {worst_proj:.1e}, smallest singular value '
                  f'at most {worst_sv:.1e} along the runs; D^T s = 0 for s in a whole direction, so no '
                  'mu_D > 0 bounds ||D^T s|| / ||s|| from below',
         'holds': False, 'max_smallest_singular_value': worst_sv, 'max_projector_error': worst_proj},
    ]


def _behaviour_rows(sweep: dict[str, dict[float, dict]]) -> list[dict]:
    acro = sweep['acrobot']
    times = ', '.join(f'{fmt(m["divergence_time"], "{:.3f}")} s (eta {eta:g})' for eta, m in acro.items())
    rows = [{'claim': 'Acrobot (Fig. 3): the errors converge to a small neighbourhood of zero after 0.5 s',
             'paper': 'gamma = 30, alpha = 15, drift (0.2, 0.4) rad, Euler 1 ms, eta not given',
             'uaman': f'the error passes 1 rad at {times}',
             'holds': not any(m['diverged'] for m in acro.values())}]
    for case in ('planar', 'planar_table1'):
        m1 = sweep[case][1.0]
        what = 'alphas solved' if case == 'planar' else "Table 1's alphas as printed"
        after = m1['max_abs_error_after_0_5s']
        span = 'after 0.5 s'
        if after[0] is None:  # a run shorter than 0.5 s
            after, span = m1['max_abs_error'], 'over the run'
        late = fmt(after)
        div = (f"passes 1 rad at t = {m1['divergence_time']:.3f} s" if m1['diverged']
               else 'stays within 1 rad')
        rows.append({
            'claim': f'class II with friction (Fig. 4, {what}): tracking with small bounded errors',
            'paper': 'gamma = 7, alpha = 25, friction 0.005 on both joints unknown to the controller',
            'uaman': f'eta = 1: max |e| {span} {late} rad (q_a / q_u), the error {div}; '
                     f"peak torque {fmt(m1['peak_torque'], '{:.3f}')} N m",
            'holds': (not m1['diverged']) and max(after) < 0.05})
    return rows


# -- runs and figures -----------------------------------------------------------------------

def _figure(case: str, tr: Trace, cfg: Config, path: Path, *, bound: float) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    # the paper's order, the state's: Fig. 3 the non-actuated joint first, Fig. 4 the actuated one
    names = (('q1 (non-actuated)', 'q2 (actuated)') if cfg.plant['model'] == 'acrobot'
             else ('q_a (actuated)', 'q_u (non-actuated)'))
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(7.5, 9))
    for ax, j, name in zip(axes[:2], (0, 1), names):
        ax.plot(tr.t, tr.q_r[:, j], '--', color='k', lw=1.2, label='reference')
        ax.plot(tr.t, tr.q[:, j], color='C0', lw=1.0, label='uaman')
        ax.set_ylabel(f'{name} (rad)')
    for j in range(2):
        axes[2].plot(tr.t, tr.error[:, j], lw=1.0, label=f'e{j + 1}')
    axes[2].set_ylabel('errors (rad)')
    axes[3].plot(tr.t, tr.u, lw=0.6, color='C3')
    axes[3].set_ylabel('u (N m)')
    axes[3].set_xlabel('t (s)')
    k1, _ = DivergenceRule(bound).first(tr.x, tr.r)  # the config's rule on the wider run
    t1 = None if k1 is None else float(tr.t[k1])
    for ax in axes:
        ax.grid(alpha=0.3)
        if t1 is not None:
            ax.axvline(t1, color='red', lw=0.8, ls='--')
        if tr.divergence_time is not None:
            ax.axvline(tr.divergence_time, color='red', lw=1.2)
    axes[0].legend(loc='best', fontsize=8)
    axes[2].legend(loc='best', fontsize=8)
    c = cfg.controller
    mark = f', |e| > {bound:g} rad at {t1:.3f} s (dashed)' if t1 is not None else ''
    if tr.divergence_time is not None:
        mark += f', the run ends at {tr.divergence_time:.3f} s ({tr.divergence_reason}, solid)'
    fig.suptitle(f'{CASES[case][1]}\ngamma = {c["gamma"]:g}, alpha = {c["alpha"]:g}; eta = {c["eta"]:g} '
                 f'(uaman; the paper gives no eta){mark}', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


RecordedRun = Callable[[Config, Path], Path]
"""Runs a config through the nodes in lockstep, recorded into a directory; returns its bag.

Raises RuntimeError with the reason when the run fails (uaman_tools.runner.recorded_run).
"""


def _compare_nodes(case: str, cfg: Config, offline: Trace, out: Path, *, through: RecordedRun) -> dict:
    """Run the case through the three nodes (``through``), against the offline samples."""
    from uaman_bags.analyze import analyze_bag

    where = out / 'nodes' / case
    where.mkdir(parents=True, exist_ok=True)
    bag = through(cfg, where)
    tr = analyze_bag(bag).trace
    n = min(len(tr.t), len(offline.t))
    dx = float(np.abs(tr.x[:n] - offline.x[:n]).max())
    m = n - 1  # the last offline sample applies no torque
    du = float(np.abs(tr.u[:m] - offline.u[:m]).max()) if m > 0 else 0.0
    return {'samples': n, 'max_state_difference': dx, 'max_torque_difference': du, 'bag': str(bag),
            'equal_1e-12': dx <= 1e-12 and du <= 1e-12}


def reproduce(out: str | Path, *, duration: float | None = None, etas: tuple[float, ...] = ETAS,
              nodes: RecordedRun | None = None, log: Callable[..., None] = print) -> dict:
    """Run both studies and write the figures, reproduction.md and reproduction.json into out.

    duration: shorten every run (s; default each config's 10 s). nodes: run
    the eta = 1 case of each study through the nodes too, with this function
    (the command line gives uaman_tools.runner.recorded_run). Returns the
    report written to reproduction.json.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if 1.0 not in etas:
        etas = tuple(etas) + (1.0,)
    sweep: dict[str, dict[float, dict]] = {}
    cfgs: dict[str, Config] = {}
    runs: dict[str, Trace] = {}
    for case in CASES:
        cfg = load_config(config_dir() / CASES[case][0])
        if duration is not None:
            cfg = cfg.with_overrides('run', duration=duration)
        cfgs[case] = cfg.with_overrides('controller', eta=1.0)
        sweep[case] = {}
        for eta in etas:
            c = cfg.with_overrides('controller', eta=float(eta))
            c._cache['reference'] = cfgs[case].make_reference()  # one reference per case
            tr = simulate(c, label=f'{case} eta {eta:g}')
            sweep[case][float(eta)] = metrics(tr)
            if eta == 1.0:
                runs[case] = tr
        log(f'{case}: ' + ', '.join(
            f"eta {eta:g}: " + (f"diverged at {m['divergence_time']:.3f} s" if m['diverged'] else 'bounded')
            for eta, m in sweep[case].items()))
    figures = []
    for case, cfg in cfgs.items():
        wide = cfg.with_overrides('run', divergence_bound=max(_FIGURE_BOUND, cfg.run['divergence_bound']))
        wide._cache['reference'] = cfg.make_reference()
        figures.append(_figure(case, simulate(wide), cfg, out / _FIGURES[case],
                               bound=cfg.run['divergence_bound']).name)
    claims = [_property1(), _eq36(), *_table1(), *_coupling(runs, cfgs), *_behaviour_rows(sweep)]
    through = {}
    if nodes is not None:
        for case, cfg in cfgs.items():
            through[case] = _compare_nodes(case, cfg, runs[case], out, through=nodes)
    report = {'claims': claims, 'sweep': {c: {str(e): m for e, m in s.items()} for c, s in sweep.items()},
              'nodes': through, 'figures': figures, 'duration': duration,
              'references': {c: cfg.make_reference().info for c, cfg in cfgs.items()}}
    (out / 'reproduction.json').write_text(json.dumps(report, indent=2, default=float) + '\n')
    (out / 'reproduction.md').write_text(_markdown(report, etas=etas))
    return report


def _cell(text: str) -> str:
    """Make a markdown table cell: norms and absolute values written without the column bar."""
    return text.replace('||', '‖').replace('|', '\\|')


def _markdown(report: dict, *, etas: tuple[float, ...]) -> str:
    d = report['duration']
    cmd = 'uaman reproduce --out DIR' + (f' --duration {d:g}' if d is not None else '')
    lines = ['# The paper, reproduced', '',
             f'Written by `{cmd}` (offline: explicit Euler at 1 ms, as the paper; runs of '
             f'{"10 s" if d is None else f"{d:g} s"}). One row per claim of the paper.', '',
             '| claim | the paper | uaman measures | holds | command |', '|---|---|---|---|---|']
    for c in report['claims']:
        command = '`uaman reproduce`'
        if c['claim'].startswith('Table 1'):
            case = TABLE1['T1' if 'T1' in c['claim'] else 'T2']
            command = (f"`uaman plan --start {case['start'][0]:.16g} {case['start'][1]:.16g} --goal "
                       f"{case['goal'][0]:g} {case['goal'][1]:.16g} --t0 {case['t0']:g} --tf {case['tf']:g}` "
                       f"(add `--alphas {case['alpha'][0]} {case['alpha'][1]}` for the printed ones)")
        elif c['claim'].startswith('Acrobot'):
            command = '`uaman simulate config/acrobot.yaml --out runs/acrobot`'
        elif 'as printed' in c['claim']:
            command = '`uaman simulate config/planar_table1.yaml --out runs/planar_table1`'
        elif 'alphas solved' in c['claim']:
            command = '`uaman simulate config/planar.yaml --out runs/planar`'
        cells = [_cell(c['claim']), _cell(c['paper']), _cell(c['uaman']), 'yes' if c['holds'] else 'no',
                 command]
        lines.append('| ' + ' | '.join(cells) + ' |')
    lines += ['', '## eta sweep (the paper gives no eta)', '',
              'Each case at the config\'s 1 rad divergence rule: max |e| after 0.5 s per joint (rad, up to '
              'the divergence), the time |e| passes 1 rad, peak torque and sign changes per second of the '
              'switching term.', '',
              '| case | eta | max abs(e) after 0.5 s (rad) | passes 1 rad at (s) | peak abs(u) (N m) '
              '| switches/s |',
              '|---|---|---|---|---|---|']
    for case, per in report['sweep'].items():
        for eta, m in per.items():
            lines.append(f"| {case} | {float(eta):g} | {fmt(m['max_abs_error_after_0_5s'])} | "
                         f"{fmt(m['divergence_time'], '{:.3f}') if m['diverged'] else 'never'} | "
                         f"{fmt(m['peak_torque'], '{:.3f}')} | {fmt(m['switches_per_second'], '{:.0f}')} |")
    lines += ['', '## Both readings of Table 1', '']
    for case in ('planar', 'planar_table1'):
        info = report['references'][case]
        for i, (a, r) in enumerate(zip(info['alphas'], info['end_residuals'])):
            lines.append(f"- {case}, T{i + 1}: alpha = ({a[0]:.4f}, {a[1]:.4f}) ({info['roots'][i]}), "
                         f"end residual q_u(tf) - q_uf = {r[0]:.3e} rad, q_u'(tf) = {r[1]:.3e} rad/s")
    if report['nodes']:
        lines += ['', '## Through the nodes (lockstep, recorded, `--nodes`)', '',
                  '| case | samples | max abs(state - offline) | max abs(torque - offline) '
                  '| equal to 1e-12 |',
                  '|---|---|---|---|---|']
        for case, r in report['nodes'].items():
            lines.append(f"| {case} (eta 1) | {r['samples']} | {r['max_state_difference']:.1e} | "
                         f"{r['max_torque_difference']:.1e} | {'yes' if r['equal_1e-12'] else 'NO'} |")
    lines += ['', 'Figures: ' + ', '.join(f'`{f}`' for f in report['figures'])
              + ' (positions against references, errors, control torque; eta = 1).', '']
    return '\n'.join(lines)

"""One case of a study (plain data, as the workers get it) made into its config."""

from __future__ import annotations

import copy

from uaman_config.config import Config, resolve

__all__ = ['case_config', 'reference_start']


def case_config(case: dict) -> Config:
    """Return the config of one study case (plain data: base, law_params, settings)."""
    cfg = resolve(copy.deepcopy(case['base']), case['base_path'])
    cfg = cfg.with_overrides('controller', **case['law_params'])
    s = case['settings']
    for node in ('plant', 'controller', 'run'):
        if s.get(node):
            cfg = cfg.with_overrides(node, **s[node])
    if s.get('drift') is not None:
        q0 = reference_start(cfg.trajectory)
        d = [float(v) for v in s['drift']]
        cfg = cfg.with_overrides('plant', initial_position=[q0[0] + d[0], q0[1] + d[1]])
    cfg.model('controller')  # model errors must keep Property 1
    return cfg


def reference_start(traj: dict) -> tuple[float, float]:
    """q_r(0) of a reference from its parameters (rad)."""
    if traj['kind'] == 'acrobot_orbit':
        return traj['q1_0'], traj['phi'] - 2.0 * traj['q1_0']
    return traj['waypoints'][0], traj['waypoints'][1]

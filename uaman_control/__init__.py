"""uaman_control: control laws behind one interface (no ROS)."""

from __future__ import annotations

from typing import Any

from uaman_control.law import Law, PaperLaw, clip
from uaman_control.registry import GAIN_LAWS, LAW_KEYS, LAWS, LawSpec
from uaman_control.tvlqr import TVLQR, TVLQRSMC
from uaman_sim.model import Model
from uaman_traj.reference import Reference

__all__ = ['GAIN_LAWS', 'LAWS', 'LAW_KEYS', 'Law', 'LawSpec', 'PaperLaw', 'TVLQR', 'TVLQRSMC', 'clip',
           'make_law']


def make_law(model: Model, reference: Reference | None = None, *, law: str,
             plant_integrator: str = 'euler', **params: Any) -> Law:
    """Build a law by name from plain parameters (config files, ROS parameters).

    ``reference`` is the reference the law will track (laws with gains
    precomputed along it need it). ``plant_integrator`` resolves the TVLQR
    option discretisation = 'auto' (euler -> 'euler', rk4 -> 'zoh').
    """
    spec = LAWS.get(law)
    if spec is None:
        raise ValueError(f'unknown law {law!r}; choose one of {list(LAWS)}')
    keys = set(spec.keys) | ({'cache'} if spec.gains else set())
    unknown = set(params) - keys
    if unknown:
        raise ValueError(f'law {law} has no parameters {sorted(unknown)}; it takes {sorted(keys)}')
    if not spec.gains:
        return spec.cls(model, **params)
    if reference is None:
        raise ValueError(f'law {law} computes its gains along the reference: pass one')
    if params.get('discretisation', 'auto') == 'auto':
        params['discretisation'] = 'zoh' if plant_integrator == 'rk4' else 'euler'
    return spec.cls(model, reference, **params)

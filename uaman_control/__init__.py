"""uaman_control: control laws behind one interface (no ROS)."""

from __future__ import annotations

from uaman_control.law import Law, PaperLaw, clip
from uaman_control.tvlqr import TVLQR, TVLQRSMC
from uaman_sim.model import Model
from uaman_traj.reference import Reference

__all__ = ['LAWS', 'LAW_KEYS', 'Law', 'PaperLaw', 'TVLQR', 'TVLQRSMC', 'clip', 'make_law']

LAWS = ('paper', 'tvlqr', 'tvlqr_smc')

_TVLQR_KEYS = ('q_weights', 'r_weight', 'beta', 'horizon_extension', 'discretisation',
               'integral_weight', 'torque_limit')
LAW_KEYS: dict[str, tuple[str, ...]] = {
    'paper': ('gamma', 'alpha', 'eta', 'torque_limit', 'boundary_layer'),
    'tvlqr': _TVLQR_KEYS,
    'tvlqr_smc': _TVLQR_KEYS + ('smc_eta', 'smc_boundary_layer'),
}
"""The parameters (config keys) each law takes."""


def make_law(model: Model, reference: Reference | None = None, *, law: str,
             plant_integrator: str = 'euler', **params) -> Law:
    """Build a law by name from plain parameters (config files, ROS parameters).

    ``reference`` is the reference the law will track (laws with gains
    precomputed along it need it). ``plant_integrator`` resolves the TVLQR
    option discretisation = 'auto' (euler -> 'euler', rk4 -> 'zoh').
    """
    if law in ('tvlqr', 'tvlqr_smc'):
        keys = set(LAW_KEYS[law]) | {'cache_dir'}
        unknown = set(params) - keys
        if unknown:
            raise ValueError(f'law {law} has no parameters {sorted(unknown)}; it takes {sorted(keys)}')
        if reference is None:
            raise ValueError(f'law {law} computes its gains along the reference: pass one')
        if params.get('discretisation', 'auto') == 'auto':
            params['discretisation'] = 'zoh' if plant_integrator == 'rk4' else 'euler'
        return (TVLQR if law == 'tvlqr' else TVLQRSMC)(model, reference, **params)
    if law == 'paper':
        keys = set(LAW_KEYS[law])
        unknown = set(params) - keys
        if unknown:
            raise ValueError(f'law paper has no parameters {sorted(unknown)}; it takes {sorted(keys)}')
        return PaperLaw(model, **params)
    raise ValueError(f'unknown law {law!r}; choose one of {list(LAWS)}')

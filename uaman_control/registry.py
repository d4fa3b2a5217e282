"""The one list of control laws: name, class, parameters, options, gains (no ROS).

Everything that names laws derives from LAWS: the parameter table's choices
and combination rules (uaman_config.params), the keys a config hands each law
(LAW_KEYS), which laws precompute gains along the reference (GAIN_LAWS).
"""

from __future__ import annotations

from dataclasses import dataclass

from uaman_control.law import PaperLaw
from uaman_control.tvlqr import TVLQR, TVLQRSMC

__all__ = ['GAIN_LAWS', 'LAWS', 'LAW_KEYS', 'LawSpec', 'laws_with_option']


@dataclass(frozen=True)
class LawSpec:
    """One control law.

    Args:
        name: the value of the ``law`` parameter.
        cls: the class that implements it (uaman_control.law.Law).
        keys: the config keys (controller section) it takes, in order.
        options: keys whose nonzero value only this law uses (0: off); another law refuses them.
        gains: its gains are computed along the whole reference before the run.
        summary: one line for parameter descriptions.
    """

    name: str
    cls: type
    keys: tuple[str, ...]
    options: tuple[str, ...] = ()
    gains: bool = False
    summary: str = ''


_TVLQR_KEYS = ('q_weights', 'r_weight', 'beta', 'horizon_extension', 'discretisation',
               'integral_weight', 'torque_limit')

LAWS: dict[str, LawSpec] = {s.name: s for s in (
    LawSpec('paper', PaperLaw, ('gamma', 'alpha', 'eta', 'torque_limit', 'boundary_layer'),
            options=('boundary_layer',), summary='the paper\'s discontinuous law (eqs. 4-15)'),
    LawSpec('tvlqr', TVLQR, _TVLQR_KEYS, options=('integral_weight',), gains=True,
            summary='time-varying LQR about the reference'),
    LawSpec('tvlqr_smc', TVLQRSMC, _TVLQR_KEYS + ('smc_eta', 'smc_boundary_layer'),
            options=('integral_weight', 'smc_boundary_layer'), gains=True,
            summary='TVLQR plus switching on s = K e'),
)}

LAW_KEYS: dict[str, tuple[str, ...]] = {name: s.keys for name, s in LAWS.items()}
"""The parameters (config keys) each law takes."""

GAIN_LAWS: tuple[str, ...] = tuple(name for name, s in LAWS.items() if s.gains)
"""Laws whose gains are computed along the whole reference before the run."""


def laws_with_option(key: str) -> tuple[str, ...]:
    """Return the laws that use a nonzero ``key`` (an option that is off at 0)."""
    return tuple(name for name, s in LAWS.items() if key in s.options)

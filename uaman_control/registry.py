"""The one list of control laws: name, class, batch form, keys and defaults, options, gains (no ROS).

Everything that names laws derives from LAWS: the parameter table's choices,
defaults and combination rules (uaman_config.params), the keys a config hands
each law (LAW_KEYS), which laws precompute gains along the reference
(GAIN_LAWS) and which key changes keep them (``gains_reusable``), and the
batch form a batch of runs steps (``LawSpec.batch``). Adding a law is its
module and one entry here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from uaman_control.batch import BatchPaperLaw, BatchTVLQR
from uaman_control.law import Law, PaperLaw
from uaman_control.tvlqr import TVLQR, TVLQRSMC
from uaman_sim.model import Model
from uaman_traj.reference import Reference

__all__ = ['DEFAULT_LAW', 'GAIN_LAWS', 'LAWS', 'LAW_DEFAULTS', 'LAW_KEYS', 'LawSpec', 'gains_reusable',
           'laws_with_option', 'make_law']


@dataclass(frozen=True)
class LawSpec:
    """One control law in both forms.

    Args:
        name: the value of the ``law`` parameter.
        cls: the single-run law (uaman_control.law.Law), built from the keys (and the
            reference where it has gains).
        batch: its form for N runs (uaman_control.batch), built by ``batch.of(laws, n=..., group=...,
            plant_model=...)`` from one single-run law per controller model of the batch.
        defaults: the config keys (controller section) it takes, in order, with their defaults.
        options: keys whose nonzero value only this law uses (0: off); another law refuses them.
        gain_keys: the keys its gains depend on besides the reference's; empty: no gains
            (a law with gains computes them along the whole reference before the run).
        summary: one line for parameter descriptions.
    """

    name: str
    cls: type
    batch: type
    defaults: dict[str, Any] = field(default_factory=dict)
    options: tuple[str, ...] = ()
    gain_keys: tuple[str, ...] = ()
    summary: str = ''

    @property
    def keys(self) -> tuple[str, ...]:
        """The config keys the law takes, in order."""
        return tuple(self.defaults)

    @property
    def gains(self) -> bool:
        """True when its gains are computed along the whole reference before the run."""
        return bool(self.gain_keys)


_TVLQR_GAINS = {'q_weights': [1.0, 1.0, 0.01, 0.01], 'r_weight': 100.0, 'beta': 0.0,
                'horizon_extension': 5.0, 'discretisation': 'auto', 'integral_weight': 0.0}

LAWS: dict[str, LawSpec] = {s.name: s for s in (
    LawSpec('paper', PaperLaw, BatchPaperLaw,
            {'gamma': 30.0, 'alpha': 15.0, 'eta': 1.0, 'torque_limit': 0.0, 'boundary_layer': 0.0},
            options=('boundary_layer',), summary='the paper\'s discontinuous law (eqs. 4-15)'),
    LawSpec('tvlqr', TVLQR, BatchTVLQR, _TVLQR_GAINS | {'torque_limit': 0.0},
            options=('integral_weight',), gain_keys=tuple(_TVLQR_GAINS),
            summary='time-varying LQR about the reference'),
    LawSpec('tvlqr_smc', TVLQRSMC, BatchTVLQR,
            _TVLQR_GAINS | {'torque_limit': 0.0, 'smc_eta': 0.1, 'smc_boundary_layer': 0.0},
            options=('integral_weight', 'smc_boundary_layer'), gain_keys=tuple(_TVLQR_GAINS),
            summary='TVLQR plus switching on s = K e'),
)}

DEFAULT_LAW = 'paper'
"""The law of a config that names none."""

LAW_KEYS: dict[str, tuple[str, ...]] = {name: s.keys for name, s in LAWS.items()}
"""The parameters (config keys) each law takes."""

LAW_DEFAULTS: dict[str, Any] = {k: v for s in LAWS.values() for k, v in s.defaults.items()}
"""The default of every law key (a key shared by several laws has one default)."""

assert all(LAW_DEFAULTS[k] == v for s in LAWS.values() for k, v in s.defaults.items()), \
    'a key shared by several laws has one default'

GAIN_LAWS: tuple[str, ...] = tuple(name for name, s in LAWS.items() if s.gains)
"""Laws whose gains are computed along the whole reference before the run."""


def laws_with_option(key: str) -> tuple[str, ...]:
    """Return the laws that use a nonzero ``key`` (an option that is off at 0)."""
    return tuple(name for name, s in LAWS.items() if key in s.options)


def gains_reusable(old: dict[str, Any], new: dict[str, Any]) -> bool:
    """Tell whether the gains of the law of values ``old`` serve the law of values ``new``.

    Both laws have gains, along the same keys, and those keys' values are equal (the
    reference's keys are the caller's to compare).
    """
    a, b = LAWS.get(old['law']), LAWS.get(new['law'])
    return (a is not None and b is not None and a.gains and a.gain_keys == b.gain_keys
            and all(old[k] == new[k] for k in a.gain_keys))


def make_law(model: Model, reference: Reference | None = None, *, law: str,
             plant_integrator: str = 'euler', **params: Any) -> Law:
    """Build a law by name from plain parameters (config files, ROS parameters).

    A key not given takes its default (LAWS); the law's ``name`` is set to ``law``.
    ``reference`` is the reference the law will track (laws with gains precomputed along
    it need it). ``plant_integrator`` resolves the TVLQR option discretisation = 'auto'
    (euler -> 'euler', rk4 -> 'zoh').
    """
    spec = LAWS.get(law)
    if spec is None:
        raise ValueError(f'unknown law {law!r}; choose one of {list(LAWS)}')
    keys = set(spec.keys) | ({'cache'} if spec.gains else set())
    unknown = set(params) - keys
    if unknown:
        raise ValueError(f'law {law} has no parameters {sorted(unknown)}; it takes {sorted(keys)}')
    params = spec.defaults | params
    if not spec.gains:
        built = spec.cls(model, **params)
    elif reference is None:
        raise ValueError(f'law {law} computes its gains along the reference: pass one')
    else:
        if params['discretisation'] == 'auto':
            params['discretisation'] = 'zoh' if plant_integrator == 'rk4' else 'euler'
        built = spec.cls(model, reference, **params)
    built.name = law
    return built

"""uaman_control: control laws behind one interface (no ROS)."""

from __future__ import annotations

from uaman_control.law import Law, PaperLaw, clip
from uaman_sim.model import Model
from uaman_traj.reference import Reference

__all__ = ['LAWS', 'Law', 'PaperLaw', 'clip', 'make_law']

LAWS = ('paper',)


def make_law(model: Model, reference: Reference | None = None, *, law: str, **params) -> Law:
    """Build a law by name from plain parameters (config files, ROS parameters).

    ``reference`` is the reference the law will track (laws with gains
    precomputed along it need it).
    """
    if law == 'paper':
        keys = {'gamma', 'alpha', 'eta', 'torque_limit', 'boundary_layer'}
        unknown = set(params) - keys
        if unknown:
            raise ValueError(f'law paper has no parameters {sorted(unknown)}; it takes {sorted(keys)}')
        return PaperLaw(model, **params)
    raise ValueError(f'unknown law {law!r}; choose one of {list(LAWS)}')

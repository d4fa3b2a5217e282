"""The offline closed loop: plant, reference and law stepped exactly as the nodes do.

Per control step k: read the plant's state x_k, look up reference sample k,
compute u_k = law(k, x_k, r_k), step the plant with u_k held for dt.
Optionally (off by default) a Sensor measures x_k for the law and an
Actuator delays and saturates u_k (uaman_sim.imperfections).
"""

from __future__ import annotations

import math

import numpy as np

from uaman_control.law import Law
from uaman_sim.imperfections import Actuator, Sensor
from uaman_sim.plant import Plant
from uaman_sim.rig import Rig
from uaman_config.config import Config
from uaman_sim.metrics import DIVERGENCE_ERROR, DivergenceRule
from uaman_sim.trace import Trace
from uaman_traj.reference import Reference

__all__ = ['DIVERGENCE_ERROR', 'closed_loop', 'simulate']


def closed_loop(plant: Plant, reference: Reference, law: Law, *, steps: int,
                label: str = 'run', bound: float = DIVERGENCE_ERROR,
                sensor: Sensor | None = None, actuator: Actuator | None = None) -> Trace:
    """Run ``steps`` control steps; stops early and says so when the run diverges.

    With a ``sensor`` the law sees sensor.measure(x_k) instead of x_k; with an
    ``actuator`` the plant receives actuator.apply(u_k). The trace records
    the exact state, the applied torque and the divergence rule (|error| >
    ``bound`` rad) on the exact state.
    """
    rig = Rig(plant, sensor=sensor, actuator=actuator)  # what the plant node steps
    xs: list = []
    rs: list = []
    us: list = []
    sw: list = []
    rule = DivergenceRule(bound)
    reason = ''
    for k in range(steps + 1):
        x = rig.state
        r = reference.sample(k)
        reason = rule.sample(x, r)
        xs.append(x)
        rs.append(r[:6])
        if not reason and k < steps:
            u = law.torque(k, rig.measured, r)
            reason = rule.torque(u)
        if reason or k == steps:  # the last sample applies no torque
            us.append(math.nan)
            sw.append(math.nan)
            break
        us.append(rig.step(u))
        sw.append(law.switch_torque)
    t = np.arange(len(xs)) * plant.dt
    return Trace(t=t, x=np.array(xs), r=np.array(rs), u=np.array(us), switch=np.array(sw),
                 diverged=bool(reason), divergence_time=float(t[-1]) if reason else None,
                 divergence_reason=reason, label=label)


def simulate(cfg: Config, *, duration: float | None = None, label: str | None = None) -> Trace:
    """Offline run of a config: the same plant, reference and law as the nodes."""
    duration = cfg.run['duration'] if duration is None else duration
    if duration > cfg.run['duration']:
        # the reference (and a gain law's horizon) covers the run, as in ``uaman run``
        cfg = cfg.with_overrides('run', duration=duration)
    plant = cfg.make_plant()
    reference = cfg.make_reference()
    law = cfg.make_law(reference)
    steps = int(round(duration / plant.dt))
    return closed_loop(plant, reference, law, steps=steps,
                       label=label or f"{cfg.controller['law']} ({cfg.plant['integrator']})",
                       bound=cfg.run['divergence_bound'], sensor=cfg.make_sensor(),
                       actuator=cfg.make_actuator())

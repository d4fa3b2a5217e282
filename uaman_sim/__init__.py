"""uaman_sim: plant models, integrators and the simulated plant (no ROS)."""

from uaman_sim.model import (ACROBOT_DEFAULT, ACROBOT_PRINTED, PLANAR_DEFAULT, Acrobot,
                             Model, PhysicalParams, Planar, UnphysicalModelError,
                             make_model)
from uaman_sim.plant import Plant

__all__ = ['ACROBOT_DEFAULT', 'ACROBOT_PRINTED', 'PLANAR_DEFAULT', 'Acrobot', 'Model',
           'PhysicalParams', 'Planar', 'Plant', 'UnphysicalModelError', 'make_model']

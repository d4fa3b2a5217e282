"""uaman_traj: feasible references sampled on the control grid (no ROS)."""

from uaman_traj.acrobot_orbit import acrobot_orbit, u_bar, zero_dynamics_accel
from uaman_traj.build import KINDS, make_reference
from uaman_traj.reference import Reference, feedforward, unactuated_residual
from uaman_traj.transfer import TABLE1, Transfer, TransferPlan, plan_transfer, transfer_sequence

__all__ = ['KINDS', 'make_reference', 'TABLE1', 'Reference', 'Transfer', 'TransferPlan',
           'acrobot_orbit', 'feedforward',
           'plan_transfer', 'transfer_sequence', 'u_bar', 'unactuated_residual',
           'zero_dynamics_accel']

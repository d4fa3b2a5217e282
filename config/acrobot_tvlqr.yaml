# Beyond the paper (spec section 4): a time-varying LQR about the Acrobot's
# inverted periodic motion, from the paper's drift (0.2, 0.4) rad, explicit
# Euler at 1 ms. Q = diag(1, 1, 0.01, 0.01) dt, R = 100 dt, decay rate 2 1/s.
# Both errors stay below 0.01 rad from about 1.87 s on (peak torque 3.34 N m),
# but only after a transient of up to 1.8 / 4.0 rad along the nearly
# uncontrollable virtual-constraint mode: the run needs a divergence bound
# above the simulator's default 1 rad (run.divergence_bound).
/**:
  ros__parameters:
    model: acrobot
    dt: 0.001
    duration: 10.0            # s: the run's length, read by every node
    # shared: the trajectory node streams this reference, the controller's tvlqr
    # computes its gains along its own copy of it for the plant's integrator
    integrator: euler
    kind: acrobot_orbit
    q1_0: 0.3
plant:
  ros__parameters:
    friction: [0.0, 0.0]
    # q_r(0) = (0.3, pi - 0.6) plus the paper's drift (0.2, 0.4) rad
    initial_position: [0.5, 2.941592653589793]
    initial_velocity: [0.0, 0.0]
controller:
  ros__parameters:
    law: tvlqr
    q_weights: [1.0, 1.0, 0.01, 0.01]   # Q = diag(q_weights) dt
    r_weight: 100.0                     # R = r_weight dt
    beta: 2.0                           # 1/s
    horizon_extension: 5.0              # s past the reference's end
    discretisation: auto                # euler plant -> I + dt A
run:
  ros__parameters:
    divergence_bound: 10.0              # rad; the transient passes 1 rad

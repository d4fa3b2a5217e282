# Beyond the paper (spec section 4): a time-varying LQR on the class-II arm
# without friction, T1 on [0, 5] s then T2 on [5, 10] s (alphas solved by
# shooting), drift (0.1, 0.1) rad, explicit Euler at 1 ms.
# Q = diag(100, 100, 1, 1) dt, R = dt, no prescribed decay (beta = 0: at rest
# the linearisation loses controllability, so exp(beta dt) scaling would make
# the Riccati recursion diverge). It tracks, slowly: below 0.01 rad by 6.4 s.
# The horizon is short on purpose: held at rest, the uncontrollable modes
# make the Riccati cost grow, and an extension of 3 s or more past the
# reference's end raises the gains before 10 s (settling then only at 9.1 s).
/**:
  ros__parameters:
    model: planar
    dt: 0.001
    duration: 10.0            # s: the run's length, read by every node
    # shared: the trajectory node streams this reference, the controller's tvlqr
    # computes its gains along its own copy of it for the plant's integrator
    integrator: euler
    kind: transfers
    waypoints: [-0.5235987755982988, 0.5235987755982988, 0.0, 0.0, 0.0, 1.5707963267948966]
    times: [0.0, 5.0, 10.0]
plant:
  ros__parameters:
    friction: [0.0, 0.0]
    initial_position: [-0.42359877559829884, 0.6235987755982988]
    initial_velocity: [0.0, 0.0]
controller:
  ros__parameters:
    law: tvlqr
    q_weights: [100.0, 100.0, 1.0, 1.0]
    r_weight: 1.0
    beta: 0.0
    horizon_extension: 1.0
    discretisation: auto

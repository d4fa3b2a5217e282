# Beyond the paper (spec section 4): the class-II study with the paper's
# viscous friction 0.005 on both joints, in the plant only (unknown to the
# controller). The friction on the unactuated joint is an unmatched
# disturbance: no law tracks both joints to small errors. This robust TVLQR
# tuning, Q = diag(11.1, 100, 100, 100) dt, R = dt, keeps the errors bounded
# (tenths of a radian), it does NOT track. With the printed profile of eq. 38:
# max |e| over [0.5, 10] s 0.554 / 0.279 rad, peak torque 1.65 N m (the spec's
# target 0.62 / 0.26 rad and 1.9 N m is missed on q_u; a strict xfail in
# test/test_tvlqr.py says so).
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
    friction: [0.005, 0.005]  # N m s/rad, unknown to the controller
    initial_position: [-0.42359877559829884, 0.6235987755982988]
    initial_velocity: [0.0, 0.0]
controller:
  ros__parameters:
    law: tvlqr
    q_weights: [11.1, 100.0, 100.0, 100.0]
    r_weight: 1.0
    beta: 0.0
    horizon_extension: 1.0
    discretisation: auto

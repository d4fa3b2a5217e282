# The paper's class-II study (section 5): the discontinuous law on the planar
# arm (eq. 37) with viscous friction 0.005 on both joints in the plant only,
# tracking T1 on [0, 5] s then T2 on [5, 10] s with the alphas of Table 1 exactly as
# printed (not solved): q_u then misses its goals at rest (end residuals
# -3.2e-3 rad, 6.6e-3 rad/s after T1; 1.46e-2 rad, 1.40e-2 rad/s after T2), and T2 starts
# from its own waypoint (0, 0), as the paper ran them.
/**:
  ros__parameters:
    model: planar
    dt: 0.001
plant:
  ros__parameters:
    integrator: euler
    friction: [0.005, 0.005]  # N m s/rad, unknown to the controller
    # q_r(0) = (-pi/6, pi/6) plus a drift of (0.1, 0.1) rad: the paper gives
    # no class-II drift, uaman uses this one
    initial_position: [-0.42359877559829884, 0.6235987755982988]
    initial_velocity: [0.0, 0.0]
trajectory:
  ros__parameters:
    kind: transfers
    waypoints: [-0.5235987755982988, 0.5235987755982988, 0.0, 0.0, 0.0, 1.5707963267948966]
    times: [0.0, 5.0, 10.0]
    alphas: [-0.3189, -0.3775, -0.6204, 0.9552]  # Table 1, T1 then T2
controller:
  ros__parameters:
    law: paper
    gamma: 7.0
    alpha: 25.0
    eta: 1.0                  # the paper gives no eta; uaman uses 1
run:
  ros__parameters:
    duration: 10.0

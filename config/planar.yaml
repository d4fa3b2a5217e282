# The paper's class-II study (section 5): the discontinuous law on the planar
# arm (eq. 37) with viscous friction 0.005 on both joints in the plant only,
# tracking T1 on [0, 5] s then T2 on [5, 10] s (alphas solved by shooting).
/**:
  ros__parameters:
    model: planar
    dt: 0.001
    duration: 10.0            # s: the run's length, read by every node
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
controller:
  ros__parameters:
    law: paper
    gamma: 7.0
    alpha: 25.0
    eta: 1.0                  # the paper gives no eta; uaman uses 1

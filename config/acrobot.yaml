# The paper's Acrobot study (section 5): the discontinuous law (eqs. 4-15)
# tracking the inverted periodic motion, explicit Euler at 1 ms, 10 s.
# A ROS 2 parameter file: `uaman simulate config/acrobot.yaml --out DIR`
# offline, or `--ros-args --params-file config/acrobot.yaml` for the nodes.
/**:
  ros__parameters:
    model: acrobot            # eq. 31, default parameters: eq. 32 with a3 = 0.00338
    dt: 0.001                 # s
    duration: 10.0            # s: the run's length, read by every node
plant:
  ros__parameters:
    integrator: euler
    friction: [0.0, 0.0]
    # q_r(0) = (0.3, pi - 0.6) plus the paper's drift (0.2, 0.4) rad
    initial_position: [0.5, 2.941592653589793]
    initial_velocity: [0.0, 0.0]
trajectory:
  ros__parameters:
    kind: acrobot_orbit
    q1_0: 0.3
controller:
  ros__parameters:
    law: paper
    gamma: 30.0
    alpha: 15.0
    eta: 1.0                  # the paper gives no eta; uaman uses 1

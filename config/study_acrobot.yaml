# `uaman study config/study_acrobot.yaml --out DIR`: an offline robustness
# study of the Acrobot laws (not a ROS parameter file). Every case starts from
# the base config (TVLQR tuning of spec section 4, Euler 1 ms, drift
# (0.2, 0.4) rad, divergence bound 10 rad) and changes the law and/or the
# scenario. Converged: not diverged and max |e| < threshold over the last
# window of the run.
base: acrobot_tvlqr.yaml
duration: 10.0            # s
after: 2.0                # s, start of the late-error window
convergence:
  threshold: 0.01         # rad
  window: 1.0             # s
laws:
  paper: {law: paper, gamma: 30.0, alpha: 15.0, eta: 1.0}
  tvlqr: {law: tvlqr}
  tvlqr_smc: {law: tvlqr_smc, smc_eta: 0.05, smc_boundary_layer: 0.01}
scenarios:
  nominal: {}
  drift 0.05/0.1: {drift: [0.05, 0.1]}
  drift 0.3/0.6: {drift: [0.3, 0.6]}
  noise 1 mrad: {plant: {position_noise_std: 0.001, velocity_filter: 50.0, noise_seed: 1}}
  delay 1 step: {plant: {delay_steps: 1}}
  delay 5 steps: {plant: {delay_steps: 5}}
  torque limit 2 N m: {plant: {actuator_torque_limit: 2.0}}
  friction 0.005: {plant: {friction: [0.005, 0.005]}}
  # robustness as a probability (uaman_studies.robustness): 30 samples per law, each with its
  # own controller model error (a1 and a2 uniform within +-5 %, as the vertices below) and
  # actuator delay of 0-2 steps; the study reports the success rate with its 95 % Wilson
  # interval. Each sample's own TVLQR gains cost about 3 s of one core.
  drawn a1/a2 +-5 %, delay 0-2:
    samples: 30
    seed: 1
    draw:
      model_error: {uniform: 0.05, parameters: [1, 2]}
      delay_steps: {integers: [0, 2]}
model_error_vertices:
  # a1 and a2 (their difference sets the zero dynamics) +-2 % and +-5 %: 4 + 4 vertices
  - {parameters: [1, 2], size: 0.02, n_params: 5}
  - {parameters: [1, 2], size: 0.05, n_params: 5}
basin:
  direction: [1.0, 2.0]   # initial error c (1, 2) rad: the paper's drift is c = 0.2
  max: 0.6
  tolerance: 0.01
  duration: 6.0

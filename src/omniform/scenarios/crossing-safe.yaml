# crossing with the inter-robot safety filter (control barrier functions) on.
name: crossing-safe
description: >-
  crossing with the inter-robot safety filter on: the followers swap sides and keep 0.2 m apart.
duration: 12.0          # s
dt: 0.01                # T_c, s
trials: 15
seed: 0
leader:
  initial_pose: [0.0, 0.0, 0.0]
  segments:
    - {until: 12.0, v: 0.3, omega: pi/8}     # an arc keeps the ranges observable
followers:
  d: [0.1]                                   # m, both followers
  # follower 1 starts right-behind and far, follower 2 left-behind and near; they swap
  s0: [[0.45, 4.0, 0.0], [0.3, 2.3, 0.0]]
  s_des: [[0.3, 3*pi/4], [0.45, 5*pi/4]]
controller:
  kind: paper
  k: [[1.0, 1.0]]                            # a slow change of formation, 1/s
  v_max: null
  omega_max: null
  safety_distance: 0.2                       # m, between markers and the leader's centre
  safety_rate: 2.0                           # alpha, 1/s
  safety_margin: 0.03                        # m, for the error of the estimated positions
estimator:
  initial_range_scale: 1.0                   # the ranges are known at the start
  P0_diag: [[1.0e-4, 1.1e-4, 1.1e-4]]
  Q_diag: [[3.0e-5, 0.9187e-4, 0.9187e-4]]
  R_diag: [[0.9187e-4, 0.9187e-4]]           # rad^2
  process_noise_convention: per-step
sensor:
  kind: angles
  sigma: [sqrt(0.9187e-4/2), sqrt(0.9187e-4), sqrt(0.9187e-4/2)]
truth:
  process_noise: false

# A formation change whose paths cross: the two followers of paper-sim swap sides behind a
# leader driving an arc, follower 1 moving in and follower 2 out. With the paper's controller
# their markers pass closer than the safety distance; crossing-safe is the same run with the
# inter-robot safety filter on.
name: crossing
description: >-
  Two followers swap sides behind the leader; the paper's controller brings them closer than
  the safety distance (compare crossing-safe).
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
  safety_distance: null                      # m; crossing-safe sets 0.2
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

# paper-sim (Sec. V-A) with each follower's marker on its axle (d = 0), where the paper's static
# feedback is singular (det H = d/rho): the dynamic extension of ref. [23] holds the formation.
name: paper-sim-d0
description: >-
  paper-sim with the markers on the axles (d = 0), controlled by dynamic extension.
duration: 40.0          # s; Fig. 4 spans about 40 s
dt: 0.01                # T_c, s
trials: 15              # Monte Carlo runs for the NEES test
seed: 0
leader:
  initial_pose: [0.0, 0.0, 0.0]
  # omega_L = 0 on [0,6], (14,20], (28,34); pi/8 rad/s otherwise; v_L = 0.3 m/s throughout.
  segments:
    - {until: 6.0,  v: 0.3, omega: 0.0}
    - {until: 14.0, v: 0.3, omega: pi/8}
    - {until: 20.0, v: 0.3, omega: 0.0}
    - {until: 28.0, v: 0.3, omega: pi/8}
    - {until: 34.0, v: 0.3, omega: 0.0}
    - {until: 40.0, v: 0.3, omega: pi/8}
followers:
  d: [0.0]                                   # m: marker on the axle
  s0: [[0.261, 2.183, 1.047], [0.368, 4.399, 0.524]]
  s_des: [[0.3, 3*pi/4], [0.3, 5*pi/4]]
controller:
  kind: dynamic-extension
  k: [[6.0, 6.0]]                            # double pole at -6 1/s per output
  v_max: null
  omega_max: null
  extension:
    v_min: 0.05                              # m/s: |v_F| floor in the decoupling matrix
    initial_speed: null                      # v_F(0) = v_L(0)
estimator:
  initial_range_scale: 1.5                   # 50 % error on the unknown ranges
  P0_diag: [[1.0e-2, 1.1e-2, 1.1e-2]]
  Q_diag: [[3.0e-5, 0.9187e-4, 0.9187e-4]]
  R_diag: [[0.9187e-4, 0.9187e-4]]           # rad^2
  process_noise_convention: per-step
sensor:
  kind: angles
  # std of (xi, psi, eta): psi carries R's variance; xi and eta share beta's, which is their sum.
  sigma: [sqrt(0.9187e-4/2), sqrt(0.9187e-4), sqrt(0.9187e-4/2)]
truth:
  process_noise: false                       # the paper injects noise into the measurements only

# A vision-in-the-loop reconstruction of the experiment of Sec. V-B (Figs. 5-7) of
# Mariottini et al., IEEE T-RO 25(6), 2009.
#
# Given by the paper: one follower, d = 0.2 m, T_c = 0.1 s, k1 = k2 = 0.5, s(0) = s_hat(0|-1),
# s_r_des, P(0|-1), Q, R, 320x240 panoramic images and the two principal points.
# Reconstructed (not given by the paper): the leader's input. Fig. 7 shows an arc for about
# t in [20, 55] s and a straight tract for t in (55, 70] s; we take v_L = 0.1 m/s throughout,
# omega_L = 0.1 rad/s on the arc and a straight start on [0, 20] s. The mirror and focal
# parameters below are also ours; the estimator never sees them (the detector knows only the
# principal points).
name: paper-experiment
description: >-
  One follower seen through rendered panoramic images and HSV blob detection (Sec. V-B).
duration: 70.0
dt: 0.1
trials: 1
seed: 0
figure_set: fig6-7
leader:
  initial_pose: [0.0, 0.0, 0.0]
  segments:
    - {until: 20.0, v: 0.1, omega: 0.0}
    - {until: 55.0, v: 0.1, omega: 0.1}
    - {until: 70.0, v: 0.1, omega: 0.0}
followers:
  d: [0.2]
  s0: [[0.75, 5*pi/4, 0.0]]
  s_des: [[0.5, 5*pi/4]]
controller:
  k: [[0.5, 0.5]]
estimator:
  initial_range_scale: 1.0          # s_hat(0|-1) = s(0)
  P0_diag: [[1.0e-2, 1.0e-2, 1.0e-2]]
  Q_diag: [[3.0e-5, 9.0e-5, 9.0e-5]]
  R_diag: [[9.1e-5, 9.1e-5]]
  process_noise_convention: per-step
sensor:
  kind: vision
  sigma: [0.0, 0.0, 0.0]            # no noise beyond the images'
  vision:
    # square pixels (fx = fy): only then is the azimuth about the principal point that of the
    # 3-D point; fx != fy biases bearings by about (fx - fy)/(2 f) sin(2 alpha) rad.
    leader_camera: {xi: 0.85, fx: 70.0, fy: 70.0, principal_point: [159.48, 123.70]}
    follower_camera: {xi: 0.95, fx: 62.0, fy: 62.0, principal_point: [172.89, 126.53]}
    render: {noise_sigma: 6.0, blur_sigma: 0.6, brightness_jitter: 0.05, gradient: 0.15}
    hue_tolerance: 14.0
    body_shape: cylinder
    snapshot_times: [0.0, 20.0, 40.0, 60.0]
truth:
  process_noise: false

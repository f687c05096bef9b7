name: similar-3rpr
description: >-
  A 3-RPR whose platform is similar to its base (ratio 1/2, same orientation): an analytic design.
  The DKP polynomial factors as 9 t^2 + 1 (no real root) times a quartic that is a quadratic in
  tan^2(theta/2); the platform is homothetic to the base at theta = 0 and theta = pi, where every
  leg line passes through the centre of similitude (singular orientations). No cusps; four
  assembly modes meet at isolated points of each section. Our own numbers, chosen to illustrate the
  class of similar base and platform (Wenger and Chablat, arXiv:0909.0442, case iv).
provenance: illustrative (our own numbers; the class of similar triangular base and platform)
legs:
  - {type: RPR, pivot: [0, 0]}
  - {type: RPR, pivot: [4, 0]}
  - {type: RPR, pivot: [1, 3]}
platform:
  - [0, 0]
  - [2, 0]
  - [0.5, 1.5]
examples:
  rho: [1, 1.5, 2]
  rho1: 1
rho1_range: [0.2, 8]

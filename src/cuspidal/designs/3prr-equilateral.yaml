name: 3prr-equilateral
description: >-
  A 3-PRR whose three sliders run along the sides of an equilateral triangle of side 4 (guides at
  0, 120 and 240 degrees), equal links (1) and an equilateral platform of side 1. The architecture
  is the classic 3-PRR with guides on the sides of an equilateral triangle (Bonev, Zlatanov and
  Gosselin, "Singularity analysis of 3-DOF planar parallel mechanisms via screw theory",
  J. Mech. Des. 125(3), 2003); the dimensions are ours, sqrt(3) rounded to 1.732. Inputs are
  the sliders' positions along the guides.
provenance: classic architecture (3-PRR with guides on an equilateral triangle, Bonev et al. 2003); our dimensions, rounded
legs:
  - {type: PRR, origin: [0, 0], direction: [1, 0], link: 1}
  - {type: PRR, origin: [4, 0], direction: [-1, 1.732], link: 1}
  - {type: PRR, origin: [2, 3.464], direction: [-1, -1.732], link: 1}
platform:
  - [0, 0]
  - [1, 0]
  - [0.5, 0.866]
examples:
  rho: [1.6, 2.40020499, 1.95738867]
  rho1: 2
rho1_range: [0.2, 3.8]

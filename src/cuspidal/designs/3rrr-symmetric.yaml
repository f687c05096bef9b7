name: 3rrr-symmetric
description: >-
  A symmetric 3-RRR: actuated cranks at the vertices of an equilateral base (circumradius 1),
  equal cranks and links (0.6), an equilateral platform (circumradius 0.3). The architecture is
  the classic symmetric 3-RRR of Gosselin and Angeles ("The optimum kinematic design of a planar
  three-degree-of-freedom parallel manipulator", J. Mech. Trans. Autom. Des. 110(1), 1988) and of
  Bonev, Zlatanov and Gosselin ("Singularity analysis of 3-DOF planar parallel mechanisms via
  screw theory", J. Mech. Des. 125(3), 2003); the dimensions are ours, the equilateral triangles'
  coordinates rounded to four decimals. Inputs are the cranks' angles (radians).
provenance: classic architecture (symmetric 3-RRR, Gosselin and Angeles 1988); our dimensions, rounded
legs:
  - {type: RRR, pivot: [0, 1], crank: 0.6, link: 0.6}
  - {type: RRR, pivot: [-0.866, -0.5], crank: 0.6, link: 0.6}
  - {type: RRR, pivot: [0.866, -0.5], crank: 0.6, link: 0.6}
platform:
  - [0, 0.3]
  - [-0.2598, -0.15]
  - [0.2598, -0.15]
examples:
  rho: [-0.5961, 1.349, -2.7605]
  rho1: -2.5
rho1_range: [-3.1, 3.1]

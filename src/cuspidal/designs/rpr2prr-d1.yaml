name: rpr2prr-d1
description: >-
  An RPR-2-PRR: leg 1 is an RPR pivoting at the origin, legs 2 and 3 are PRR legs whose sliders
  share one guide, the x-axis. A reconstruction of the kind of manipulator the lost paper studies,
  not its numbers.
provenance: reconstruction (not the paper's dimensions)
legs:
  - {type: RPR, pivot: [0, 0]}
  - {type: PRR, origin: [0, 0], direction: [1, 0], link: 1.5}
  - {type: PRR, origin: [0, 0], direction: [1, 0], link: 1.5}
platform:
  - [0, 0]
  - [-1, 0.5]
  - [1, 0.5]
examples:
  rho: [1, -0.5, 1.5]
  rho1: 1
rho1_range: [0.05, 4]

name: rpr2prr-family
description: >-
  A one-parameter family of RPR-2-PRR designs through rpr2prr-d1: the two PRR links have the
  common length `link`, every other dimension as in rpr2prr-d1 (link = 1.5 is rpr2prr-d1).
  A reconstruction, not the paper's family.
provenance: reconstruction (1-D family through rpr2prr-d1, parameter = PRR link length)
parameter: {name: link, value: 1.5, range: [0.6, 3.0]}
legs:
  - {type: RPR, pivot: [0, 0]}
  - {type: PRR, origin: [0, 0], direction: [1, 0], link: link}
  - {type: PRR, origin: [0, 0], direction: [1, 0], link: link}
platform:
  - [0, 0]
  - [-1, 0.5]
  - [1, 0.5]
examples:
  rho: [1, -0.5, 1.5]
  rho1: 1
rho1_range: [0.05, 4]

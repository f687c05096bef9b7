name: ipc-3rpr
description: >-
  The 3-RPR of Innocenti and Parenti-Castelli used across the cusp literature. The geometry is
  recalled from that literature, not taken from the lost paper.
provenance: recalled geometry (Innocenti and Parenti-Castelli 3-RPR)
legs:
  - {type: RPR, pivot: [0, 0]}
  - {type: RPR, pivot: [15.91, 0]}
  - {type: RPR, pivot: [0, 10]}
platform:
  - [0, 0]
  - [17.04, 0]
  - [13.23637, 16.09671]
examples:
  rho: [14.98, 15.38, 12]
  rho1: 17
rho1_range: [1, 40]

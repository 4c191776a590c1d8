# A tower of 7 interlocking SL blocks.
#
# What it shows: SL blocks that interlock.  Each block is turned 180 degrees
# about z from the one below and sits one cube (0.03 m) higher, so its bottom
# layer drops into the empty column and the step of the block under it; every
# block rests on the two blocks below it (support edges from both) and the
# tower stays in a 0.09 x 0.09 m footprint.  The spec order is bottom-up and is
# stable in every prefix.
#
# Positions are the block frames' origins (bounding-box centres) in the place
# frame, in metres; the SL block's bounding box is 0.09 x 0.06 x 0.06 m.
name: sl_tower
blocks:
  - {id: s0, type: sl, position: [0.0, -0.015, 0.03], rotation: [0, 0, 0]}
  - {id: s1, type: sl, position: [0.0, 0.015, 0.06], rotation: [0, 0, 180]}
  - {id: s2, type: sl, position: [0.0, -0.015, 0.09], rotation: [0, 0, 0]}
  - {id: s3, type: sl, position: [0.0, 0.015, 0.12], rotation: [0, 0, 180]}
  - {id: s4, type: sl, position: [0.0, -0.015, 0.15], rotation: [0, 0, 0]}
  - {id: s5, type: sl, position: [0.0, 0.015, 0.18], rotation: [0, 0, 180]}
  - {id: s6, type: sl, position: [0.0, -0.015, 0.21], rotation: [0, 0, 0]}

# Rectangular bricks and SL blocks together: a three-block SL tower on a
# plinth of two bricks, capped with a brick.
#
# What it shows: block types that mix (the SL blocks' 0.03 m grid does not
# match the bricks' sizes: contacts are found from the exact geometry, not
# from a grid), SL blocks resting on bricks and a brick resting on an SL
# block, and a per-block `approach:` direction: the second plinth brick slides
# in along -y against the first for its last 10 cm instead of coming straight
# down.  The plinth is 0.10 x 0.10 x 0.05 m; the SL tower stands on it in a
# 0.09 x 0.09 m footprint.
name: mixed_plinth
blocks:
  - {id: plinth_a, type: rect, position: [0.0, -0.025, 0.025]}
  - id: plinth_b
    type: rect
    position: [0.0, 0.025, 0.025]
    approach: [0, -1, 0]         # unit direction of the last stretch, place frame
  - {id: sl_0, type: sl, position: [0.0, -0.015, 0.08], rotation: [0, 0, 0]}
  - {id: sl_1, type: sl, position: [0.0, 0.015, 0.11], rotation: [0, 0, 180]}
  - {id: sl_2, type: sl, position: [0.0, -0.015, 0.14], rotation: [0, 0, 0]}
  - {id: cap, type: rect, position: [0.0, -0.0225, 0.195], rotation: [0, 0, 0]}

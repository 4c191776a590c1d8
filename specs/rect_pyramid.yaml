# A pyramid of rectangular bricks: courses of 4, 3, 2 and 1, 10 blocks.
#
# What it shows: each brick above the first course bridges the joint between
# two bricks below it, so it has two support edges; the construction order
# must finish both supporters before the brick that spans them.  Bricks are
# turned 90 degrees about z so the pyramid runs along the place frame's y axis.
name: rect_pyramid
blocks:
  # course 1 (z = 0.025)
  - {id: p1_0, type: rect, position: [0.0, -0.150, 0.025], rotation: [0, 0, 90]}
  - {id: p1_1, type: rect, position: [0.0, -0.050, 0.025], rotation: [0, 0, 90]}
  - {id: p1_2, type: rect, position: [0.0, 0.050, 0.025], rotation: [0, 0, 90]}
  - {id: p1_3, type: rect, position: [0.0, 0.150, 0.025], rotation: [0, 0, 90]}
  # course 2 (z = 0.075)
  - {id: p2_0, type: rect, position: [0.0, -0.100, 0.075], rotation: [0, 0, 90]}
  - {id: p2_1, type: rect, position: [0.0, 0.000, 0.075], rotation: [0, 0, 90]}
  - {id: p2_2, type: rect, position: [0.0, 0.100, 0.075], rotation: [0, 0, 90]}
  # course 3 (z = 0.125)
  - {id: p3_0, type: rect, position: [0.0, -0.050, 0.125], rotation: [0, 0, 90]}
  - {id: p3_1, type: rect, position: [0.0, 0.050, 0.125], rotation: [0, 0, 90]}
  # course 4 (z = 0.175)
  - {id: p4_0, type: rect, position: [0.0, 0.000, 0.175], rotation: [0, 0, 90]}

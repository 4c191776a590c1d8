# A long running-bond wall: six courses, 45 bricks -- more blocks than the
# pickup table's 24 pockets, so it is built in two batches and the table is
# refilled in between (the simulator does it; on the real arm the build stops
# and asks the operator, naming which block goes in which pocket).
#
# What it shows: refills (plan.json's pickup.batches), and an order search
# that stays fast as the structure grows (each new brick is checked only
# where it can move the wall).  The wall runs along the place frame's y axis
# (bricks turned 90 degrees about z), 0.7 m long and 0.3 m high: the odd
# courses are seven full bricks, the even courses six full bricks closed by
# two half bricks (`half`, a 0.05 m cube) at the wall's ends, so every joint
# lies over the middle of a brick of the course below.
name: running_bond_long
block_types:
  half:
    box: [0.05, 0.05, 0.05]      # x, y, z in metres; mass from wood's density
blocks:
  # course 1 (z = 0.025)
  - {id: c1_0, type: rect, position: [0.0, -0.300, 0.025], rotation: [0, 0, 90]}
  - {id: c1_1, type: rect, position: [0.0, -0.200, 0.025], rotation: [0, 0, 90]}
  - {id: c1_2, type: rect, position: [0.0, -0.100, 0.025], rotation: [0, 0, 90]}
  - {id: c1_3, type: rect, position: [0.0, 0.000, 0.025], rotation: [0, 0, 90]}
  - {id: c1_4, type: rect, position: [0.0, 0.100, 0.025], rotation: [0, 0, 90]}
  - {id: c1_5, type: rect, position: [0.0, 0.200, 0.025], rotation: [0, 0, 90]}
  - {id: c1_6, type: rect, position: [0.0, 0.300, 0.025], rotation: [0, 0, 90]}
  # course 2 (z = 0.075)
  - {id: c2_h0, type: half, position: [0.0, -0.325, 0.075], rotation: [0, 0, 90]}
  - {id: c2_1, type: rect, position: [0.0, -0.250, 0.075], rotation: [0, 0, 90]}
  - {id: c2_2, type: rect, position: [0.0, -0.150, 0.075], rotation: [0, 0, 90]}
  - {id: c2_3, type: rect, position: [0.0, -0.050, 0.075], rotation: [0, 0, 90]}
  - {id: c2_4, type: rect, position: [0.0, 0.050, 0.075], rotation: [0, 0, 90]}
  - {id: c2_5, type: rect, position: [0.0, 0.150, 0.075], rotation: [0, 0, 90]}
  - {id: c2_6, type: rect, position: [0.0, 0.250, 0.075], rotation: [0, 0, 90]}
  - {id: c2_h7, type: half, position: [0.0, 0.325, 0.075], rotation: [0, 0, 90]}
  # course 3 (z = 0.125)
  - {id: c3_0, type: rect, position: [0.0, -0.300, 0.125], rotation: [0, 0, 90]}
  - {id: c3_1, type: rect, position: [0.0, -0.200, 0.125], rotation: [0, 0, 90]}
  - {id: c3_2, type: rect, position: [0.0, -0.100, 0.125], rotation: [0, 0, 90]}
  - {id: c3_3, type: rect, position: [0.0, 0.000, 0.125], rotation: [0, 0, 90]}
  - {id: c3_4, type: rect, position: [0.0, 0.100, 0.125], rotation: [0, 0, 90]}
  - {id: c3_5, type: rect, position: [0.0, 0.200, 0.125], rotation: [0, 0, 90]}
  - {id: c3_6, type: rect, position: [0.0, 0.300, 0.125], rotation: [0, 0, 90]}
  # course 4 (z = 0.175)
  - {id: c4_h0, type: half, position: [0.0, -0.325, 0.175], rotation: [0, 0, 90]}
  - {id: c4_1, type: rect, position: [0.0, -0.250, 0.175], rotation: [0, 0, 90]}
  - {id: c4_2, type: rect, position: [0.0, -0.150, 0.175], rotation: [0, 0, 90]}
  - {id: c4_3, type: rect, position: [0.0, -0.050, 0.175], rotation: [0, 0, 90]}
  - {id: c4_4, type: rect, position: [0.0, 0.050, 0.175], rotation: [0, 0, 90]}
  - {id: c4_5, type: rect, position: [0.0, 0.150, 0.175], rotation: [0, 0, 90]}
  - {id: c4_6, type: rect, position: [0.0, 0.250, 0.175], rotation: [0, 0, 90]}
  - {id: c4_h7, type: half, position: [0.0, 0.325, 0.175], rotation: [0, 0, 90]}
  # course 5 (z = 0.225)
  - {id: c5_0, type: rect, position: [0.0, -0.300, 0.225], rotation: [0, 0, 90]}
  - {id: c5_1, type: rect, position: [0.0, -0.200, 0.225], rotation: [0, 0, 90]}
  - {id: c5_2, type: rect, position: [0.0, -0.100, 0.225], rotation: [0, 0, 90]}
  - {id: c5_3, type: rect, position: [0.0, 0.000, 0.225], rotation: [0, 0, 90]}
  - {id: c5_4, type: rect, position: [0.0, 0.100, 0.225], rotation: [0, 0, 90]}
  - {id: c5_5, type: rect, position: [0.0, 0.200, 0.225], rotation: [0, 0, 90]}
  - {id: c5_6, type: rect, position: [0.0, 0.300, 0.225], rotation: [0, 0, 90]}
  # course 6 (z = 0.275)
  - {id: c6_h0, type: half, position: [0.0, -0.325, 0.275], rotation: [0, 0, 90]}
  - {id: c6_1, type: rect, position: [0.0, -0.250, 0.275], rotation: [0, 0, 90]}
  - {id: c6_2, type: rect, position: [0.0, -0.150, 0.275], rotation: [0, 0, 90]}
  - {id: c6_3, type: rect, position: [0.0, -0.050, 0.275], rotation: [0, 0, 90]}
  - {id: c6_4, type: rect, position: [0.0, 0.050, 0.275], rotation: [0, 0, 90]}
  - {id: c6_5, type: rect, position: [0.0, 0.150, 0.275], rotation: [0, 0, 90]}
  - {id: c6_6, type: rect, position: [0.0, 0.250, 0.275], rotation: [0, 0, 90]}
  - {id: c6_h7, type: half, position: [0.0, 0.325, 0.275], rotation: [0, 0, 90]}

# A running-bond wall of rectangular bricks: three courses, 13 blocks.
#
# What it shows: a running bond (each joint of a course lies over the middle
# of a brick of the course below), so every upper brick rests on two bricks
# (two support edges), and a spec-defined block type: the odd courses are
# four full bricks, the even course three full bricks closed by two half
# bricks (`half`, a 0.05 m cube) at the wall's ends.  The wall runs along the
# place frame's y axis (bricks turned 90 degrees about z), across the arm's
# reach; it is 0.4 m long and 0.15 m high.
name: rect_wall
block_types:
  half:
    box: [0.05, 0.05, 0.05]      # x, y, z in metres; mass from wood's density
blocks:
  # course 1 (z = 0.025)
  - {id: c1_0, type: rect, position: [0.0, -0.150, 0.025], rotation: [0, 0, 90]}
  - {id: c1_1, type: rect, position: [0.0, -0.050, 0.025], rotation: [0, 0, 90]}
  - {id: c1_2, type: rect, position: [0.0, 0.050, 0.025], rotation: [0, 0, 90]}
  - {id: c1_3, type: rect, position: [0.0, 0.150, 0.025], rotation: [0, 0, 90]}
  # course 2 (z = 0.075): half, three full, half
  - {id: c2_h0, type: half, position: [0.0, -0.175, 0.075], rotation: [0, 0, 90]}
  - {id: c2_0, type: rect, position: [0.0, -0.100, 0.075], rotation: [0, 0, 90]}
  - {id: c2_1, type: rect, position: [0.0, 0.000, 0.075], rotation: [0, 0, 90]}
  - {id: c2_2, type: rect, position: [0.0, 0.100, 0.075], rotation: [0, 0, 90]}
  - {id: c2_h1, type: half, position: [0.0, 0.175, 0.075], rotation: [0, 0, 90]}
  # course 3 (z = 0.125)
  - {id: c3_0, type: rect, position: [0.0, -0.150, 0.125], rotation: [0, 0, 90]}
  - {id: c3_1, type: rect, position: [0.0, -0.050, 0.125], rotation: [0, 0, 90]}
  - {id: c3_2, type: rect, position: [0.0, 0.050, 0.125], rotation: [0, 0, 90]}
  - {id: c3_3, type: rect, position: [0.0, 0.150, 0.125], rotation: [0, 0, 90]}

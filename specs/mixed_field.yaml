# A field of six columns, SL blocks and bricks side by side: 24 blocks.
#
# What it shows: many independent columns in one spec (the order search
# checks each new block only with the column it stands on), SL columns that
# interlock (each SL block turned 180 degrees from the one below and one
# cube, 0.03 m, higher) next to brick columns (each brick turned 90 degrees
# from the one below), and a pickup table filled to its last pocket.  The
# columns stand on a 2 x 3 grid, 0.24 m apart in x and 0.25 m in y, so the
# gripper has room around each.
name: mixed_field
blocks:
  # column 0 (SL blocks) at x = -0.12, y = -0.25
  - {id: col0_0, type: sl, position: [-0.12, -0.265, 0.03], rotation: [0, 0, 0]}
  - {id: col0_1, type: sl, position: [-0.12, -0.235, 0.06], rotation: [0, 0, 180]}
  - {id: col0_2, type: sl, position: [-0.12, -0.265, 0.09], rotation: [0, 0, 0]}
  - {id: col0_3, type: sl, position: [-0.12, -0.235, 0.12], rotation: [0, 0, 180]}
  # column 1 (bricks) at x = -0.12, y = 0.0
  - {id: col1_0, type: rect, position: [-0.12, 0.0, 0.025], rotation: [0, 0, 0]}
  - {id: col1_1, type: rect, position: [-0.12, 0.0, 0.075], rotation: [0, 0, 90]}
  - {id: col1_2, type: rect, position: [-0.12, 0.0, 0.125], rotation: [0, 0, 0]}
  - {id: col1_3, type: rect, position: [-0.12, 0.0, 0.175], rotation: [0, 0, 90]}
  # column 2 (SL blocks) at x = -0.12, y = 0.25
  - {id: col2_0, type: sl, position: [-0.12, 0.235, 0.03], rotation: [0, 0, 0]}
  - {id: col2_1, type: sl, position: [-0.12, 0.265, 0.06], rotation: [0, 0, 180]}
  - {id: col2_2, type: sl, position: [-0.12, 0.235, 0.09], rotation: [0, 0, 0]}
  - {id: col2_3, type: sl, position: [-0.12, 0.265, 0.12], rotation: [0, 0, 180]}
  # column 3 (bricks) at x = 0.12, y = -0.25
  - {id: col3_0, type: rect, position: [0.12, -0.25, 0.025], rotation: [0, 0, 0]}
  - {id: col3_1, type: rect, position: [0.12, -0.25, 0.075], rotation: [0, 0, 90]}
  - {id: col3_2, type: rect, position: [0.12, -0.25, 0.125], rotation: [0, 0, 0]}
  - {id: col3_3, type: rect, position: [0.12, -0.25, 0.175], rotation: [0, 0, 90]}
  # column 4 (SL blocks) at x = 0.12, y = 0.0
  - {id: col4_0, type: sl, position: [0.12, -0.015, 0.03], rotation: [0, 0, 0]}
  - {id: col4_1, type: sl, position: [0.12, 0.015, 0.06], rotation: [0, 0, 180]}
  - {id: col4_2, type: sl, position: [0.12, -0.015, 0.09], rotation: [0, 0, 0]}
  - {id: col4_3, type: sl, position: [0.12, 0.015, 0.12], rotation: [0, 0, 180]}
  # column 5 (bricks) at x = 0.12, y = 0.25
  - {id: col5_0, type: rect, position: [0.12, 0.25, 0.025], rotation: [0, 0, 0]}
  - {id: col5_1, type: rect, position: [0.12, 0.25, 0.075], rotation: [0, 0, 90]}
  - {id: col5_2, type: rect, position: [0.12, 0.25, 0.125], rotation: [0, 0, 0]}
  - {id: col5_3, type: rect, position: [0.12, 0.25, 0.175], rotation: [0, 0, 90]}

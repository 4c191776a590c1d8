# The paper's two-block task (Sec. III): place a second rectangular block on a
# block that is already on the table, here crosswise (turned 90 degrees about
# z), without moving the first one.
#
# What it shows: the minimal spec form, the support edge base -> top, and an
# explicit ordering constraint with `after:` (redundant with the support edge,
# so the graph's edge lists both reasons).
name: rect_stack_2
blocks:
  - id: base
    type: rect                   # 0.10 x 0.05 x 0.05 m brick
    position: [0.0, 0.0, 0.025]  # metres, block frame origin in the place frame
    rotation: [0, 0, 0]          # roll, pitch, yaw in degrees (extrinsic x-y-z)
  - id: top
    type: rect
    position: [0.0, 0.0, 0.075]
    rotation: [0, 0, 90]
    after: [base]

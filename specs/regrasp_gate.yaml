# A small gate: two bricks standing on end (soldiers) and a flat brick lintel
# across their tops.  The bricks all wait in their pickup pockets lying flat,
# so each soldier must be re-oriented on the way (issue 18; the paper's
# conclusion): picked from above, put down standing on its end in the regrasp
# area (the TCP horizontal), grasped again from above and placed.  The lintel
# lies flat in its pocket as at its target and is placed directly.
#
# What it shows: `pickup_rotation` (how a block waits in its pocket, a stable
# rest of its shape) and `scene.regrasp_area` (a free part of the place table).
name: regrasp_gate
blocks:
  - id: left
    type: rect
    position: [0.0, -0.035, 0.05]
    rotation: [0, 90, 0]           # standing on its end
    pickup_rotation: [0, 0, 0]     # lying flat in its pocket
  - id: right
    type: rect
    position: [0.0, 0.035, 0.05]
    rotation: [0, 90, 0]
    pickup_rotation: [0, 0, 0]
  - id: lintel
    type: rect
    position: [0.0, 0.0, 0.125]
    rotation: [0, 0, 90]           # flat, as in its pocket: no regrasp
    pickup_rotation: [0, 0, 90]
scene:
  regrasp_area: {center: [0.0, 0.25], size: [0.12, 0.12]}

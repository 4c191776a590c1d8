# A 0.12 m square slab lies flat in its pocket but stands on an edge at its
# target: lying flat it is wider than the gripper's stroke every way, so no
# grasp from above picks it up to put it down on another face.
block_types:
  slab:
    box: [0.12, 0.12, 0.03]
blocks:
  - id: slab
    type: slab
    position: [0.0, 0.0, 0.06]
    rotation: [0, 90, 0]
    pickup_rotation: [0, 0, 0]
scene:
  regrasp_area: {center: [0.0, 0.25], size: [0.15, 0.15]}

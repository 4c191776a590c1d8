blocks:
  - id: tilted
    type: rect
    position: [0.0, 0.0, 0.025]
    pickup_rotation: [45, 0, 0]

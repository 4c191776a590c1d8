blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}
  - id: soldier
    type: rect
    position: [0.0, 0.15, 0.05]
    rotation: [0, 90, 0]
    pickup_rotation: [0, 0, 0]

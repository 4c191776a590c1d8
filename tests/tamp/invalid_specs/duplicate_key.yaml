blocks:
  - id: a
    type: rect
    position: [0.0, 0.0, 0.025]
    position: [0.0, 0.0, 0.075]

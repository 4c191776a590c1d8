blocks:
  - id: a
    type: rect
    position: [0.0, zero, 0.025]

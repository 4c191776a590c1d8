blocks:
  - id: a
    type: rect
    position: [0.0, 0.0, 0.025]
    rotaton: [0, 0, 90]

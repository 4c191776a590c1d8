blocks:
  - id: 7
    type: rect
    position: [0.0, 0.0, 0.025]

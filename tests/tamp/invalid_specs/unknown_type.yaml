blocks:
  - id: a
    type: rct
    position: [0.0, 0.0, 0.025]

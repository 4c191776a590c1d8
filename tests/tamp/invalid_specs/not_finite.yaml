blocks:
  - id: a
    type: rect
    position: [.nan, 0.0, 0.025]

blocks:
  - id: a
    type: rect

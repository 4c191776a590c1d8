# An unclosed flow sequence.
blocks:
  - id: a
    type: rect
    position: [0.0, 0.0, 0.025
  - id: b

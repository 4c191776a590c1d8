# PyYAML reads 25e-3 (no dot) as text.
blocks:
  - id: a
    type: rect
    position: [0.0, 0.0, 25e-3]

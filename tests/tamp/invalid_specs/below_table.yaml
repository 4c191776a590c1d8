blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.02]}

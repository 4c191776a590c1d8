blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: a, type: rect, position: [0.0, 0.1, 0.025]}

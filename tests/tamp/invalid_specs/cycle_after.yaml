blocks:
  - {id: a, type: rect, position: [0.0, -0.1, 0.025], after: [b]}
  - {id: b, type: rect, position: [0.0, 0.1, 0.025], after: [a]}

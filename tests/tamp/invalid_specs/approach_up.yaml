blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025], approach: [0, 0, 1]}

block_types:
  rect: {box: [0.2, 0.1, 0.1]}
blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.05]}

scene:
  pickup:
    pockets: {a: [0.0, -0.3]}
blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}

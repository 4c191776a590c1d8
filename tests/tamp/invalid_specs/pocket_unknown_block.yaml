scene:
  pickup:
    pockets: {bse: [0.0, -0.7]}
blocks:
  - {id: base, type: rect, position: [0.0, 0.0, 0.025]}

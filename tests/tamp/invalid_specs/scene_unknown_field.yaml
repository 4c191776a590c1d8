scene:
  place_frme: {position: [0.7, 0.0, 0.0]}
blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}

blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}
sceen:
  place_frame: {position: [0.7, 0, 0]}

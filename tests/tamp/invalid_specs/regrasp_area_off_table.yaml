blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}
scene:
  regrasp_area: {center: [0.0, 0.38], size: [0.1, 0.1]}

blocks:
  - {id: base, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: hover, type: rect, position: [0.0, 0.0, 0.09]}

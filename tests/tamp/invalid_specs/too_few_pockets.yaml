# A 0.4 m pitch leaves 2 pockets on the 0.8 x 0.5 m pickup table.
scene:
  pickup: {pitch: 0.4}
blocks:
  - {id: a, type: rect, position: [0.0, -0.2, 0.025]}
  - {id: b, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: c, type: rect, position: [0.0, 0.2, 0.025]}

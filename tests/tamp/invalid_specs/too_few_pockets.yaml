# A 0.3 m margin on the 0.8 x 0.5 m pickup table leaves no pocket at all (more blocks than pockets is fine: batches).
scene:
  pickup: {margin: 0.3}
blocks:
  - {id: a, type: rect, position: [0.0, -0.2, 0.025]}
  - {id: b, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: c, type: rect, position: [0.0, 0.2, 0.025]}

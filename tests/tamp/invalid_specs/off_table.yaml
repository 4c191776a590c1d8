# The place table is 0.8 x 0.8 m around the place frame; x = 0.6 is off it.
blocks:
  - {id: a, type: rect, position: [0.6, 0.0, 0.025]}

# The place frame moved 1.7 m away: farther than the UR10 reaches.
scene:
  place_frame: {position: [1.7, 0.0, 0.0]}
blocks:
  - {id: far, type: rect, position: [0.0, 0.0, 0.025]}

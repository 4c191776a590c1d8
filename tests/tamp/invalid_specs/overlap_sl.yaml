# s1 is shifted by one cube too few: one of its cubes fills a cube of s0
# instead of the empty column next to it.
blocks:
  - {id: s0, type: sl, position: [0.0, -0.015, 0.03], rotation: [0, 0, 0]}
  - {id: s1, type: sl, position: [0.0, -0.015, 0.06], rotation: [0, 0, 180]}

block_types:
  odd: {box: [0.1, 0.1, 0.1], voxels: [[0, 0, 0]]}
blocks:
  - {id: a, type: odd, position: [0.0, 0.0, 0.05]}

block_types:
  pair: {voxels: [[0, 0, 0], [2, 0, 0]], unit: 0.03}
blocks:
  - {id: a, type: pair, position: [0.0, 0.0, 0.015]}

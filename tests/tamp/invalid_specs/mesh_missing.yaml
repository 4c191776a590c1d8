block_types:
  statue: {mesh: no_such_mesh.stl, scale: 0.001}
blocks:
  - {id: a, type: statue, position: [0.0, 0.0, 0.05]}

# b reaches 20 mm into a.
blocks:
  - {id: a, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: b, type: rect, position: [0.08, 0.0, 0.025]}

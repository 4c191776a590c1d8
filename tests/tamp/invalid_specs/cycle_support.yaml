# base must come after top, but top rests on base.
blocks:
  - {id: base, type: rect, position: [0.0, 0.0, 0.025], after: [top]}
  - {id: top, type: rect, position: [0.0, 0.0, 0.075]}

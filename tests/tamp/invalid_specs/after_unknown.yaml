blocks:
  - {id: base, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: top, type: rect, position: [0.0, 0.0, 0.075], after: [bse]}

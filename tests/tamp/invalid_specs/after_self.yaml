blocks:
  - {id: base, type: rect, position: [0.0, 0.0, 0.025], after: [base]}

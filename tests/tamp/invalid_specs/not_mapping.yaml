# The top level is a list, not a mapping.
- id: a
  type: rect
  position: [0, 0, 0.025]

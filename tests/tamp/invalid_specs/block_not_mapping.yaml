blocks:
  - a
  - b

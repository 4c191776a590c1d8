# The finished structure stands (weight balances arm), but arm must be placed
# before weight, which rests on it, and arm alone tips off pier.
blocks:
  - {id: pier, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: arm, type: rect, position: [0.065, 0.0, 0.075]}
  - {id: weight, type: rect, position: [0.0, 0.0, 0.125], rotation: [0, 0, 90]}

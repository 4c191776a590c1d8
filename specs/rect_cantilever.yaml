# A cantilever that needs its counterweight first.
#
# What it shows: the order search.  `arm` overhangs `pier` and stands on its
# own, but `tip`, a brick turned crosswise on the arm's outer end, would tip
# the arm over unless `weight` already sits on the arm's inner end.  The spec
# lists `tip` before `weight`, so the first order tried (the spec's own) fails
# when `tip` is added; the search backtracks and finds pier, arm, weight, tip.
name: rect_cantilever
blocks:
  - {id: pier, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: arm, type: rect, position: [0.045, 0.0, 0.075]}
  - {id: tip, type: rect, position: [0.08, 0.0, 0.125], rotation: [0, 0, 90]}
  - {id: weight, type: rect, position: [0.0, 0.0, 0.125]}

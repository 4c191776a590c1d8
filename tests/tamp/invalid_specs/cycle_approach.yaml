# slider comes in along +x through the spot where post stands, yet must come
# after post.
blocks:
  - {id: post, type: rect, position: [0.0, 0.0, 0.025]}
  - {id: slider, type: rect, position: [0.13, 0.0, 0.025], approach: [1, 0, 0], after: [post]}

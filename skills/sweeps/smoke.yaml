# The smoke sweep: 2 trials of 300 steps each (two training seeds), each
# evaluated on 3 held-out episodes.  CI runs it on a local Ray
# (tests/skills/test_sweep.py); on two cores it takes well under a minute.
name: smoke
train:
  block: rect
  steps: 300
  learning_starts: 100
  batch_size: 32
  buffer_size: 5000
  net_arch: [32, 32]
  actor_warmup: 150
  eval_every: 300
  eval_episodes: 2
  checkpoint_every: 300
grid:
  seed: [0, 1]
evaluate:
  episodes: 3
  seed: 1000000
metric: success_rate

defaults:
  - base

backends: [tensorboard, csv]

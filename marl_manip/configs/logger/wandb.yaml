defaults:
  - base

backends: [wandb, csv]

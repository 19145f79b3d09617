defaults:
  - base

name: gt_rl

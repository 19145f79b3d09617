defaults:
  - base

name: da_rl

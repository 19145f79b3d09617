defaults:
  - base

name: central_dqn

defaults:
  - base

name: sawyer6_kinematic
n_agents: 6

defaults:
  - base

name: sawyer3_kinematic
n_agents: 3

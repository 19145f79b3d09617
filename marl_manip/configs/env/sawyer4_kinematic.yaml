defaults:
  - base

name: sawyer4_kinematic
n_agents: 4

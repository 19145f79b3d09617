defaults:
  - base

n_agents: 6

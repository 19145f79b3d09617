defaults:
  - base

n_agents: 4

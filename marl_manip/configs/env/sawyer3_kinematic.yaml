defaults:
  - base

n_agents: 3

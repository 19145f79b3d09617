# DA-RL: independent Q-learning, one Q-network per robot (the paper's distributed learner).
# share_params: false is measured, not assumed (BENCHMARKS.md, "Scaling"): with one network shared
# by 6 Sawyers (agent index in the input) greedy success was 0.00 at 2,000 episodes (seed 0); with
# one network per robot it reached 0.9 by ~2,000 episodes on every seed. At 2 Sawyers it is not
# worse on RS-1 and helps RS-2, whose two robots have unrelated rewards (BENCHMARKS.md).
defaults:
  - base

name: da_rl
share_params: false

# GT-RL: Nash-Q on a joint-action Q (algo.joint_q: full table for 2 robots, pairwise/polymatrix
# stage game from 3). share_params: false: one network per robot (each its own trunk, utility and
# pair heads), as DA-RL's default; measured in BENCHMARKS.md ("Scaling with the number of arms").
defaults:
  - base

name: gt_rl
share_params: false

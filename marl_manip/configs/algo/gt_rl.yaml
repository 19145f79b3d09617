# GT-RL: Nash-Q on a joint-action Q (algo.joint_q: full table for 2 robots, pairwise/polymatrix
# stage game from 3). share_params: false: one network per robot (each its own trunk, utility and
# pair heads), as DA-RL's default; measured in BENCHMARKS.md ("Scaling with the number of arms").
# pairwise_rank: 1: each pair table f^kj(a_k, a_j) = l(a_k) m(a_j) (DCG's low-rank payoffs), a
# 165-wide head per robot at 6 arms instead of 1,140: every 2-6 arm run ends at 1.00 as with free
# tables, for a 6-arm update of 1.8-1.9x DA-RL's instead of 2.7-3.2x; it reaches 0.9 later at 3-4
# arms (BENCHMARKS.md, "GT-RL pairwise" and "Scaling"); null gives free 15 x 15 pair tables.
defaults:
  - base

name: gt_rl
share_params: false
pairwise_rank: 1

# GT-RL: Nash-Q on a joint-action Q (algo.joint_q: full table for 2 robots, pairwise/polymatrix
# stage game from 3). share_params: false: one network per robot (each its own trunk, utility and
# pair heads), as DA-RL's default; measured in BENCHMARKS.md ("Scaling with the number of arms").
# pairwise_rank: 1: each pair table f^kj(a_k, a_j) = l(a_k) m(a_j) (DCG's low-rank payoffs), a
# 165-wide head per robot at 6 arms instead of 1,140: same success at 3/4/6 arms, a third less
# learner time (BENCHMARKS.md, "GT-RL pairwise"); null gives free 15 x 15 pair tables.
defaults:
  - base

name: gt_rl
share_params: false
pairwise_rank: 1

# The paper's experiment (Ding et al., Figures 2 and 3): DA-RL and GT-RL x RS-1 and RS-2 x 10 seeds
# x 8,000 episodes on the two-Sawyer kinematic task, plus the baselines on RS-1.
#   marl-manip sweep config=paper                     # all of it (resumes unfinished runs)
#   marl-manip sweep config=paper seeds=[0,1,2] parallel=2
algos: [da_rl, gt_rl]
rewards: [rs1, rs2]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
extra:
  algos: [central_dqn, vdn, qmix]
  rewards: [rs1]
# algo.target_update=hard and algo.share_params=true: the settings these runs were made with
# (BENCHMARKS.md); the tuned defaults are soft updates and, for DA-RL, one network per robot.
overrides: [episodes=8000, eval_every_episodes=200, checkpoint_every_episodes=500, logger.video=false, algo.target_update=hard, algo.share_params=true]
runs_dir: runs/paper
parallel: 1

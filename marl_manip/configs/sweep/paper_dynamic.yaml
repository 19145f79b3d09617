# The paper's experiment in physics (Ding et al., Figures 2 and 3; MuJoCo for their Gazebo):
# DA-RL and GT-RL x RS-1 and RS-2 x 5 seeds x 8,000 episodes on the two-Sawyer task in
# dynamics=dynamic (env=sawyer2_dynamic and its tuned defaults: servo state, dt 0.08 s).
#   marl-manip sweep config=paper_dynamic                # all of it (resumes unfinished runs)
#   marl-manip sweep config=paper_dynamic seeds=[0,1,2,3,4,5,6,7,8,9] parallel=2   # 10 seeds
#   python benchmarks/paper_reproduction.py --sweep paper_dynamic
#       # -> benchmarks/results/paper_dynamic.json, docs/paper_dynamic_figure*.png
# env.physics_threads=1: one core per run; with more cores, run more runs at once (parallel=).
# eval_every_episodes=100: the RS-1 runs also show the 1,500-episode criterion (BENCHMARKS.md).
# algo.share_params=true: one network shared by the two robots, for both algorithms (the training
# default is one network per robot); a resumed run must keep its network's shape.
algos: [da_rl, gt_rl]
rewards: [rs1, rs2]
seeds: [0, 1, 2, 3, 4]
overrides:
  - env=sawyer2_dynamic
  - env.physics_threads=1
  - episodes=8000
  - eval_every_episodes=100
  - checkpoint_every_episodes=500
  - logger.video=false
  - algo.share_params=true
runs_dir: runs/paper_dynamic
parallel: 1

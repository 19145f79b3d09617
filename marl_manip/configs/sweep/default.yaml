# A small sweep: DA-RL and GT-RL x RS-1 and RS-2 x 3 seeds.
algos: [da_rl, gt_rl]
rewards: [rs1, rs2]
seeds: [0, 1, 2]
runs_dir: runs/sweep

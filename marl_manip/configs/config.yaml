# The default job (`make train`): DA-RL with RS-1 on the two-Sawyer kinematic task.
# Every default lives in marl_manip/trainers/config.py (TrainConfig() is this job); these files
# only choose and override.
defaults:
  - base_config
  - algo: da_rl
  - env: sawyer2_kinematic
  - reward: rs1
  - collector: sync
  - logger: wandb
  - _self_

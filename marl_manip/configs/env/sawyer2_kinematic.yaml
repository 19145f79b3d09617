# The paper's task: two Sawyers, kinematic (EnvConfig's defaults).
defaults:
  - base

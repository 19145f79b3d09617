# The two-Sawyer task in physics (MuJoCo, position servos, the rod welded to the hands), with the
# settings measured in BENCHMARKS.md ("Learning in physics"):
# - observation=servo: the state adds each joint's servo lag q_ref - q and qvel * dt (rad); under
#   the servos the paper's (q, p) is not Markov.
# - dt=0.08 at delta=0.5 rad/s (40 substeps: the same 2 ms physics step): the same 0.04 rad move
#   per action as the kinematic task, with twice the time for the servos to follow it.
defaults:
  - base

dynamics: dynamic
observation: servo
dt: 0.08
delta: 0.5
substeps: 40

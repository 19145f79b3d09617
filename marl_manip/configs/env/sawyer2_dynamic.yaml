# The two-Sawyer task in physics (MuJoCo, position servos, the rod welded to the hands).
# observation=servo: the state adds each joint's servo lag q_ref - q and qvel * dt (rad); under the
# servos the paper's (q, p) is not Markov (BENCHMARKS.md, "Learning in physics").
defaults:
  - base

name: sawyer2_dynamic
dynamics: dynamic
observation: servo

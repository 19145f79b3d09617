# RS-2 (eq. 2): r^1 = -d_1 - d_2, r^2 = -kappa * a.
defaults:
  - base

name: rs2

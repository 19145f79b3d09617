# RS-1 (eq. 1): r^k = -d(p^k, p^k_target) - kappa_k * a, kappa_1 = kappa_2 = kappa / 2.
defaults:
  - base

name: rs1

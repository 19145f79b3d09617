defaults:
  - base

name: sawyer2_kinematic

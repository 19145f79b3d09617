defaults:
  - base

name: planar2
robot: planar3

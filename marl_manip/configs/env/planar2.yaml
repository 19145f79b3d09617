defaults:
  - base

robot: planar3

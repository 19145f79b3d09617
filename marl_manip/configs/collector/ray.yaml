defaults:
  - base

kind: ray

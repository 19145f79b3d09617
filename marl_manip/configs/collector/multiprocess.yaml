defaults:
  - base

kind: multiprocess

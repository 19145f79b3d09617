defaults:
  - base

kind: sync

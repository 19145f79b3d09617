defaults:
  - base

name: vdn

defaults:
  - base

name: qmix

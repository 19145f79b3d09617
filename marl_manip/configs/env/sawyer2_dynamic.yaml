defaults:
  - base

name: sawyer2_dynamic
dynamics: dynamic

defaults:
  - base

backends: [csv]

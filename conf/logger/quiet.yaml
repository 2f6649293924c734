# CI / batch jobs: the same files, no progress lines (each evaluation's line and the end summary still print).
defaults:
  - default
  - _self_
progress: false

# CI / batch jobs: the same files, no progress lines.
defaults:
  - default
  - _self_
progress: false

# Data-parallel training: each rank owns its env (seed + 1000 x rank), buffer and stream.
defaults:
  - default
  - _self_
devices: 2
strategy: ddp

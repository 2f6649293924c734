# State SAC: SAC on the flattened proprioceptive state (no pixels, no encoder, no augmentation).
defaults:
  - _base
  - _self_
name: state_sac
obs: state
augment: identity

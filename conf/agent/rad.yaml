# RAD (Laskin et al. 2020): pixel SAC with random-crop augmentation, no auxiliary loss.
defaults:
  - _base
  - _self_
name: rad
augment: crop

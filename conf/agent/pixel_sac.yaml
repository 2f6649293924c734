# Pixel SAC: SAC with no augmentation and no auxiliary loss. The env
# renders straight at 84x84 (SAC-AE's pixel SAC), so there is nothing to crop.
defaults:
  - _base
  - _self_
name: pixel_sac
augment: identity
image_size: 84               # render at 84x84 (overrides env.image_size): what the encoder sees

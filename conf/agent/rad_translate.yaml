# RAD with its translate augmentation: the 100x100 frame pasted at a random offset into a zero
# 108x108 canvas; next_obs shares the offset of its obs (RAD's translate does).
defaults:
  - _base
  - _self_
name: rad_translate
augment: translate
crop_size: 108               # the canvas the encoder sees
share_next_crop: true

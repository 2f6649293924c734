# RAD with its translate augmentation: the 100x100 frame pasted at a random offset into a zero
# 108x108 canvas; next_obs shares the offset of its obs (RAD's translate does).
defaults:
  - _base
  - _self_
name: rad_translate
augment: translate
# RAD's scripts lower the learning rates per task (cheetah_run: 2e-4): the task's value where it
# sets one (conf/task/*.yaml), else 1e-3. A value given on the command line wins.
actor_lr: ${s2r_or:${task.actor_lr},1.0e-3}
critic_lr: ${s2r_or:${task.critic_lr},1.0e-3}
crop_size: 108               # the canvas the encoder sees
share_next_crop: true

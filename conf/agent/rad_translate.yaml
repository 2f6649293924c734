# RAD with its translate augmentation, as RAD's code runs it: the env renders at the canvas size
# (108x108), and the frame's centre 100x100 is pasted at a random offset into a zero 108x108
# canvas; next_obs shares the offset of its obs. Evaluation pastes the centre 100 at the centre.
defaults:
  - _base
  - _self_
name: rad_translate
augment: translate
# RAD's scripts lower the learning rates per task (cheetah_run: 2e-4): the task's value where it
# sets one (conf/task/*.yaml), else 1e-3. A value given on the command line wins.
actor_lr: ${s2r_or:${task.actor_lr},1.0e-3}
critic_lr: ${s2r_or:${task.critic_lr},1.0e-3}
image_size: 108              # render size (RAD renders at --image_size when it does not crop)
translate_size: 100          # the centre of the render that is pasted (RAD's --pre_transform_image_size)
crop_size: 108               # the canvas the encoder sees
share_next_crop: true

# RAD (Laskin et al. 2020): pixel SAC with random-crop augmentation, no auxiliary loss.
defaults:
  - _base
  - _self_
name: rad
augment: crop
# RAD's scripts lower the learning rates per task (cheetah_run: 2e-4): the task's value where it
# sets one (conf/task/*.yaml), else 1e-3. A value given on the command line wins.
actor_lr: ${s2r_or:${task.actor_lr},1.0e-3}
critic_lr: ${s2r_or:${task.critic_lr},1.0e-3}

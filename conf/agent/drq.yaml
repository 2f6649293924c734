# DrQ (Kostrikov, Yarats and Fergus 2020, "Image Augmentation Is All You Need"): SAC from pixels
# regularised by random shifts, with the TD target averaged over K augmentations of s' and the
# critic loss averaged over M augmentations of s. No auxiliary loss. Values: the DrQ paper's
# hyperparameter table and its code's config (denisyarats/drq); see docs/fidelity.md.
defaults:
  - _base
  - _self_
name: drq
augment: shift               # edge-replicate pad by shift_pad, then a random crop back to 84 (per sample)
shift_pad: 4                 # DrQ's image_pad
image_size: 84               # rendered at 84x84 directly (no 100 -> 84 crop); eval sees the frame as is
feature_tanh: true           # DrQ's encoder: fc -> LayerNorm -> tanh
target_views: 2              # K: Q target = mean over 2 shifts of s' (each with its own a' ~ pi)
critic_views: 2              # M: critic loss = mean over 2 shifts of s (the code sums: same under Adam)
batch_size: 512              # the paper's (its config ships 128 and says "use 512 to reproduce the paper")
# One learning rate and Adam's default betas for actor, critic and temperature (DrQ's config: lr 1e-3).
actor_lr: 1.0e-3
critic_lr: 1.0e-3
alpha_lr: 1.0e-3
actor_beta: 0.9
critic_beta: 0.9
alpha_beta: 0.9
init_temperature: 0.1
# DrQ soft-updates the whole critic, encoder included, with one tau (0.01) every 2 updates.
critic_tau: 0.01
encoder_tau: 0.01
target_update_freq: 2
actor_update_freq: 2

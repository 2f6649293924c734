# DBC (Zhang et al. 2021, Deep Bisimulation for Control): pixel SAC whose encoder is trained so
# that latent L1 distances match a bisimulation metric (reward distance + discounted distance of
# predicted next-latent distributions), with a probabilistic transition model and a reward
# decoder. Defaults: the original's run_local.sh (its distractor configuration). Facts:
# deep_bisim4control (github.com/facebookresearch/deep_bisim4control, 5967b6d); docs/fidelity.md.
defaults:
  - _base
  - /aux_dbc_schema@aux    # the types of aux's keys (s2r_lightning/schema.py)
  - _self_
name: dbc
augment: identity            # no augmentation: 84x84 frames as rendered
image_size: 84
feature_tanh: false          # DBC's encoder: the LayerNorm output, no tanh
aux:
  name: dbc
  lr: 1.0e-3                 # encoder_lr = decoder_lr = 1e-3: one Adam, model and encoder groups
  beta1: 0.9                 # Adam's default betas
  bisim_coef: 0.5            # weight of the bisimulation loss beside the transition and reward losses
  transition: probabilistic  # probabilistic (run_local.sh) | deterministic (sigma = 1)
  hidden_dim: 512            # width of the transition model and the reward decoder (fc -> LayerNorm -> ReLU)
  decoder_weight_decay: 1.0e-7  # coupled L2 (Adam weight_decay) on the transition model and reward decoder
  # Kept as the original computes them (documented deviations of its code, see docs/fidelity.md):
  # the transition distance is W2 PER DIMENSION, sqrt((mu1-mu2)^2 + (s1-s2)^2), not the summed
  # norm; the bisimulation distance uses the replay reward, the reward decoder is trained but
  # unused there.

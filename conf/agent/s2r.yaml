# S2R + SAC (the paper): RAD plus the multi-view CEB auxiliary loss (Eq. 14) on N crop views.
defaults:
  - _base
  - /aux_s2r_schema@aux    # the types of aux's keys (s2r_lightning/schema.py)
  - _self_
name: s2r
augment: crop
# s'_j cropped at s_j's offset: with RAD's independent crops part of the next-latent target moves
# by an offset no predictor can know (docs/fidelity.md: the paired A/B that chose this)
share_next_crop: true
# RAD's scripts lower the learning rates per task (cheetah_run: 2e-4): the task's value where it
# sets one (conf/task/*.yaml), else 1e-3. A value given on the command line wins.
actor_lr: ${s2r_or:${task.actor_lr},1.0e-3}
critic_lr: ${s2r_or:${task.critic_lr},1.0e-3}
aux:
  name: s2r
  n_views: 2                 # N views of each transition (view 1 also feeds the RL); 1..4
  objective: mceb            # mceb (Eq. 14) | ceb (single view, PI-SAC-like; n_views=1) | mib (KL only per view)
  predict: both              # both (next latent and reward) | latent | reward
  latent_dim: 50             # size of z_j, z and the predicted next latent
  hidden_dim: 256            # width of the psi heads, fusion and predictor MLPs
  # Latent targets. encoder (paper-literal, Algorithm 1 lines 1 and 15: rho_bar is the only S2R
  # target network): z'_j = rho_bar(s'_j), z' = mean over views of rho_bar(s'_j). ema_heads
  # (ablation): z'_j through EMA copies of the psi_j heads, z' through an EMA copy of the fusion.
  targets: encoder
  learn_predictor_std: false # false: unit-variance Gaussian predictors (-log g = 0.5 MSE + const)
  lr: 1.0e-3                 # Adam learning rate of the S2R optimiser (encoder, heads, fusion, predictors)
  beta1: 0.9                 # Adam beta1 of the S2R optimiser
  # beta_j: exponential schedule per view in ENV steps (paper: "exponential scheduler", values
  # unpublished). Ours: 1e-4 -> 1e-2 over the first 100k env steps: weak compression while the
  # encoder first learns what predicts rewards and dynamics, growing to PI-SAC's ceb_beta (0.01).
  # A list of per-view {start, end} overrides the shared values; start == end is a fixed beta.
  beta:
    start: 1.0e-4
    end: 1.0e-2
    length: 100000           # ENV steps over which beta moves from start to end
    per_view: null           # e.g. [{start: 1e-4, end: 1e-2}, {start: 1e-3, end: 1e-3}]
    update_every: 1000       # ENV steps between beta updates (keeps copies off the hot path)

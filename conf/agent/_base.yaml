# SAC settings shared by every agent (RAD's defaults: github.com/MishaLaskin/rad, its run scripts).
name: ???                    # the agent's name (run directory, logs)
obs: pixels                  # pixels (stacked frames) | state (flattened proprioceptive vector)
# networks
feature_dim: 50              # encoder output size (fc -> LayerNorm)
num_layers: 4                # conv layers (3x3, strides 2,1,1,1)
num_filters: 32              # filters per conv layer
hidden_dim: 1024             # actor / critic MLP width (2 hidden layers)
log_std_min: -10.0           # actor log-std lower bound (tanh-squashed into [min, max])
log_std_max: 2.0             # actor log-std upper bound
# tanh log-prob correction: exact (2 (log 2 - u - softplus(-2u))) | rad (RAD's log(relu(1 - tanh^2) + 1e-6),
# capped at 13.8 nats per dim: saturated actions look more entropic; an ablation, see docs/benchmarks.md)
log_prob_correction: exact
# augmentation (views of each sampled transition; view 1 feeds the RL losses)
augment: crop                # crop (random crop, the paper's) | translate (RAD) | shift (DrQ) | identity (none)
crop_size: 84                # encoder input size: crop output, or the translate canvas (e.g. 108); unused by shift / identity
share_next_crop: false       # false: next_obs gets its own random crop (RAD); true: same offset as obs
shift_pad: 4                 # shift only: edge-replicated pad (px) before the random crop back to the frame size
translate_size: null         # translate only: paste the frame's centre NxN into the canvas (RAD: 100 of its 108 render); null: the whole frame
feature_tanh: false          # tanh on the encoder's LayerNorm output (SAC-AE, DrQ: true; RAD, CURL, DBC: false)
critic_views: 1              # DrQ's M: the critic loss is averaged over this many augmented views of s
target_views: 1              # DrQ's K: the TD target is averaged over this many augmented views of s'
image_size: null             # render size override for this agent (null: env.image_size)
# SAC optimisation
discount: 0.99               # gamma
init_temperature: 0.1        # initial alpha
actor_lr: 1.0e-3             # Adam lr of the actor (cheetah_run: 2e-4 for the agents on RAD's settings)
actor_beta: 0.9              # Adam beta1 of the actor
critic_lr: 1.0e-3            # Adam lr of the critic and the encoder through it (cheetah_run: as actor_lr)
critic_beta: 0.9             # Adam beta1 of the critic (and of the encoder through it)
alpha_lr: 1.0e-4             # temperature learning rate
alpha_beta: 0.5              # Adam beta1 of the temperature
actor_update_freq: 2         # actor + temperature step every this many UPDATES
critic_tau: 0.01             # EMA rate of the target Q heads
encoder_tau: 0.05            # EMA rate of the target encoder (and S2R's target heads / fusion)
target_update_freq: 2        # target EMA every this many UPDATES
# data
batch_size: 128              # transitions per update, per rank
init_steps: 1000             # POLICY steps of uniform random actions before the first update
updates_per_step: 1          # gradient updates per POLICY step after init_steps
aux:
  name: none                 # auxiliary representation loss: none | s2r

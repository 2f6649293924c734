task:
  name: cartpole_swingup
  action_repeat: 8
  critic_lr: null
  actor_lr: null
agent:
  name: s2r
  obs: pixels
  feature_dim: 50
  num_layers: 4
  num_filters: 32
  hidden_dim: 1024
  log_std_min: -10.0
  log_std_max: 2.0
  log_prob_correction: exact
  augment: crop
  crop_size: 84
  share_next_crop: true
  shift_pad: 4
  translate_size: null
  feature_tanh: false
  critic_views: 1
  target_views: 1
  image_size: null
  discount: 0.99
  init_temperature: 0.1
  actor_lr: 0.001
  actor_beta: 0.9
  critic_lr: 0.001
  critic_beta: 0.9
  alpha_lr: 0.0001
  alpha_beta: 0.5
  actor_update_freq: 2
  critic_tau: 0.01
  encoder_tau: 0.05
  target_update_freq: 2
  batch_size: 128
  init_steps: 1000
  updates_per_step: 1
  aux:
    name: s2r
    n_views: 2
    objective: mceb
    predict: both
    latent_dim: 50
    hidden_dim: 256
    targets: encoder
    learn_predictor_std: false
    lr: 0.001
    beta1: 0.9
    beta:
      start: 0.0001
      end: 0.01
      length: 100000
      per_view: null
      update_every: 1000
setting:
  name: default
  background: null
trainer:
  accelerator: auto
  devices: 1
  num_nodes: 1
  strategy: auto
  precision: bf16-mixed
  channels_last: null
  compile: 'off'
  deterministic: false
  matmul_precision: highest
  threads: auto
logger:
  tensorboard: true
  csv: true
  log_every: 100
  progress: true
  progress_every_s: 300.0
  wandb: null
seed: 3
steps: 100000
run_dir: /root/s2r-runs/campaign/cartpole_swingup/s2r+shared_crop/default/bf16-mixed/seed_3
resume: auto
allow_config_change: false
env:
  image_size: 100
  frame_stack: 3
  episode_length: 1000
  camera_id: null
replay:
  capacity: 100000
  storage: auto
  n_step: 1
eval:
  every: 10000
  episodes: 10
  seed_offset: 100000
  video: true
  target_return: null
checkpoint:
  every: 10000
  keep_last: 3
  save_best: false
preset: {}

# @package _global_
# Smoke test: the whole pipeline (collection, every optimiser, evaluation, checkpoints) in well
# under 3 minutes on 2 CPU cores for any agent and setting. Not a learning run: small frames,
# short episodes, tiny networks. Override anything on the command line as usual.
steps: 1000                  # ENV steps
env:
  image_size: 64             # smaller render (the paper's is 100) so a frame costs less here
  episode_length: 250        # ENV steps per episode
replay:
  capacity: 2000
agent:
  image_size: null
  crop_size: 56              # 64 -> 56 crop keeps RAD's ratio (100 -> 84) roughly
  hidden_dim: 64
  batch_size: 16
  init_steps: 40             # POLICY steps
eval:
  every: 500                 # ENV steps
  episodes: 1
checkpoint:
  every: 500                 # ENV steps: at least one periodic checkpoint before the end
trainer:
  deterministic: true
logger:
  log_every: 10

# @package _global_
# Smoke test: the whole pipeline (collection, every optimiser, evaluation, checkpoints) in well
# under 3 minutes on 2 CPU cores for any agent and setting. Not a learning run: the paper's
# frames (100x100, crop 84: rendering costs the same at smaller sizes here), short episodes,
# small networks and batches. Override anything on the command line as usual.
steps: 1000                  # ENV steps
# its own tree: a smoke run never takes the folder the real run of the same task / agent / seed needs
run_dir: runs/smoke/${task.name}/${agent.name}/${setting.name}/seed_${seed}${s2r_sweep_suffix:}
env:
  episode_length: 250        # ENV steps per episode
replay:
  capacity: 2000
agent:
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

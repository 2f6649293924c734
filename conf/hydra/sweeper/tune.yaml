# make tune: an Optuna (TPE) search over a short budget, maximising the final evaluation's mean
# return (what the training entry point returns). Needs the `tune` extra (hydra-optuna-sweeper).
# Each trial is a training run with its own run_dir (the sampled values are appended to the path).
# The search space below suits S2R. An override cannot take keys out of it (Hydra merges into
# params), so for another agent copy this file under a name of your own, DIR/hydra/sweeper/NAME.yaml,
# with its own params, and run `python -m s2r_lightning.train -m --config-dir DIR hydra/sweeper=NAME ...`.
defaults:
  - optuna

direction: maximize
study_name: s2r_tune
n_trials: 20
n_jobs: 1                    # trials one after another (two training runs at once thrash 2 cores)
sampler:
  seed: 1                    # the sampler's own seed: the same search replays
params:
  agent.critic_lr: tag(log, interval(1.0e-4, 3.0e-3))
  agent.aux.beta.end: tag(log, interval(1.0e-3, 1.0e-1))

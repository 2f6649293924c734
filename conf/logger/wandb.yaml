# The default files (TensorBoard, metrics.csv, progress lines) plus Weights & Biases, with env
# steps as every curve's x-axis. Needs the optional extra: pip install '.[wandb]'.
# Offline by default: nothing leaves the machine; upload a run later with
#   wandb sync <run_dir>/wandb/offline-run-*
defaults:
  - default
  - _self_
wandb:
  project: s2r-lightning     # W&B project the run belongs to
  entity: null               # W&B user or team (null: the default entity of the logged-in user)
  # offline: files under `dir` only, upload later with `wandb sync` | online: streams to the
  # server, only when asked for explicitly (logger.wandb.mode=online) and after `wandb login` |
  # disabled: W&B calls do nothing
  mode: offline
  group: null                # runs shown together (null: <task>/<agent>/<setting>, the seeds of one config)
  tags: []                   # labels to filter runs by, e.g. [ablation, v2]
  name: null                 # the run's display name (null: the run_dir's name, e.g. seed_1)
  dir: null                  # where wandb writes its files (null: run_dir, so they stay with the run: run_dir/wandb/)

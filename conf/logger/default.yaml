# Where rows go: run_dir/metrics.csv (one row per log event, with env_step) and TensorBoard.
tensorboard: true            # TensorBoard event files in run_dir/tensorboard
csv: true                    # run_dir/metrics.csv
log_every: 100               # UPDATES between training-metric rows (averaged over them)
progress: true               # one-line progress in env steps of the budget
progress_every_s: 5.0        # seconds between progress lines

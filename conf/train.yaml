# s2r-lightning: root config. Compose with groups, override with key=value:
#   python -m s2r_lightning.train task=cheetah_run agent=rad seed=3 steps=500000
# Units: "env steps" are simulator steps (policy steps x action repeat; the paper's 100k / 500k);
# "policy steps" are agent decisions; "updates" are gradient updates.
defaults:
  - train_schema             # typed schema (s2r_lightning/schema.py): wrong types fail at composition
  - task: cup_catch          # which DMControl task (task/*.yaml, or any domain_task of the suite)
  - agent: s2r               # s2r, its ablations and every baseline: one file each in agent/*.yaml
  - setting: default         # default | image | video backgrounds (paper Sec. 5.1)
  - trainer: default         # Lightning Trainer: devices, strategy, precision
  - logger: default          # TensorBoard + CSV, progress reporting
  - _self_
  - preset: none             # bundles of overrides applied last (e.g. smoke)
  - override hydra/job_logging: stdout   # no log file written outside run_dir

seed: 1                      # run seed: networks, env task randomness (+rank offset), buffer sampler
steps: 100000                # training budget in ENV steps, summed over all ranks (DMControl-100k)
# everything the run writes. In a -m sweep, the overrides that change what a job computes are
# appended (e.g. .../seed_1/agent.batch_size=256; not task / agent / setting / seed, already in the
# path, nor the budget, cadences, logging or threads: hydra.job.config below), so every job gets
# its own directory.
run_dir: runs/${task.name}/${agent.name}/${setting.name}/seed_${seed}${s2r_sweep_suffix:}
resume: null                 # null: new run (refused if run_dir holds checkpoints) | last | auto (newest loadable checkpoint, else afresh: for requeues) | a checkpoint path
allow_config_change: false   # resume even if task/agent/hyperparameters differ (dangerous; shapes must match)

env:
  image_size: 100            # rendered frame size in pixels before the crop (RAD: 100)
  frame_stack: 3             # frames stacked per observation (3 -> 9 channels)
  episode_length: 1000       # episode time limit in ENV steps (a truncation: the value bootstraps)
  camera_id: null            # null: camera 0 (2 for quadruped); else a MuJoCo camera id

replay:
  capacity: 100000           # frame slots (~ transitions; each episode start takes one extra slot)
  storage: auto              # auto (device on GPU, ram on CPU) | ram | memmap (in run_dir) | device
  n_step: 1                  # n-step returns (the paper: 1)

eval:
  every: 10000               # evaluate every this many ENV steps (at 0 and the end too; those due
                             # in the random-action warm-up are played once, at the first update)
  episodes: 10               # deterministic episodes per evaluation (RAD: 10)
  seed_offset: 100000        # eval env seed = seed + seed_offset (separate from training)
  video: true                # mp4 of the first episode in run_dir/videos + GIF in TensorBoard
  target_return: null        # a number: stop at the first evaluation whose mean return reaches it

checkpoint:
  every: 20000               # periodic checkpoint every this many ENV steps (and at the end)
  keep_last: 3               # step_*.ckpt files kept besides last.ckpt
  save_best: false           # true: also best.ckpt, the state at the best evaluation so far (a full checkpoint)

hydra:
  run:
    dir: .                   # the run directory is run_dir, created by us after validation
  sweep:                     # -m sweeps: Hydra's multirun.yaml goes here, not into the current directory
    dir: runs/_sweeps/${now:%Y-%m-%d_%H-%M-%S}-${s2r_pid:}   # the pid: two sweeps started in one second
    subdir: .
  output_subdir: null        # no .hydra/ folder: run_dir/config.yaml holds the resolved config
  job:
    chdir: false
    config:
      override_dirname:      # what s2r_sweep_suffix appends: the overrides not already in the path
        # trainer.threads is how fast, not what, a job computes (LAUNCHER=local sets it per job);
        # steps / eval.every / checkpoint.every: a later launch with a longer budget or another
        # cadence resumes the same runs (a sweep over these keys is refused: config.py)
        exclude_keys: [task, agent, setting, seed, run_dir, resume, preset, hydra/launcher, hydra.launcher, logger, trainer.threads,
                       steps, eval.every, checkpoint.every]

# The benchmark campaign's plan (benchmarks/campaign.py): jobs in priority order. A job already in
# the ledger (benchmarks/results) is skipped, an unfinished one resumed, the next one started.
# Units: steps are ENV steps (policy steps x action repeat), the true DMControl-100k budget.
defaults:
  steps: 100000
  precision: auto          # the machine's: bf16-mixed where bf16 is native, else 32-true
  eval_every: 10000        # env steps between evaluations (and at 0 and the end)
  eval_episodes: 10
  checkpoint_every: 10000  # a kill loses at most this many env steps
jobs_at_a_time: auto       # from the measurements of this machine class in benchmarks/concurrency/ (1 if none):
                           # `python benchmarks/concurrency.py --record` measures a machine
variants:                  # named override sets; a variant's runs are their own ledger group
  independent_crop: [agent.share_next_crop=false]   # s'_j cropped at its own random offset (RAD's convention)
jobs:
  # 1. cartpole_swingup, S2R against RAD, seeds 1-5, interleaved so a partial campaign stays paired
  - {task: cartpole_swingup, agent: s2r, seed: 1}
  - {task: cartpole_swingup, agent: rad, seed: 1}
  # RAD's seeds 3-4 ahead of S2R's: a RAD run takes about half an S2R run's time, so on a slow CPU
  # it finishes within a shorter stretch of machine time; with --stop-after the campaign starts the
  # first job expected to finish in time. A started job is resumed where it stands when its turn comes.
  - {task: cartpole_swingup, agent: rad, seed: 3}
  - {task: cartpole_swingup, agent: rad, seed: 4}
  - {task: cartpole_swingup, agent: s2r, seed: 2}
  - {task: cartpole_swingup, agent: rad, seed: 5}
  - {task: cartpole_swingup, agent: rad, seed: 2}
  # 2. the next-latent target's crop, paired by seed: S2R's default crops s'_j at s_j's offset
  # (docs/fidelity.md has the A/B that chose it); independent crops, RAD's convention, as the variant
  - {task: cartpole_swingup, agent: s2r, variant: independent_crop, seed: 1}
  - {task: cartpole_swingup, agent: s2r, seed: 3}
  - {task: cartpole_swingup, agent: s2r, variant: independent_crop, seed: [2, 3]}
  - {task: cartpole_swingup, agent: s2r, seed: 4}
  - {task: cartpole_swingup, agent: s2r, seed: 5}
  # 3. the main command's task
  - {task: cup_catch, agent: s2r, seed: 1}
  - {task: cup_catch, agent: rad, seed: 1}
  - {task: cup_catch, agent: s2r, seed: 2}
  - {task: cup_catch, agent: rad, seed: 2}
  - {task: cup_catch, agent: s2r, seed: 3}
  - {task: cup_catch, agent: rad, seed: 3}
  # 5. distracting backgrounds (paper Sec. 5.1), evaluated in the setting during training; the final
  # checkpoint then on the held-out evaluation photographs and on the default background
  - {task: cartpole_swingup, agent: s2r, setting: image, seed: 1, generalise: [image, default]}
  - {task: cartpole_swingup, agent: rad, setting: image, seed: 1, generalise: [image, default]}
  # 6. if time remains
  - {task: walker_walk, agent: s2r, seed: 1}
  - {task: walker_walk, agent: rad, seed: 1}

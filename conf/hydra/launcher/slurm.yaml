# Cluster sweeps through hydra-submitit-launcher (pip install '.[slurm]'): one SLURM job per
# combination, e.g.
#   python -m s2r_lightning.train -m hydra/launcher=slurm task=cup_catch,walker_walk agent=s2r,rad \
#       seed='range(1,6)' resume=auto hydra.launcher.partition=gpu
# resume=auto makes a requeued job (timeout, preemption: max_num_timeout) continue from its newest
# checkpoint instead of starting over; each job's run_dir differs by task / agent / seed.
defaults:
  - submitit_slurm
timeout_min: 1440            # minutes per job (a longer run requeues and resumes)
max_num_timeout: 5           # requeues after a timeout
tasks_per_node: 1            # one training process per job (use trainer.devices for DDP)
gpus_per_node: 1
cpus_per_task: 8             # rendering + the learner
mem_gb: 48                   # the paper's replay is ~3 GB per run, plus checkpoint writes
signal_delay_s: 120          # the SIGUSR2 notice before the time limit
submitit_folder: ${hydra.sweep.dir}/.submitit/%j

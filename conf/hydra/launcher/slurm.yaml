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
# One training process per job. Data-parallel jobs: Lightning runs one rank per SLURM task, so
# tasks_per_node = gpus_per_node = trainer.devices (and nodes = trainer.num_nodes); a run whose
# ranks do not match SLURM's tasks is refused before it starts.
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8             # rendering + the learner
mem_gb: 48                   # the paper's replay is ~3 GB per run, plus checkpoint writes
signal_delay_s: 120          # the SIGUSR2 notice before the time limit
submitit_folder: ${hydra.sweep.dir}/.submitit/%j

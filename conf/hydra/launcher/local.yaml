# The same sweep on this machine through submitit's local executor (one subprocess per job, run
# concurrently): `make sweep LAUNCHER=local ...`. Two cores: keep sweeps small here.
defaults:
  - submitit_local
timeout_min: 1440
gpus_per_node: 0
cpus_per_task: 1
tasks_per_node: 1
submitit_folder: runs/_sweeps/${now:%Y-%m-%d_%H-%M-%S}/.submitit/%j

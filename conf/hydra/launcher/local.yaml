# The same sweep on this machine through submitit's local executor (one subprocess per job, all
# run concurrently): `make sweep LAUNCHER=local ...`. Every job starts at once: keep a sweep within
# the machine's cores (each job gets `cpus_per_task` threads).
defaults:
  - submitit_local
timeout_min: 1440
# GPUs of the sweep: submitit sets every job's CUDA_VISIBLE_DEVICES to 0..N-1 (with 0, to "": no
# GPU at all); each job then keeps group (job number mod N / trainer.devices) of them
# (s2r_lightning/sweep_gpus.py). `make sweep` sets S2R_LOCAL_GPUS to the GPUs of this machine
# (GPUS=); a plain `python -m s2r_lightning.train -m hydra/launcher=local` reads it too.
gpus_per_node: ${oc.env:S2R_LOCAL_GPUS,0}
cpus_per_task: 1             # what each job may use: `make sweep` sets trainer.threads to it
tasks_per_node: 1
submitit_folder: ${hydra.sweep.dir}/.submitit/%j

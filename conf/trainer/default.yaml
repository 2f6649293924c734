# Lightning Trainer arguments (the fit length comes from `steps`, never from max_steps).
accelerator: auto            # auto | cpu | gpu
devices: 1                   # processes / GPUs per node; >1 with strategy=ddp: one env + buffer per rank
num_nodes: 1                 # nodes (SLURM / torchrun cluster environments)
strategy: auto               # auto | ddp | ddp_spawn
precision: 32-true           # numeric precision
deterministic: false         # true: deterministic kernels (bit-exact reruns on the CPU)

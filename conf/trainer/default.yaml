# Lightning Trainer arguments (the fit length comes from `steps`, never from max_steps).
accelerator: auto            # auto | cpu | gpu (cuda: the same)
devices: 1                   # processes / GPUs per node; >1 with strategy=ddp: one env + buffer per rank
num_nodes: 1                 # nodes (SLURM / torchrun cluster environments)
strategy: auto               # auto | ddp (auto with devices > 1 or num_nodes > 1: ddp)
# 32-true | bf16-mixed | auto. bf16-mixed = the ENCODERS' convs and fc in bf16 (fp32 master weights,
# Adam state, EMA targets, log_alpha, LayerNorm, Q / actor / S2R MLPs, TD targets, every loss and
# the MCEB KL / log-likelihoods stay fp32: they gain little from bf16 and the TD target moved ~3.5 %
# when the MLPs ran in it). auto = bf16-mixed where bf16 is native (CPU AMX / AVX512-BF16, CUDA
# compute capability >= 8), else 32-true. See s2r_lightning/precision.py and docs/benchmarks.md.
precision: 32-true
channels_last: null          # NHWC convolutions: null = with bf16-mixed only | true | false (docs/benchmarks.md)
# torch.compile of the update (s2r_lightning/compilation.py): off | encoder (the conv trunks) |
# update (the trunks and each loss's forward as one graph). Each graph compiles once per process
# at its first call (10-30 s on a CPU; needs a C++ compiler). On a 2-core AVX2 EPYC in fp32 no
# mode was faster than eager beyond the run-to-run noise (docs/benchmarks.md); GPUs: not measured.
compile: "off"             # quoted: YAML 1.1 reads a bare off as false
deterministic: false         # true: deterministic kernels (bit-exact reruns on the CPU); false: cuDNN picks its fastest
                             # convolution algorithms by timing them (cudnn.benchmark) on a GPU
# fp32 matrix products on GPUs with tensor cores: highest (true fp32) | high (TF32, ~10 bits of
# mantissa) | medium (bf16 products); torch.set_float32_matmul_precision. No effect on CPUs.
matmul_precision: highest
# torch intra-op threads of this process. auto: the cores in its CPU affinity divided by the jobs
# sharing them (S2R_JOBS_SHARING_CPUS, set by the campaign), at least 1. `make sweep LAUNCHER=local`
# sets it to the launcher's cpus_per_task. Processes with a thread per core each spin against each
# other on a shared CPU.
threads: auto

"""How many intra-op threads torch may use in one training process.

On a small shared CPU, torch's default (one thread per core) lets several processes spin against
each other: two runs with default threads on 2 cores each ran ~3x slower than alone, two with one
thread each ~1.8x. `trainer.threads=auto` therefore takes the cores this process may run on (its
CPU affinity, which `taskset`, SLURM and containers narrow) divided by the jobs that share them.
A launcher that starts several jobs on one machine says how many share through the environment
variable `S2R_JOBS_SHARING_CPUS` (the campaign sets it); `make sweep LAUNCHER=local` passes
`trainer.threads` from the launcher's `cpus_per_task` instead.
"""

from __future__ import annotations

import os

SHARING_ENV = "S2R_JOBS_SHARING_CPUS"


def affinity_cores() -> int:
    """Cores this process may be scheduled on (falls back to os.cpu_count() off Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def jobs_sharing() -> int:
    """Jobs sharing this process's cores, from S2R_JOBS_SHARING_CPUS (1 when unset)."""
    raw = os.environ.get(SHARING_ENV, "").strip()
    if not raw:
        return 1
    if not raw.isdigit() or int(raw) < 1:
        raise ValueError(f"{SHARING_ENV}={raw!r} is invalid; allowed: an integer >= 1 (jobs sharing the cores)")
    return int(raw)


def resolve(value: object, local_ranks: int = 1) -> int:
    """`trainer.threads` -> a thread count. `auto`: affinity cores // (jobs sharing them x this
    job's processes on this machine, e.g. CPU DDP ranks), at least 1."""
    if value == "auto":
        return max(1, affinity_cores() // (jobs_sharing() * max(1, local_ranks)))
    return int(value)  # config.validate has checked it is an integer >= 1


def apply(value: object, local_ranks: int = 1) -> int:
    """Set torch's intra-op threads from `trainer.threads`; return the count set. OMP_NUM_THREADS
    says it too: Lightning's DDP launcher otherwise resets rank 0 to cores // ranks, and the
    ranks it starts inherit the value."""
    import torch

    n = resolve(value, local_ranks)
    os.environ["OMP_NUM_THREADS"] = str(n)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n

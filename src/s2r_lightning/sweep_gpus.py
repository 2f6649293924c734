"""A GPU group of its own for each job of a local sweep.

submitit's local launcher starts every job of a sweep at once and shows each of them all the GPUs
it was given (CUDA_VISIBLE_DEVICES=0..N-1), so jobs with `trainer.devices=1` would all train on
GPU 0 beside N-1 idle ones. Job k keeps group k mod (N // devices) of them instead; more jobs than
groups share groups round robin. A sweep started with CUDA_VISIBLE_DEVICES of its own (`make
sweep` hands it on as S2R_LOCAL_VISIBLE) keeps to those GPUs. Done in the job's process before CUDA starts (it reads the
variable once, at its first use).
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from typing import Any


def job_gpus(visible: list[str], devices: int, job_num: int) -> list[str]:
    """The `devices` GPUs of `visible` for sweep job `job_num` (all of them when no narrower group
    fits: devices < 1, or no more GPUs than devices)."""
    if devices < 1 or len(visible) <= devices:
        return visible
    group = job_num % (len(visible) // devices)
    return visible[group * devices:(group + 1) * devices]


def parent_gpus(visible: list[str], environ: MutableMapping[str, str]) -> list[str]:
    """submitit numbers a job's GPUs 0..N-1 whatever the sweep's own CUDA_VISIBLE_DEVICES was;
    `make sweep` passes that list as S2R_LOCAL_VISIBLE, and index i means its i-th GPU. Without
    it (or where the indices do not fit it), `visible` as it is."""
    parent = [d.strip() for d in environ.get("S2R_LOCAL_VISIBLE", "").split(",") if d.strip()]
    if not parent or not all(v.isdigit() and int(v) < len(parent) for v in visible):
        return visible
    return [parent[int(v)] for v in visible]


def _local_sweep_job() -> int | None:
    """This process's job number when it is a job of a -m sweep run by submitit's local launcher."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode
    except ImportError:
        return None
    if not HydraConfig.initialized():
        return None
    hc = HydraConfig.get()
    target = str(hc.launcher.get("_target_", ""))
    if hc.mode != RunMode.MULTIRUN or "submitit" not in target or not target.endswith("LocalLauncher"):
        return None
    return int(hc.job.num)


def pin_local_sweep_job(cfg: Any, environ: MutableMapping[str, str] = os.environ,
                        job_num: int | None = None) -> str | None:
    """Narrow CUDA_VISIBLE_DEVICES to this local sweep job's group; the notice line, or None when
    nothing changed (not such a job, trainer.devices not a count, or nothing to narrow).
    `job_num` defaults to Hydra's job number when the local launcher runs this process."""
    job = _local_sweep_job() if job_num is None else job_num
    if job is None:
        return None
    visible = [d.strip() for d in environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if d.strip()]
    physical = parent_gpus(visible, environ)
    devices = cfg.trainer.devices
    count = isinstance(devices, int) and not isinstance(devices, bool)
    chosen = job_gpus(physical, devices, job) if count else physical
    if chosen == visible:
        return None
    environ["CUDA_VISIBLE_DEVICES"] = ",".join(chosen)
    return (f"[sweep] job {job} trains on GPU {','.join(chosen)} of {','.join(visible)} "
            f"(CUDA_VISIBLE_DEVICES; trainer.devices={devices})")

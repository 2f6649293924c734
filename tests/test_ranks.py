"""Rank layouts that would hang or shrink without a word are refused before a run starts."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from s2r_lightning import fit
from s2r_lightning.config import ConfigError

SLURM_VARS = ("SLURM_NTASKS", "SLURM_NTASKS_PER_NODE", "SLURM_NNODES", "SLURM_JOB_NAME", "LOCAL_RANK",
              "WORLD_SIZE", "GROUP_RANK", "ROLE_RANK", "LOCAL_WORLD_SIZE", "TORCHELASTIC_RUN_ID")


def trainer(**kw: object):
    return OmegaConf.create({"accelerator": "auto", "devices": 1, "num_nodes": 1, **kw})


@pytest.fixture
def cpu_only(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    for var in SLURM_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(fit, "_device", lambda t: torch.device("cpu"))
    monkeypatch.setattr(fit, "_in_multirun", lambda: False)
    return monkeypatch


def test_plain_layouts_pass(cpu_only: pytest.MonkeyPatch) -> None:
    fit._check_ranks(trainer())
    fit._check_ranks(trainer(accelerator="cpu", devices=2))  # CPU DDP, asked for by name


@pytest.mark.parametrize(("kw", "needle"), [
    ({"devices": 4}, r"^trainer\.devices=4 is invalid with trainer\.accelerator=auto on a machine where torch sees no CUDA GPU"),
    ({"num_nodes": 2}, r"^trainer\.num_nodes=2 is invalid outside a cluster launch"),
])
def test_what_would_hang_or_run_on_cpu_processes_is_refused(cpu_only: pytest.MonkeyPatch, kw: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        fit._check_ranks(trainer(**kw))


def test_several_ranks_in_a_sweep_job_outside_slurm_are_refused(cpu_only: pytest.MonkeyPatch) -> None:
    cpu_only.setattr(fit, "_in_multirun", lambda: True)
    fit._check_ranks(trainer(accelerator="cpu"))  # one rank per job: fine
    with pytest.raises(ConfigError, match=r"^trainer\.devices=2 \(2 ranks\) is invalid in a -m sweep job outside SLURM"):
        fit._check_ranks(trainer(accelerator="cpu", devices=2))


def test_ranks_must_match_slurms_tasks(cpu_only: pytest.MonkeyPatch) -> None:
    cpu_only.setenv("SLURM_NTASKS", "2")
    cpu_only.setenv("SLURM_JOB_NAME", "train")
    cpu_only.setenv("SLURM_NTASKS_PER_NODE", "1(x2)")
    cpu_only.setenv("SLURM_NNODES", "2")
    cpu_only.setattr(fit, "_in_multirun", lambda: True)  # a submitit job: SLURM decides, not the sweep rule
    fit._check_ranks(trainer(accelerator="cpu", num_nodes=2))
    with pytest.raises(ConfigError, match=r"^trainer\.devices=4 \(4 rank\(s\) per node\) is invalid with SLURM's 1 task\(s\) per node"):
        fit._check_ranks(trainer(accelerator="cpu", devices=4, num_nodes=2))
    with pytest.raises(ConfigError, match=r"^trainer\.num_nodes=1 is invalid with SLURM's 2 node\(s\)"):
        fit._check_ranks(trainer(accelerator="cpu"))
    cpu_only.setenv("SLURM_JOB_NAME", "interactive")  # salloc + a plain launch: not SLURM's ranks
    cpu_only.setattr(fit, "_in_multirun", lambda: False)
    fit._check_ranks(trainer(accelerator="cpu", devices=2))


def test_derived_seeds_count_the_gpus_of_devices_auto(cpu_only: pytest.MonkeyPatch) -> None:
    # validate counts devices=auto as one rank; with 8 GPUs rank 7 runs with seed + 7000
    from s2r_lightning.config import RANK_SEED_STRIDE, SEED_LIMIT

    cfg = OmegaConf.create({"seed": SEED_LIMIT - 5 * RANK_SEED_STRIDE, "eval": {"seed_offset": 1},
                            "trainer": trainer(devices="auto")})
    fit._check_derived_seeds(cfg)  # no GPU: one rank, below the limit
    cpu_only.setattr(fit, "_device", lambda t: torch.device("cuda"))
    cpu_only.setattr(torch.cuda, "device_count", lambda: 8)
    with pytest.raises(ConfigError, match=r"^seed=4294962296 is invalid with eval\.seed_offset=1 and 8 rank\(s\) \(trainer\.devices=auto: the GPUs torch sees\): derived seeds reach 4294969296"):
        fit._check_derived_seeds(cfg)
    cfg.seed = SEED_LIMIT - 8 * RANK_SEED_STRIDE
    fit._check_derived_seeds(cfg)

"""compare: two run directories are identical only with the same rows, counters and parameters."""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from s2r_lightning.compare import first_difference


def fake_run(d: Path, state: dict[str, torch.Tensor], updates: int = 10) -> Path:
    (d / "checkpoints").mkdir(parents=True)
    with (d / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerows([["env_step", "train/critic_loss", "perf/env_steps_per_s"], [100, 0.5, 12.0]])
    torch.save({"counters": {"updates": updates}, "state_dict": state}, d / "checkpoints" / "last.ckpt")
    return d


def test_runs_differ_by_a_parameter_a_missing_module_or_a_counter(tmp_path: Path) -> None:
    w = {"critic.w": torch.ones(2)}
    a = fake_run(tmp_path / "a", w)
    assert first_difference(a, fake_run(tmp_path / "same", {"critic.w": torch.ones(2)})) is None
    assert first_difference(a, fake_run(tmp_path / "w", {"critic.w": torch.zeros(2)})) == "parameter critic.w differs"
    # B has everything A has and an aux module more: not the same experiment
    extra = fake_run(tmp_path / "extra", {**w, "aux.head": torch.ones(1)})
    assert first_difference(a, extra) == "parameters: 1 only in B, e.g. aux.head"
    assert first_difference(extra, a) == "parameters: 1 only in A, e.g. aux.head"
    assert first_difference(a, fake_run(tmp_path / "n", w, updates=11)).startswith("counters:")

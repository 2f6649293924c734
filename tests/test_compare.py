"""compare: two run directories are identical only with the same rows, counters and parameters."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from s2r_lightning.compare import first_difference, main


def fake_run(d: Path, state: dict[str, torch.Tensor], updates: int = 10) -> Path:
    (d / "checkpoints").mkdir(parents=True)
    with (d / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerows([["env_step", "train/critic_loss", "perf/env_steps_per_s"], [100, 0.5, 12.0]])
    torch.save({"counters": {"updates": updates}, "run_config": {}, "state_dict": state}, d / "checkpoints" / "last.ckpt")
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


def test_a_damaged_metrics_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = fake_run(tmp_path / "a", {"w": torch.ones(1)})
    b = fake_run(tmp_path / "b", {"w": torch.ones(1)})
    (b / "metrics.csv").write_bytes(b"env_step\n\xff\xfe\x00\n")  # not UTF-8
    with pytest.raises(SystemExit) as ex:
        main([str(a), str(b)])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and err.startswith("error: cannot read the runs to compare (UnicodeDecodeError") and err.count("\n") == 1

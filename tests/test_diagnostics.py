"""Training diagnostics per evaluation interval: the means the ledger keeps, and S2R's
next-latent table the report builds from them."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from s2r_lightning import diagnostics, ledger
from s2r_lightning.report import next_latent_lines, report, scan

NLL, MARGINAL = "train/s2r/joint_nll_latent", "train/s2r/joint_nll_latent_marginal"
COLUMNS = ["env_step", "eval/episode_return", "train/critic_loss", NLL, MARGINAL, "train/episode_return"]


def write_metrics(path: Path, rows: list[list[object]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows(rows)


def test_interval_means_skip_episodes_and_keep_the_later_row_of_a_resumed_step(tmp_path: Path) -> None:
    metrics = tmp_path / "metrics.csv"
    write_metrics(metrics, [
        [0, 10.0, "", "", "", ""],  # an evaluation row: no training metrics
        [400, "", 2.0, 50.0, 48.0, ""],
        [800, "", 4.0, 46.0, 48.0, ""],
        [800, "", "", "", "", 123.0],  # an episode's return: train.csv's, not a diagnostic
        [1200, "", 9.0, "nan", 47.0, ""],  # trained before a kill ...
        [1200, "", 6.0, 44.0, 47.0, ""],  # ... and again after the resume: this row stands
        [1600, "", 8.0, "", "", ""],
    ])
    wins = diagnostics.window_means(metrics, [0.0, 800.0, 1600.0])
    assert [w["env_step"] for w in wins] == [800.0, 1600.0]  # nothing was trained before step 0
    assert wins[0] == {"env_step": 800.0, "rows": 2.0, "train/critic_loss": 3.0, NLL: 48.0, MARGINAL: 48.0}
    assert wins[1]["train/critic_loss"] == pytest.approx(7.0) and wins[1][NLL] == 44.0 and wins[1]["rows"] == 2.0
    assert "train/episode_return" not in wins[0]
    diagnostics.write(tmp_path / "d.csv", wins)
    assert diagnostics.read(tmp_path / "d.csv") == wins
    assert diagnostics.read(tmp_path / "missing.csv") == []


def fake_run(run_dir: Path, nll_start: float, nll_end: float) -> Path:
    run_dir.mkdir(parents=True)
    OmegaConf.save(OmegaConf.create({"steps": 1600, "seed": 1, "task": {"name": "cartpole_swingup", "action_repeat": 8},
                                    "agent": {"name": "s2r"}, "setting": {"name": "default"}}), run_dir / "config.yaml")
    with (run_dir / "eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", "updates", "episodes", "return_mean"])
        w.writerows([[0, 0, 0, 20.0], [800, 90, 1, 100.0], [1600, 190, 2, 300.0]])
    write_metrics(run_dir / "metrics.csv", [[400, "", 1.0, nll_start, 48.0, ""], [1200, "", 1.0, nll_end, 47.5, ""]])
    return run_dir


def test_the_ledger_keeps_diagnostics_and_the_report_shows_the_next_latent_gap(tmp_path: Path) -> None:
    results = tmp_path / "results"
    key = ledger.Key("cartpole_swingup", "s2r", 1)
    dest = ledger.record(fake_run(tmp_path / "run", 48.5, 40.0), results, key, command=["train"], overrides=[],
                         repo=tmp_path, precision="32-true")
    rows = diagnostics.read(dest / ledger.DIAGNOSTICS_CSV)
    assert [(r["env_step"], r[NLL]) for r in rows] == [(800.0, 48.5), (1600.0, 40.0)]
    lines = next_latent_lines(scan(results))
    assert lines[2] == ("| cartpole_swingup / s2r / default | 1 | 0k | 48.50 | 48.00 | -0.50 | - | - "
                        "| 1k | 40.00 | 47.50 | +7.50 | - | - |")
    docs = tmp_path / "b.md"
    docs.write_text("<!-- results:begin -->\n<!-- results:end -->\n")
    report(results, tmp_path / "out", [1600], reps=20, docs=docs)
    assert "S2R's next-latent prediction" in docs.read_text() and "+7.50" in docs.read_text()
    # a run directory gives the same table, computed from its metrics.csv
    assert next_latent_lines(scan(tmp_path / "run")) == lines

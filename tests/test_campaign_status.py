"""`campaign.py status`: a job's state (done / running / partial / pending), its last evaluation,
its training rate after the warm-up and the hours left, read from the run directory alone."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest
from helpers import load_benchmark

camp = load_benchmark("campaign")


def write_csv(path: Path, rows: list[dict[str, object]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r})
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def fake_run(run_dir: Path) -> None:
    """A run 30k env steps in: a warm-up of 8k env steps at 50 env steps/s, then learning at 5."""
    write_csv(run_dir / "eval.csv", [
        {"env_step": 0, "updates": 0, "return_mean": 1.1, "elapsed_s": 0.0},
        {"env_step": 10000, "updates": 250, "return_mean": 87.5, "elapsed_s": 560.0},
        {"env_step": 20000, "updates": 1500, "return_mean": 99.5, "elapsed_s": 2560.0},
        {"env_step": 30000, "updates": 2750, "return_mean": 201.2, "elapsed_s": 4560.0},
    ])
    rows: list[dict[str, object]] = [{"env_step": s, "perf/elapsed_s": s / 50.0, "perf/env_steps_per_s": 50.0}
                                     for s in range(800, 8001, 800)]
    rows += [{"env_step": s, "updates": (s - 8000) // 8, "perf/elapsed_s": 160.0 + (s - 8000) / 5.0,
              "perf/env_steps_per_s": 5.0} for s in range(8800, 30001, 400)]
    for i in range(2, 16):  # 14 of the window's 26 rows span a pause (test runs beside the campaign)
        rows[-i]["perf/env_steps_per_s"] = 0.1 * i
    rows[-9]["perf/env_steps_per_s"] = 2.0  # one that spans an evaluation
    write_csv(run_dir / "metrics.csv", rows)


def job(name: str = "cartpole_swingup/s2r/default/seed_2") -> object:
    """The repository plan's job of that name (100k env steps)."""
    jobs, _ = camp.load_plan(camp.DEFAULT_PLAN)
    return next(j for j in jobs if j.name == name)


def test_pace_is_the_learning_rate_not_the_warm_up_nor_a_pause(tmp_path: Path) -> None:
    run = tmp_path / "run"
    fake_run(run)
    p = camp.pace(run, 100_000)
    assert p["last_eval"] == {"env_step": 30000, "return": 201.2}
    assert p["env_steps_per_s"] == pytest.approx(5.0, rel=1e-6)
    assert p["hours_left"] == pytest.approx(70_000 / 5.0 / 3600, abs=0.01)


def test_pace_of_a_run_in_its_warm_up_has_no_rate(tmp_path: Path) -> None:
    run = tmp_path / "run"
    write_csv(run / "metrics.csv", [{"env_step": s, "perf/elapsed_s": s / 50.0, "perf/env_steps_per_s": 50.0}
                                    for s in (800, 1600)])
    write_csv(run / "eval.csv", [{"env_step": 0, "updates": 0, "return_mean": 1.0, "elapsed_s": 0.0}])
    assert camp.pace(run, 100_000) == {"last_eval": {"env_step": 0, "return": 1.0}}


def test_status_tells_running_from_partial_and_prints_the_pace(tmp_path: Path, monkeypatch) -> None:
    root, results = tmp_path / "root", tmp_path / "results"
    j = job()
    run = root / "cartpole_swingup" / "s2r" / "default" / "32-true" / "seed_2"
    fake_run(run)
    [row] = camp.status([j], root, results)
    assert row["state"] == "partial" and row["reached"] == 30000 and row["precision"] == "32-true"
    (root / camp.STATE).write_text(json.dumps({"pid": os.getpid(), "jobs": {j.name: 1}, "run_dirs": {j.name: str(run)}}))
    monkeypatch.setattr(camp, "_runs", lambda pid, marker: pid == os.getpid() and marker == "campaign.py")
    [row] = camp.status([j], root, results)
    assert row["state"] == "running"
    line = camp.status_line(row)
    assert "running" in line and "eval 201.2 at 30000" in line and "5.0 env steps/s, about 3.9 h to go" in line
    monkeypatch.setattr(camp, "_runs", lambda pid, marker: False)  # the campaign died: its job is partial
    assert camp.status([j], root, results)[0]["state"] == "partial"


def test_status_of_a_job_not_started_is_pending(tmp_path: Path) -> None:
    [row] = camp.status([job()], tmp_path / "root", tmp_path / "results")
    assert row == {"job": job().name, "state": "pending", "reached": 0, "precision": None}
    assert camp.status_line(row).split() == [job().name, "pending", "0", "env", "steps"]

"""Hydra sweeps: every job its own run directory, nothing written into the current directory,
the submitit local launcher, and `make sweep`'s seed ranges."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

TINY_SWEEP = ["preset=smoke", "agent=rad", "task=cartpole_swingup", "steps=96", "env.episode_length=48",
              "agent.init_steps=4", "eval.every=96", "eval.episodes=1", "eval.video=false", "logger=quiet"]


def sweep(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s2r_lightning.train", "-m", *TINY_SWEEP, *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def run_dirs(root: Path) -> list[Path]:
    return sorted(p.parent for p in root.rglob("config.yaml"))


def test_a_hyperparameter_sweep_gives_every_job_its_own_run_dir(tmp_path: Path) -> None:
    proc = sweep(tmp_path, "agent.batch_size=8,16")
    assert proc.returncode == 0, proc.stderr[-2000:]
    dirs = run_dirs(tmp_path / "runs")
    assert len(dirs) == 2 and {d.name.split(",")[0] for d in dirs} == {"agent.batch_size=8", "agent.batch_size=16"}
    assert all((d / "checkpoints" / "last.ckpt").is_file() for d in dirs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]  # no multirun.yaml or .hydra here
    assert list((tmp_path / "runs" / "_sweeps").glob("*/multirun.yaml"))


def test_the_submitit_local_launcher_runs_a_seed_sweep(tmp_path: Path) -> None:
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    proc = sweep(tmp_path, "hydra/launcher=local", "seed=1,2", "resume=auto")
    assert proc.returncode == 0, proc.stderr[-2000:]
    dirs = run_dirs(tmp_path / "runs")
    assert [d.parent.name for d in dirs] == ["seed_1", "seed_2"]
    assert all((d / "checkpoints" / "last.ckpt").is_file() for d in dirs)
    again = sweep(tmp_path, "hydra/launcher=local", "seed=1,2", "resume=auto")  # a requeue: both resume
    assert again.returncode == 0, again.stderr[-2000:]


def test_sweeping_a_task_without_a_config_file_is_refused(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", "-m", "task=cup_catch,hopper_stand"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "'hopper_stand' cannot be swept" in proc.stderr


def test_make_sweep_turns_a_seed_range_into_hydra_syntax(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-n", "-s", "-C", str(repo), "sweep", "TASKS=cup_catch,walker_walk", "AGENTS=s2r,rad",
                          "SEEDS=1-5", "LAUNCHER=slurm", "STAMP="], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    line = " ".join(out.stdout.replace("\\\n", " ").split())
    for part in ("-m", "task=cup_catch,walker_walk", "agent=s2r,rad", "seed=range(1,6)", "hydra/launcher=slurm", "resume=auto"):
        assert part in line

"""The console: env-step progress with a phase rate and ETA, one line per evaluation, a summary."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from helpers import TINY


def _train_rad(tmp_path: Path, logging: list[str]) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    """A tiny RAD run through the CLI with `logging` in place of TINY's logger.progress: (process,
    stdout lines), after checking it succeeded and printed one line per evaluation."""
    args = [a for a in TINY if not a.startswith("logger.progress")] + logging + ["logger.progress_every_s=0.01"]
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", *args, "agent=rad", f"run_dir={tmp_path / 'run'}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert [ln.split(":")[0] for ln in lines if ln.startswith("eval at")] == [f"eval at env step {s}" for s in (0, 80, 160)]
    return proc, lines


def test_cli_prints_progress_eval_lines_and_a_summary(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc, lines = _train_rad(tmp_path, ["logger.progress=true"])
    progress = [ln for ln in lines if ln.startswith("env steps ")]
    assert progress and all("ETA" in ln and "elapsed" in ln for ln in progress)
    # the first line comes after the random phase: its rate would not predict the updates
    assert progress[0].endswith("ETA measuring")
    assert any(re.search(r"ETA \d+:\d\d:\d\d$", ln) for ln in progress[1:])
    assert lines[-1].startswith("done: 160 env steps | final eval") and str(run_dir) in lines[-1]
    noise = ("GPU available", "TPU available", "Tip:", "litlogger", "OpenGL_accelerate", "MuJoCo library version")
    assert not [ln for ln in (proc.stdout + proc.stderr).splitlines() if any(n in ln for n in noise)]


def test_quiet_logging_keeps_the_evaluation_lines_and_the_summary(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    _, lines = _train_rad(tmp_path, ["logger=quiet"])
    assert not [ln for ln in lines if ln.startswith("env steps ")]  # no progress lines
    assert lines[-1].startswith("done: 160 env steps | final eval") and str(run_dir) in lines[-1]


def test_eval_csv_tensorboard_hparams_and_no_counter_curves(tmp_path: Path) -> None:
    import csv

    from helpers import compose_cfg
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from s2r_lightning.train import train

    run_dir = tmp_path / "run"
    train(compose_cfg([*TINY, "agent=rad", f"run_dir={run_dir}", "eval.episodes=2"]))
    with (run_dir / "eval.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["env_step"]) for r in rows] == [0, 80, 160]
    assert all(len(r["returns"].split()) == 2 and int(r["n_episodes"]) == 2 for r in rows)
    acc = EventAccumulator(str(run_dir / "tensorboard"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert "eval/episode_return" in tags and not {"env_step", "updates", "episodes"} & set(tags)
    assert (run_dir / "tensorboard" / "hparams.yaml").read_text().count("agent.critic_lr") == 1


def test_help_offers_only_user_choices(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", "--help"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "_base" not in proc.stdout and "generic" not in proc.stdout
    assert "s2r_ema_targets" in proc.stdout and "any dm_control domain_task" in proc.stdout
    assert not list(tmp_path.iterdir())  # --help writes nothing

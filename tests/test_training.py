"""End-to-end training on tiny configs: counters, budget, logging contract, eval, checkpoints."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import TINY, compose_cfg

from s2r_lightning.train import train


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_rad_run_contract(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    cfg = compose_cfg([*TINY, "agent=rad", "task=cup_catch", f"run_dir={run_dir}"])
    out = train(cfg)
    c = out["counters"]
    # The stream ends exactly when the env-step budget is spent (160 env steps = 40 policy steps).
    assert c["env_steps"] == 160 and c["policy_steps"] == 40
    # One update per policy step once init_steps (10) random steps are collected.
    assert c["updates"] == 40 - 10 + 1
    assert c["episodes"] == 160 // 80
    rows = read_rows(run_dir / "metrics.csv")
    assert rows and all(r["env_step"] != "" for r in rows)  # every row carries env_step
    evals = [r for r in rows if r["eval/episode_return"] != ""]
    assert [float(r["env_step"]) for r in evals] == [0.0, 80.0, 160.0]  # step 0: the untrained policy (RAD)
    assert all(r["eval/episode_return_std"] != "" for r in evals)
    train_eps = [r for r in rows if r["train/episode_return"] != ""]
    assert [float(r["train/episode_length"]) for r in train_eps] == [80.0, 80.0]
    losses = [r for r in rows if r["train/critic_loss"] != ""]
    assert losses and all(r["train/alpha"] != "" and r["train/q1"] != "" for r in losses)
    assert any(r["train/actor_loss"] != "" and r["train/entropy"] != "" for r in losses)
    assert any(r.get("perf/env_steps_per_s", "") != "" for r in losses)
    videos = sorted(p.name for p in (run_dir / "videos").iterdir())
    assert videos == ["eval_000000000.mp4", "eval_000000080.mp4", "eval_000000160.mp4"]
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()
    assert (run_dir / "config.yaml").is_file()
    assert list((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False, map_location="cpu")
    assert ckpt["counters"]["env_steps"] == 160 and ckpt["counters"]["updates"] == c["updates"]


def test_tensorboard_x_axis_is_env_steps(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "run"
    train(compose_cfg([*TINY, "agent=state_sac", f"run_dir={run_dir}", "steps=120", "env.episode_length=40"]))
    acc = EventAccumulator(str(run_dir / "tensorboard"))
    acc.Reload()
    steps = [e.step for e in acc.Scalars("eval/episode_return")]
    assert steps == [0, 80, 120]
    assert acc.Scalars("train/episode_return")


#: each agent's own loss terms, which must reach metrics.csv
OWN_TERMS = {
    "s2r": ["train/s2r/loss"],
    "curl": ["train/curl/loss", "train/curl/accuracy"],
    "sac_ae": ["train/sac_ae/loss", "train/sac_ae/rec_loss", "train/sac_ae/latent_loss"],
    "dbc": ["train/dbc/loss", "train/dbc/bisim_loss", "train/dbc/transition_loss", "train/dbc/reward_loss"],
}


@pytest.mark.parametrize("agent", ["rad", "pixel_sac", "state_sac", "s2r", "curl", "sac_ae", "dbc", "drq"])
def test_cli_smoke_each_agent(tmp_path: Path, agent: str) -> None:
    run_dir = tmp_path / "run"
    # agents that render at 84 (pixel SAC, SAC-AE, DBC, DrQ) render the tiny 32 px frames instead
    proc = subprocess.run(
        [sys.executable, "-m", "s2r_lightning.train", f"agent={agent}", f"run_dir={run_dir}", *TINY,
         "agent.image_size=32"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env={**os.environ},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_rows(run_dir / "metrics.csv")
    assert [float(r["env_step"]) for r in rows if r["eval/episode_return"] != ""] == [0.0, 80.0, 160.0]
    for key in OWN_TERMS.get(agent, []):
        assert any(r.get(key, "") != "" for r in rows), key


@pytest.mark.parametrize("agent", ["s2r", "curl", "sac_ae", "dbc", "drq"])
@pytest.mark.parametrize("setting", ["image", "video"])
def test_cli_smoke_distractor_settings(tmp_path: Path, setting: str, agent: str) -> None:
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "s2r_lightning.train", f"agent={agent}", f"setting={setting}", f"run_dir={run_dir}",
         *TINY, "agent.image_size=32", "steps=80", "eval.every=40"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (run_dir / "videos" / "eval_000000080.mp4").is_file()
    rows = read_rows(run_dir / "metrics.csv")
    for key in OWN_TERMS.get(agent, []):
        assert any(r.get(key, "") != "" for r in rows), key


def test_non_finite_loss_stops_the_run_and_keeps_the_last_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import s2r_lightning.module as module_mod
    from s2r_lightning.metrics_log import NonFiniteLossError

    calls = {"n": 0}
    real = module_mod.critic_loss

    def poisoned(q1, q2, target):
        calls["n"] += 1
        loss, metrics = real(q1, q2, target)
        return (loss * float("nan"), metrics) if calls["n"] > 25 else (loss, metrics)

    monkeypatch.setattr(module_mod, "critic_loss", poisoned)
    run_dir = tmp_path / "run"
    cfg = compose_cfg([*TINY, "agent=rad", f"run_dir={run_dir}", "steps=400", "logger.log_every=1000"])
    with pytest.raises(NonFiniteLossError, match=r"non-finite critic_loss at env step \d+"):
        train(cfg)
    last = torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert last["counters"]["env_steps"] == 80  # the checkpoint before the NaN, untouched
    assert all(torch.isfinite(v).all() for v in last["state_dict"].values() if v.is_floating_point())


def test_csv_rows_reach_the_disk_as_they_are_logged(tmp_path: Path) -> None:
    """Steps are env steps (multiples of the action repeat): each row must be on disk at once,
    not only when (step + 1) % 100 == 0, which an even action repeat never hits."""
    from s2r_lightning.loggers import RunCSVLogger

    logger = RunCSVLogger(str(tmp_path))
    for step in (8, 16, 24):
        logger.log_metrics({"train/critic_loss": 1.0, "env_step": float(step)}, step=step)
        assert [float(r["env_step"]) for r in read_rows(tmp_path / "metrics.csv")][-1] == step

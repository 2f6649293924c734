"""Slow tier (make test-all): the full smoke preset through the CLI for every agent and setting."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from s2r_lightning.compare import metric_rows

CASES = [(a, "default") for a in ("s2r", "rad", "pixel_sac", "state_sac")] + [
    ("s2r", "image"), ("s2r", "video"), ("rad", "image"), ("rad", "video"),
] + [(a, s) for a in ("curl", "sac_ae", "dbc", "drq") for s in ("default", "image", "video")]
#: each agent's own loss term in metrics.csv
OWN = {"curl": "train/curl/loss", "sac_ae": "train/sac_ae/loss", "dbc": "train/dbc/loss"}


@pytest.mark.slow
@pytest.mark.parametrize(("agent", "setting"), CASES)
def test_smoke_preset_runs_every_agent_and_setting(tmp_path: Path, agent: str, setting: str) -> None:
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "s2r_lightning.train", "preset=smoke", f"agent={agent}", f"setting={setting}",
         f"run_dir={run_dir}", "logger=quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpts = sorted(p.name for p in (run_dir / "checkpoints").glob("step_*.ckpt"))
    assert ckpts == ["step_000000500.ckpt", "step_000001000.ckpt"]  # a periodic one before the end
    rows = metric_rows(run_dir)
    assert [float(r["env_step"]) for r in rows if r["eval/episode_return"] != ""] == [0.0, 500.0, 1000.0]
    if agent.startswith("s2r"):
        assert any(r.get("train/s2r/loss") for r in rows)
    if agent in OWN:
        assert any(r.get(OWN[agent]) for r in rows)

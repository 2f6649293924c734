"""Exact resume of every baseline: killed after a checkpoint and resumed == the uninterrupted run."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import TINY, interrupt_after_first_checkpoint

from s2r_lightning.compare import first_difference, metric_rows

# agent.image_size=32: the agents that render at 84 (SAC-AE, DBC, DrQ) render the tiny frames
ARGS = [*TINY, "steps=240", "checkpoint.every=80", "eval.every=80", "trainer.deterministic=true", "agent.image_size=32"]

#: each baseline's own loss term, which must be in the rows compared
OWN = {"curl": "train/curl/loss", "sac_ae": "train/sac_ae/rec_loss", "dbc": "train/dbc/bisim_loss", "drq": "train/critic_loss"}


def cli(agent: str, run_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "s2r_lightning.train", *ARGS, f"agent={agent}", f"run_dir={run_dir}", *extra]


@pytest.mark.parametrize("agent", sorted(OWN))
def test_baseline_killed_and_resumed_equals_the_uninterrupted_run(tmp_path: Path, agent: str) -> None:
    ref = tmp_path / "ref"
    subprocess.run(cli(agent, ref), cwd=tmp_path, check=True, capture_output=True, timeout=300)
    run = tmp_path / "run"
    code, _, _ = interrupt_after_first_checkpoint(cli(agent, run), run, tmp_path, signal.SIGKILL)
    assert code == -signal.SIGKILL
    done = subprocess.run(cli(agent, run, "resume=last"), cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    # same losses (the baseline's own terms included), returns, counters and final parameters
    assert first_difference(ref, run) is None
    assert any(r.get(OWN[agent], "") != "" for r in metric_rows(run))

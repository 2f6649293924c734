"""Exact resume of every baseline: killed after a checkpoint and resumed == the uninterrupted run."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from helpers import TINY, killed_and_resumed

from s2r_lightning.compare import first_difference, metric_rows

# agent.image_size=32: the agents that render at 84 (SAC-AE, DBC, DrQ) render the tiny frames
ARGS = [*TINY, "steps=240", "checkpoint.every=80", "eval.every=80", "trainer.deterministic=true", "agent.image_size=32"]

#: each baseline's own loss term, which must be in the rows compared
OWN = {"curl": "train/curl/loss", "sac_ae": "train/sac_ae/rec_loss", "dbc": "train/dbc/bisim_loss", "drq": "train/critic_loss"}


def cli(agent: str, run_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "s2r_lightning.train", *ARGS, f"agent={agent}", f"run_dir={run_dir}", *extra]


@pytest.mark.parametrize("agent", sorted(OWN))
def test_baseline_killed_and_resumed_equals_the_uninterrupted_run(tmp_path: Path, agent: str) -> None:
    ref, run = killed_and_resumed(lambda run_dir, *extra: cli(agent, run_dir, *extra), tmp_path)
    # same losses (the baseline's own terms included), returns, counters and final parameters
    assert first_difference(ref, run) is None
    assert any(r.get(OWN[agent], "") != "" for r in metric_rows(run))

"""trainer.compile: gradients against eager, the compile paid once per process, and a tiny
training run with compile on that resumes bit-exact after a kill."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from helpers import TINY, killed_and_resumed, random_batch

from s2r_lightning import compilation, precision
from s2r_lightning.compare import first_difference, metric_rows
from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses.s2r import MCEBLoss
from s2r_lightning.module import SACModule, _aux_graph
from s2r_lightning.nets.encoder import ConvTrunk


def make_module(mode: str, seed: int = 0) -> SACModule:
    """A tiny S2R agent: every compiled part (trunks, TD target, critic, actor, aux) is reached."""
    torch.manual_seed(seed)
    aux = MCEBLoss(feature_dim=50, action_dim=2, hidden_dim=32, latent_dim=16)
    return SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=SACHyper(hidden_dim=32, crop_size=20),
                     aux=aux, compile_mode=mode)


def test_modes_and_refusal() -> None:
    assert compilation.COMPILE_MODES == ("off", "encoder", "update")
    trunks = [t for t in make_module("encoder").modules() if isinstance(t, ConvTrunk)]
    assert len(trunks) == 2 and all(t.compiled for t in trunks)  # online (the actor's too), target
    assert not any(t.compiled for t in make_module("off").modules() if isinstance(t, ConvTrunk))
    with pytest.raises(ValueError, match="trainer.compile='fast' is invalid; allowed: off, encoder, update"):
        make_module("fast")


#: compiling the four loss graphs takes minutes with a cold inductor cache: not in the fast tier
SLOW = pytest.mark.integration


@pytest.mark.parametrize("mode", ["encoder", pytest.param("update", marks=SLOW)])
def test_compiled_gradients_agree_with_eager_per_parameter_group(mode: str) -> None:
    batch = random_batch(action_dim=2)
    eager = precision.update_gradients(make_module("off"), batch, seed=3)
    compiled = precision.update_gradients(make_module(mode), batch, seed=3)
    cos = precision.gradient_cosines(eager, compiled)
    # every loss reaches the same parameter groups, each gradient within rounding of eager's
    assert set(cos) == set(precision.gradient_cosines(eager, eager)) and len(cos) >= 9
    assert min(cos.values()) >= 0.999, cos


@SLOW
def test_update_mode_runs_each_loss_as_a_graph_compiled_once_per_process() -> None:
    batch = random_batch(action_dim=2)
    m = make_module("update")
    for _ in range(2):  # both parities: with and without the actor step
        m.update(batch)
    for fn in (SACModule._td_target_graph, SACModule._critic_graph, SACModule._actor_graph, _aux_graph):
        assert fn in compilation._TWINS
    compiled = compilation.graphs_compiled()
    assert compiled >= 4  # the four graphs above, each compiled at least once
    for _ in range(2):
        m.update(batch)
    again = make_module("update", seed=1)  # a module built again in this process, e.g. a resume
    for _ in range(2):
        again.update(batch)
    assert compilation.graphs_compiled() == compiled


def cli(run_dir: Path, mode: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "s2r_lightning.train", *TINY, "agent=s2r", "steps=240", "checkpoint.every=80",
            "eval.every=80", "trainer.deterministic=true", f"trainer.compile={mode}", f"run_dir={run_dir}", *extra]


@pytest.mark.integration
def test_compiled_run_killed_and_resumed_equals_the_uninterrupted_run(tmp_path: Path) -> None:
    # `update` runs every graph there is: the losses' and the trunk's own (acting, evaluation)
    ref, run = killed_and_resumed(lambda run_dir, *extra: cli(run_dir, "update", *extra), tmp_path, timeout=600)
    # same losses, returns, counters and final parameters as the run that was never stopped
    assert first_difference(ref, run) is None
    assert len(metric_rows(run)) > 10

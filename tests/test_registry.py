"""The aux-loss registry: the built-in losses by name, and a new loss added as one class + one agent
file composes, validates, builds and trains with nothing else changed."""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import torch
from helpers import random_batch
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig
from s2r_lightning.callbacks import BetaSchedule
from torch import nn

from s2r_lightning import build, schema
from s2r_lightning.checks import check, pos_float
from s2r_lightning.config import CONF_DIR, ConfigError, validate
from s2r_lightning.losses import registry
from s2r_lightning.losses.base import AuxBatch, AuxLoss, BetaSchema
from s2r_lightning.losses.curl import CURLLoss
from s2r_lightning.losses.dbc import DBCLoss
from s2r_lightning.losses.s2r import MCEBLoss
from s2r_lightning.losses.sac_ae import SACAELoss


def test_the_built_in_losses_are_registered_by_name() -> None:
    assert registry.names() == ("none", "curl", "dbc", "s2r", "sac_ae")
    assert {n: registry.entry(n).loss for n in registry.names()[1:]} == {
        "curl": CURLLoss, "dbc": DBCLoss, "s2r": MCEBLoss, "sac_ae": SACAELoss}
    with pytest.raises(KeyError, match="no auxiliary loss 'byol'"):
        registry.entry("byol")
    with pytest.raises(ValueError, match="taken"):
        registry.register("curl", schema=object)(MCEBLoss)
    with pytest.raises(ValueError, match="reserved"):
        registry.register("none", schema=object)(MCEBLoss)


@dataclass
class ToyAuxSchema:
    name: str = MISSING
    lr: float = MISSING
    beta1: float = MISSING
    weight: float = MISSING


class ToyLoss(AuxLoss):
    """weight * mean((w * encoder(view 0))^2): the smallest loss that trains the encoder."""

    def __init__(self, feature_dim: int, weight: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.ones(feature_dim))
        self.weight = weight

    @classmethod
    def from_config(cls, agent: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]) -> ToyLoss:
        return cls(feature_dim, float(agent.aux.weight))

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        check(cfg, "agent.aux.weight", pos_float, "a finite float > 0")

    def forward(self, batch: AuxBatch, encoder: nn.Module, target_encoder: nn.Module) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss = self.weight * (encoder(batch.views[0]) * self.w).square().mean()
        return loss, {"train/toy/loss": loss.detach()}  # a logged copy; the loss keeps its graph


TOY_YAML = """defaults:
  - _base
  - /aux_toy_schema@aux
  - _self_
name: toy
aux:
  name: toy
  lr: 1.0e-3
  beta1: 0.9
  weight: 0.5
"""


@pytest.fixture
def toy_conf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    registry.names()  # the built-in losses first, so the copy below holds them
    monkeypatch.setattr(registry, "_ENTRIES", dict(registry._ENTRIES))  # the toy leaves with the test
    registry.register("toy", schema=ToyAuxSchema)(ToyLoss)
    schema.register()  # what importing a module with a registered loss does before composition
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    (conf / "agent" / "toy.yaml").write_text(TOY_YAML)
    yield conf
    ConfigStore.instance().repo.pop(f"{schema.aux_schema_name('toy')}.yaml", None)


def _compose(conf: Path, overrides: list[str]) -> DictConfig:
    with initialize_config_dir(config_dir=str(conf), version_base=None):
        return compose(config_name="train", overrides=overrides)


def test_a_new_loss_is_one_class_and_one_agent_file(toy_conf: Path) -> None:
    cfg = _compose(toy_conf, ["agent=toy", "agent.hidden_dim=16", "env.image_size=32", "agent.crop_size=28"])
    assert cfg.agent.aux.weight == 0.5
    validate(cfg)
    with pytest.raises(ConfigError, match=r"agent\.aux\.weight=-1\.0 is invalid"):  # its own check_config
        validate(_compose(toy_conf, ["agent=toy", "agent.aux.weight=-1.0"]))
    with pytest.raises(ConfigError, match="allowed: none, curl, dbc, s2r, sac_ae, toy"):
        validate(_compose(toy_conf, ["agent=toy", "agent.aux.name=byol"]))
    torch.manual_seed(0)
    module = build.module(cfg, obs_shape=(9, 32, 32), action_dim=2)
    assert isinstance(module.aux, ToyLoss) and module.aux.weight == 0.5
    w0 = module.aux.w.detach().clone()
    metrics = module.update(random_batch(8, size=32))
    assert torch.isfinite(metrics["train/toy/loss"]) and "train/aux_encoder_grad_norm" in metrics
    assert not torch.equal(module.aux.w.detach(), w0)  # its own optimiser stepped it


@dataclass
class ToyBetaSchema(ToyAuxSchema):
    n_views: int = MISSING
    beta: BetaSchema = field(default_factory=BetaSchema)


class ToyBetaLoss(ToyLoss):
    """ToyLoss over two views with per-view weights beta_j that a schedule sets."""

    n_views = 2

    def __init__(self, feature_dim: int, weight: float) -> None:
        super().__init__(feature_dim, weight)
        self.register_buffer("beta", torch.zeros(self.n_views))

    def set_beta(self, values: list[float]) -> None:
        self.beta.copy_(torch.tensor(values))

    def forward(self, batch: AuxBatch, encoder: nn.Module, target_encoder: nn.Module) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        per_view = torch.stack([(encoder(v) * self.w).square().mean() for v in batch.views])
        loss = self.weight * (self.beta * per_view).sum()
        return loss, {"train/toy/loss": loss.detach()}  # a logged copy; the loss keeps its graph


def test_a_loss_with_per_view_weights_gets_the_beta_schedule_by_its_contract(toy_conf: Path) -> None:
    registry.register("toy_beta", schema=ToyBetaSchema)(ToyBetaLoss)
    schema.register()
    (toy_conf / "agent" / "toy_beta.yaml").write_text(
        TOY_YAML.replace("aux_toy_schema", "aux_toy_beta_schema").replace("name: toy", "name: toy_beta")
        + "  n_views: 2\n  beta: {start: 0.01, end: 1.0, length: 1000, per_view: null, update_every: 10}\n"
    )
    try:
        cfg = _compose(toy_conf, ["agent=toy_beta", "agent.hidden_dim=16", "env.image_size=32", "agent.crop_size=28"])
        callback = build.beta_callback(cfg)
        assert isinstance(callback, BetaSchedule) and callback.values(500) == pytest.approx([0.1, 0.1])
        module = build.module(cfg, obs_shape=(9, 32, 32), action_dim=2)
        module.counters.env_steps += 500
        callback.on_train_start(None, module)
        assert module.aux.beta.tolist() == pytest.approx([0.1, 0.1])
        # the built-in agents: S2R is scheduled, a loss without set_beta or no loss is not
        assert isinstance(build.beta_callback(_compose(toy_conf, ["agent=s2r"])), BetaSchedule)
        for agent in ("toy", "curl", "rad"):
            assert build.beta_callback(_compose(toy_conf, [f"agent={agent}"])) is None
    finally:
        ConfigStore.instance().repo.pop(f"{schema.aux_schema_name('toy_beta')}.yaml", None)

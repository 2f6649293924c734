"""The auxiliary-loss slot of the SAC module (S2R, CURL, ... plug in here; `aux: none` = RAD/SAC).

Contract (called by SACModule once per update, after the critic step: after the actor / alpha
step by default, before it when `steps_before_actor` is set):
- `from_config(agent_cfg, *, feature_dim, action_dim, obs_shape)` builds the loss from the
  composed `agent` section (its own keys under `agent.aux`); `check_config(cfg)` refuses a bad
  value of those keys in one line before anything is built (losses.registry finds both).
- The aux owns its parameters; `param_groups()` lists them as Adam parameter groups (default: one
  group of every trainable parameter; a group may set its own `weight_decay`, e.g. SAC-AE's decoder).
  The module builds one optimiser over those groups plus, when `updates_encoder` is true, a group
  of the online critic encoder's parameters (so the encoder takes ONE Adam step per aux update).
- `forward(batch, encoder, target_encoder)` returns `(loss, metrics)`: a scalar loss tensor with
  grad, and a dict of detached scalar tensors (no `.item()`: the module logs them in bulk).
- `ema_pairs()` lists (online, target) module pairs that the TargetEMA callback moves by the
  encoder tau (tau_rho); the targets never receive gradients.
- `extra_encoder_steps`: more Adam optimisers over the online encoder alone (default betas, the
  aux lr), each stepping once on the same aux gradient after the aux optimiser (CURL's original
  code takes two encoder steps per update).
- `set_beta(values)` (optional): a loss that defines it has per-view weights beta_j, set by the
  BetaSchedule callback from its `agent.aux.beta` block (BetaSchema: start / end / length in env
  steps, optional per_view, update_every), which the loss's schema must then include.
"""

from __future__ import annotations

from abc import ABCMeta, abstractmethod
from dataclasses import dataclass

import torch
from omegaconf import MISSING, DictConfig
from torch import nn


@dataclass
class BetaViewSchema:
    start: float = MISSING
    end: float = MISSING


@dataclass
class BetaSchema:
    """The types of agent.aux.beta, for a loss with scheduled per-view weights (set_beta)."""

    start: float = MISSING
    end: float = MISSING
    length: int = MISSING
    per_view: list[BetaViewSchema] | None = MISSING
    update_every: int = MISSING


def beta_views(aux: DictConfig) -> list[tuple[float, float]]:
    """(start, end) of each view's beta schedule: agent.aux.beta.per_view, else the shared
    start / end for every one of the n_views."""
    b = aux.beta
    per_view = b.per_view or [{"start": b.start, "end": b.end}] * aux.n_views
    return [(float(v["start"]), float(v["end"])) for v in per_view]


@dataclass(frozen=True)
class AuxBatch:
    """What an auxiliary loss gets for one update. V = the number of views, view 0 feeds the RL.

    views:            uint8 (V, B, C, h, w) augmented views of obs.
    next_views:       uint8 (V, B, C, h, w) augmented views of next_obs (view j of next_obs
                      pairs with view j of obs).
    action:           float32 (B, A).
    reward:           float32 (B, 1).
    not_done:         float32 (B, 1); 0 only at true terminals.
    target_next_feat: float32 (B, F) target-encoder features of next_views[0], already computed
                      (without grad) for the critic target; None if the RL step made none.
    """

    views: torch.Tensor
    next_views: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    not_done: torch.Tensor
    target_next_feat: torch.Tensor | None


class AuxLoss(nn.Module, metaclass=ABCMeta):
    """Base class of auxiliary objectives. Subclasses set `n_views` and implement forward."""

    #: views of each sampled transition the augmentation must produce (view 0 is the RL view).
    n_views: int = 1
    #: whether the aux optimiser also steps the online encoder (S2R, CURL: yes).
    updates_encoder: bool = True
    #: whether the aux step runs right after the critic step, before the actor / alpha step
    #: (DBC's original order); False: after them.
    steps_before_actor: bool = False
    #: extra Adam steps of the online encoder on the aux gradient per update (see the contract).
    extra_encoder_steps: int = 0

    @classmethod
    @abstractmethod
    def from_config(
        cls, agent: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]
    ) -> AuxLoss:
        """The loss of the composed `agent` config section (its keys under `agent.aux`).
        feature_dim: the encoder's output size; obs_shape: (C, h, w) of the views the encoder
        sees (the crop, the translate canvas or the frame)."""

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        """Raise ConfigError (one line) for a bad value of this loss's keys, or a setting it
        cannot work with, in the whole composed config; nothing to check by default."""

    @abstractmethod
    def forward(  # type: ignore[override]
        self, batch: AuxBatch, encoder: nn.Module, target_encoder: nn.Module
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Return (scalar loss with grad, detached scalar metrics)."""

    def ema_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        """(online, target) pairs moved by the encoder tau; none by default."""
        return []

    def param_groups(self) -> list[dict]:
        """Adam parameter groups of the aux's own trainable parameters (never its EMA targets)."""
        params = [p for p in self.parameters() if p.requires_grad]
        return [{"params": params}] if params else []

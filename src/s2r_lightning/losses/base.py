"""The auxiliary-loss slot of the SAC module (S2R, CURL, ... plug in here; `aux: none` = RAD/SAC).

Contract (called by SACModule once per update, after the critic and actor/alpha steps):
- The aux owns its parameters; `param_groups()` lists them as Adam parameter groups (default: one
  group of every trainable parameter; a group may set its own `weight_decay`, e.g. SAC-AE's decoder).
  The module builds one optimiser over those groups plus, when `updates_encoder` is true, a group
  of the online critic encoder's parameters (so the encoder takes ONE Adam step per aux update).
- `forward(batch, encoder, target_encoder)` returns `(loss, metrics)`: a scalar loss tensor with
  grad, and a dict of detached scalar tensors (no `.item()`: the module logs them in bulk).
- `ema_pairs()` lists (online, target) module pairs that the TargetEMA callback moves by the
  encoder tau (tau_rho); the targets never receive gradients.
"""

from __future__ import annotations

from abc import ABCMeta, abstractmethod
from dataclasses import dataclass

import torch
from torch import nn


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

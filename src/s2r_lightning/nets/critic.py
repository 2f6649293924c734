"""Twin Q critic on encoder features (SAC, Eqs. 1-2)."""

from __future__ import annotations

import torch
from torch import nn

from s2r_lightning.nets.mlp import mlp


class TwinQ(nn.Module):
    """Two independent Q heads: (features (B, F), action (B, A)) -> (q1 (B, 1), q2 (B, 1))."""

    def __init__(self, feature_dim: int, action_dim: int, *, hidden_dim: int = 1024) -> None:
        super().__init__()
        self.q1 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(feature_dim + action_dim, hidden_dim, 1)

    def forward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([feat, action], dim=-1)
        return self.q1(x), self.q2(x)


class Critic(nn.Module):
    """The critic owns the encoder (it is the only RL loss that trains it) and the twin Q heads."""

    def __init__(self, encoder: nn.Module, action_dim: int, *, hidden_dim: int = 1024) -> None:
        super().__init__()
        self.encoder = encoder
        self.q = TwinQ(encoder.feature_dim, action_dim, hidden_dim=hidden_dim)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q(self.encoder(obs), action)

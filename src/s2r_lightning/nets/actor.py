"""Tanh-squashed Gaussian actor (SAC, Eq. 3) on encoder features."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from s2r_lightning.nets.mlp import mlp

LOG_PROB_CORRECTIONS = ("exact", "rad")


def squashed_gaussian_log_prob(
    noise: torch.Tensor, log_std: torch.Tensor, pre_tanh: torch.Tensor, correction: str = "exact"
) -> torch.Tensor:
    """log pi(a|s) of a = tanh(mu + std * noise). (B, A) inputs -> (B, 1).

    correction "exact": log(1 - tanh(x)^2) = 2 (log 2 - x - softplus(-2x)), finite where
    1 - tanh(x)^2 underflows. "rad": RAD / CURL / SAC-AE's log(relu(1 - tanh(x)^2) + 1e-6), which
    caps the correction at -log(1e-6) = 13.8 nats per dimension, so saturated actions look more
    entropic than they are (kept as an ablation: it changes what the temperature sees).
    """
    gauss = (-0.5 * noise.pow(2) - log_std).sum(-1, keepdim=True) - 0.5 * math.log(2 * math.pi) * noise.size(-1)
    if correction == "rad":
        log_det = torch.log(F.relu(1.0 - torch.tanh(pre_tanh).pow(2)) + 1e-6)
    else:
        log_det = 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))
    return gauss - log_det.sum(-1, keepdim=True)


class Actor(nn.Module):
    """Gaussian policy head: features (B, F) -> mean action, sampled action, log pi, log std.

    log std is squashed by tanh into [log_std_min, log_std_max] (RAD: [-10, 2]).
    """

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        *,
        hidden_dim: int = 1024,
        log_std_min: float = -10.0,
        log_std_max: float = 2.0,
        log_prob_correction: str = "exact",
    ) -> None:
        super().__init__()
        if log_prob_correction not in LOG_PROB_CORRECTIONS:
            raise ValueError(f"log_prob_correction={log_prob_correction!r} is invalid; allowed: {', '.join(LOG_PROB_CORRECTIONS)}")
        self.log_prob_correction = log_prob_correction
        self.trunk = mlp(feature_dim, hidden_dim, 2 * action_dim)
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max

    def forward(
        self, feat: torch.Tensor, *, deterministic: bool = False, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return (mu_action (B,A), action (B,A), log_pi (B,1), log_std (B,A)); actions in [-1, 1]."""
        mu, log_std = self.trunk(feat).chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1.0)
        if deterministic:
            noise = torch.zeros_like(mu)
        elif generator is None:
            noise = torch.randn_like(mu)
        else:
            noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        pre_tanh = mu + noise * log_std.exp()
        log_pi = squashed_gaussian_log_prob(noise, log_std, pre_tanh, self.log_prob_correction)
        return torch.tanh(mu), torch.tanh(pre_tanh), log_pi, log_std

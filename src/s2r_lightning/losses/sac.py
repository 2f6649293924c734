"""SAC losses (paper Eqs. 1-4). Each returns (loss, metrics); metrics are detached tensors."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def soft_td_target(
    *,
    reward: torch.Tensor,
    not_done: torch.Tensor,
    discount: torch.Tensor,
    target_q1: torch.Tensor,
    target_q2: torch.Tensor,
    next_log_pi: torch.Tensor,
    alpha: torch.Tensor,
) -> torch.Tensor:
    """r + gamma^k * not_done * (min_i Qbar_i(s', a') - alpha log pi(a'|s')) (Eqs. 1-2). All (B, 1).

    `discount` is gamma^k per sample (k = steps summed by an n-step return); a time-limit
    truncation keeps not_done = 1 and bootstraps.
    """
    v_next = torch.min(target_q1, target_q2) - alpha * next_log_pi
    return reward + not_done * discount * v_next


def critic_loss(
    q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Bellman error of both critics against a fixed target (Eq. 1). (B, 1) inputs."""
    # The target is a regression label: no gradient may flow into the target networks or actor.
    target = target.detach()
    loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
    return loss, {
        "train/critic_loss": loss.detach(),
        "train/q1": q1.detach().mean(),
        "train/q2": q2.detach().mean(),
        "train/target_q": target.mean(),
    }


def actor_loss(
    log_pi: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor, alpha: torch.Tensor
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """E[alpha log pi(a|s) - min_i Q_i(s, a)] with a ~ pi (Eq. 3). (B, 1) inputs."""
    # alpha is a coefficient here; the temperature learns only from its own loss (Eq. 4).
    loss = (alpha.detach() * log_pi - torch.min(q1, q2)).mean()
    return loss, {"train/actor_loss": loss.detach(), "train/entropy": -log_pi.detach().mean()}


def alpha_loss(
    log_alpha: torch.Tensor, log_pi: torch.Tensor, target_entropy: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """E[-alpha (log pi + H_target)] (Eq. 4), with alpha = exp(log_alpha)."""
    # log pi is data for the temperature update: the actor must not learn from this loss.
    loss = (log_alpha.exp() * (-log_pi.detach() - target_entropy)).mean()
    return loss, {"train/alpha_loss": loss.detach(), "train/alpha": log_alpha.detach().exp()}

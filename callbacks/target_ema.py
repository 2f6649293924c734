"""TargetEMA: moves the target critic, target encoder and aux targets by exponential averaging."""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import nn


@torch.no_grad()
def soft_update(online: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- tau * online + (1 - tau) * target, for every parameter (one fused op)."""
    t_params = list(target.parameters())
    o_params = list(online.parameters())
    if len(t_params) != len(o_params):
        raise ValueError("soft_update: online and target modules differ in structure")
    if t_params:  # an identity encoder (State SAC) has nothing to average
        torch._foreach_lerp_(t_params, o_params, tau)


class TargetEMA(L.Callback):
    """After every `every`-th update: Q heads by critic_tau, encoder (and aux targets) by encoder_tau.

    Counts the project's `updates` counter (RAD: target update frequency 2, taus 0.01 / 0.05).
    """

    def __init__(self, *, critic_tau: float = 0.01, encoder_tau: float = 0.05, every: int = 2) -> None:
        for name, tau in (("critic_tau", critic_tau), ("encoder_tau", encoder_tau)):
            if not 0.0 < tau <= 1.0:
                raise ValueError(f"agent.{name} must be in (0, 1], got {tau}")
        if every < 1:
            raise ValueError(f"agent.target_update_freq must be >= 1, got {every}")
        self.critic_tau = critic_tau
        self.encoder_tau = encoder_tau
        self.every = every
        self._last_applied = -1  # the update index last averaged after

    def apply(self, module: Any) -> None:
        soft_update(module.critic.q, module.critic_target.q, self.critic_tau)
        soft_update(module.critic.encoder, module.critic_target.encoder, self.encoder_tau)
        if module.aux is not None:
            for online, target in module.aux.ema_pairs():
                soft_update(online, target, self.encoder_tau)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        # `updates` was incremented by the update just made: its index is updates - 1. Lightning
        # calls this hook once more when the stream ends (with no new update): skip that call.
        index = pl_module.counters.updates - 1
        if index != self._last_applied and index % self.every == 0:
            self._last_applied = index
            self.apply(pl_module)

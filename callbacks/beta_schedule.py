"""BetaSchedule: sets the per-view MCEB weights beta_j from the env-step counter (paper Sec. 5.3)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import lightning as L


@dataclass(frozen=True)
class ExponentialSchedule:
    """beta(t) = start * (end / start) ** min(t / length, 1), t in env steps (total over ranks).

    Log-linear interpolation from `start` to `end` over `length` env steps, constant after.
    start == end gives a fixed beta.
    """

    start: float
    end: float
    length: int

    def __post_init__(self) -> None:
        if self.start <= 0 or self.end <= 0:
            raise ValueError(f"beta schedule start/end must be > 0, got {self.start}, {self.end}")
        if self.length < 1:
            raise ValueError(f"beta schedule length (env steps) must be >= 1, got {self.length}")

    def __call__(self, env_step: int) -> float:
        frac = min(max(env_step, 0) / self.length, 1.0)
        return float(self.start * (self.end / self.start) ** frac)


class BetaSchedule(L.Callback):
    """Pushes beta_j(env_step) into `pl_module.aux.set_beta` every `update_every` env steps.

    The schedule is a pure function of the checkpointed env-step counter, so it survives a
    checkpoint with nothing extra to save; the aux's `beta` buffer is in the state dict too.
    Updating at a coarse cadence keeps the host-to-device copy off the per-update path.
    """

    def __init__(self, schedules: list[ExponentialSchedule], *, update_every: int = 1000) -> None:
        if not schedules:
            raise ValueError("BetaSchedule needs one schedule per view")
        self.schedules = list(schedules)
        self.update_every = max(int(update_every), 1)
        self._last_bucket: int | None = None

    def values(self, env_step: int) -> list[float]:
        return [s(env_step) for s in self.schedules]

    def _maybe_set(self, pl_module: Any) -> None:
        t = pl_module.counters.total_env_steps
        bucket = t // self.update_every
        if bucket != self._last_bucket:
            pl_module.aux.set_beta(self.values(bucket * self.update_every))
            self._last_bucket = bucket

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        if pl_module.aux is None or not hasattr(pl_module.aux, "set_beta"):
            raise ValueError("BetaSchedule needs an aux loss with set_beta (agent.aux=s2r)")
        n = pl_module.aux.n_views
        if len(self.schedules) != n:
            raise ValueError(f"agent.beta has {len(self.schedules)} schedules but aux has {n} views")
        self._last_bucket = None
        self._maybe_set(pl_module)

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: Any, batch: Any, batch_idx: int) -> None:
        self._maybe_set(pl_module)

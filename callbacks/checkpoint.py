"""EnvStepCheckpoint: periodic checkpoints by env steps, atomic writes, keep the last K.

Lightning's ModelCheckpoint counts optimiser steps (several per update under manual
optimisation), so the cadence here comes from the project's env-step counter. Every write goes
to a temporary file that is renamed into place: a crash mid-write never corrupts `last.ckpt`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import lightning as L


class EnvStepCheckpoint(L.Callback):
    def __init__(self, directory: str | Path, *, every: int, keep_last: int = 3, save_on_end: bool = True) -> None:
        if every < 1:
            raise ValueError(f"checkpoint.every must be >= 1 env step, got {every}")
        if keep_last < 1:
            raise ValueError(f"checkpoint.keep_last must be >= 1, got {keep_last}")
        self.directory = Path(directory)
        self.every = every
        self.keep_last = keep_last
        self.save_on_end = save_on_end
        self._last_saved_step = -1

    @property
    def last_path(self) -> Path:
        return self.directory / "last.ckpt"

    def save(self, trainer: L.Trainer, pl_module: Any) -> Path:
        """Checkpoint now (all ranks call this; rank 0 writes). Refuses after a non-finite loss."""
        pl_module.check_finite()  # a NaN run must never overwrite the last good checkpoint
        step = pl_module.counters.total_env_steps
        self._last_saved_step = step
        final = self.directory / f"step_{step:09d}.ckpt"
        tmp = final.with_suffix(".ckpt.tmp")
        trainer.save_checkpoint(tmp, weights_only=False)
        if trainer.is_global_zero:
            os.replace(tmp, final)
            last_tmp = self.directory / "last.ckpt.tmp"
            if last_tmp.exists():
                last_tmp.unlink()
            os.link(final, last_tmp)  # a second name for the same bytes, then an atomic rename
            os.replace(last_tmp, self.last_path)
            self._prune()
        trainer.strategy.barrier("s2r_checkpoint")
        return final

    def _prune(self) -> None:
        kept = sorted(self.directory.glob("step_*.ckpt"))
        for old in kept[: -self.keep_last]:
            old.unlink()

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        t = pl_module.counters.total_env_steps
        if t // self.every > max(self._last_saved_step, 0) // self.every and t != self._last_saved_step:
            self.save(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        if self.save_on_end and pl_module.counters.total_env_steps != self._last_saved_step:
            self.save(trainer, pl_module)

    def state_dict(self) -> dict[str, Any]:
        return {"last_saved_step": self._last_saved_step}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._last_saved_step = int(state["last_saved_step"])

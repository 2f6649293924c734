"""EnvStepCheckpoint: periodic checkpoints by env steps, atomic writes, keep the last K.

Lightning's ModelCheckpoint counts optimiser steps (several per update under manual
optimisation), so the cadence here comes from the project's env-step counter. Every write goes
to a temporary file that is renamed into place: a crash mid-write never corrupts `last.ckpt`.
Under DDP rank 0 writes the checkpoint and every other rank r writes its own env / buffer / RNG
state beside it (`<name>.rank<r>`): each rank resumes its own stream.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import lightning as L
import torch

from s2r_lightning.counters import crossed
from s2r_lightning.data.datamodule import rank_sidecar


def _atomic_link(src: Path, dst: Path) -> None:
    """Give `src`'s bytes the name `dst` atomically (hard link + rename; copy if no links)."""
    tmp = dst.with_name(dst.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    try:
        os.link(src, tmp)
    except OSError:  # filesystems without hard links
        import shutil

        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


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
    def last_saved_step(self) -> int:
        return self._last_saved_step

    @property
    def last_path(self) -> Path:
        return self.directory / "last.ckpt"

    def save(self, trainer: L.Trainer, pl_module: Any) -> Path:
        """Checkpoint now (all ranks call this). Refuses after a non-finite loss."""
        pl_module.check_finite()  # a NaN run must never overwrite the last good checkpoint
        for logger in trainer.loggers:
            logger.save()  # the rows up to this env step are on disk with the checkpoint
        step = pl_module.counters.total_env_steps
        self._last_saved_step = step
        final = self.directory / f"step_{step:09d}.ckpt"
        if trainer.world_size > 1:
            pl_module.assert_ranks_in_sync()
        if trainer.global_rank > 0:
            self.directory.mkdir(parents=True, exist_ok=True)
            side = rank_sidecar(final, trainer.global_rank)
            tmp = side.with_name(side.name + ".tmp")
            torch.save(trainer.datamodule.state_dict(), tmp)
            os.replace(tmp, side)
            _atomic_link(side, rank_sidecar(self.last_path, trainer.global_rank))
        tmp = final.with_name(final.name + ".tmp")
        trainer.save_checkpoint(tmp, weights_only=False)  # rank 0 writes; a barrier inside
        if trainer.is_global_zero:
            os.replace(tmp, final)
            _atomic_link(final, self.last_path)
            self._prune()
        trainer.strategy.barrier("s2r_checkpoint")
        return final

    def _prune(self) -> None:
        kept = sorted(self.directory.glob("step_*.ckpt"))
        for old in kept[: -self.keep_last]:
            old.unlink()
            for side in self.directory.glob(old.name + ".rank*"):
                side.unlink()

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        if crossed(pl_module.counters.total_env_steps, self._last_saved_step, self.every):
            self.save(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        if pl_module.stop_requested:  # GracefulStop already checkpointed this step
            return
        if self.save_on_end and pl_module.counters.total_env_steps != self._last_saved_step:
            self.save(trainer, pl_module)

    def state_dict(self) -> dict[str, Any]:
        return {"last_saved_step": self._last_saved_step}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._last_saved_step = int(state["last_saved_step"])

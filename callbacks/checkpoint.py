"""EnvStepCheckpoint: periodic checkpoints by env steps, atomic writes, keep the last K.

Lightning's ModelCheckpoint counts optimiser steps (several per update under manual
optimisation), so the cadence here comes from the project's env-step counter. Every write goes
to a temporary file *in the checkpoint directory* (same filesystem: the rename is atomic, and
nothing passes through $TMPDIR or a second in-memory copy, as Lightning's default writer does)
that is renamed into place: a crash mid-write never corrupts `last.ckpt`. A full disk stops the
run with the path and the space needed, the temporary file removed and the last good
checkpoint in place (`RunDirCheckpointIO`, `save_atomic`).
Under DDP rank 0 writes the checkpoint and every other rank r writes its own env / buffer / RNG
state beside it (`<name>.rank<r>`): each rank resumes its own stream.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from s2r_lightning import ddp, rundir
from s2r_lightning.counters import crossed
from s2r_lightning.errors import ResourceError, free_bytes, gib


def _payload_bytes(obj: Any) -> int:
    """Bytes of the tensors and arrays in a (nested) checkpoint dict: what a write needs."""
    import numpy as np

    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(_payload_bytes(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return sum(_payload_bytes(v) for v in obj)
    return 0


def write_file(obj: Any, path: Path) -> None:
    """torch.save to `path` and fsync it (the one place checkpoint bytes are written)."""
    with open(path, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())


def save_atomic(obj: Any, path: Path, *, last_good: Path | None = None) -> None:
    """Write `obj` to `path` through `path.tmp` in the same directory, then rename.

    On ENOSPC / EDQUOT: the temporary file is removed and ResourceError names the path, the
    bytes needed and free, and the last good checkpoint (untouched)."""
    import errno

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write_file(obj, tmp)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if err.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        kept = f"the last good checkpoint {last_good} is untouched" if last_good and last_good.exists() else "no earlier checkpoint exists"
        raise ResourceError(
            f"no space left writing checkpoint {path}: it needs about {gib(_payload_bytes(obj))}, "
            f"{gib(free_bytes(str(path.parent)))} free there; {kept}"
        ) from None
    os.replace(tmp, path)


class RunDirCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, replaced: `save_atomic` straight into the target directory;
    and its reader, onto the CPU."""

    def __init__(self, last_good: Path | None = None) -> None:
        super().__init__()
        self.last_good = last_good

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        save_atomic(checkpoint, Path(path), last_good=self.last_good)

    def load_checkpoint(self, path: Any, map_location: Any = None, weights_only: bool | None = None) -> dict[str, Any]:
        """Every tensor onto the CPU. Lightning's default keeps each on the device it was saved
        from: under DDP every rank would put rank 0's networks and Adam state on cuda:0 (a CUDA
        context and memory there per rank). Restoring copies parameters and the replay into the
        module's and buffer's own tensors, and Lightning moves optimiser state to each rank's device."""
        return super().load_checkpoint(path, map_location="cpu", weights_only=weights_only)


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
    """Checkpoints every `every` env steps and at the end; with `save_best`, also `best.ckpt`: the
    state at the evaluation with the highest mean return so far (read from the callback metrics
    the Evaluation callback publishes, which runs before this one at the same hook)."""

    def __init__(self, directory: str | Path, *, every: int, keep_last: int = 3, save_on_end: bool = True,
                 save_best: bool = False) -> None:
        if every < 1:
            raise ValueError(f"checkpoint.every must be >= 1 env step, got {every}")
        if keep_last < 1:
            raise ValueError(f"checkpoint.keep_last must be >= 1, got {keep_last}")
        self.directory = Path(directory)
        self.every = every
        self.keep_last = keep_last
        self.save_on_end = save_on_end
        self.save_best = save_best
        self._last_saved_step = -1
        #: updates made when it was saved (None: a checkpoint from before this was recorded)
        self._last_saved_updates: int | None = -1
        self._best_return = float("-inf")
        self._best_step = -1
        self._best_seen_eval_step = -1  # the last evaluation considered for best.ckpt

    @property
    def last_saved_step(self) -> int:
        return self._last_saved_step

    @property
    def last_path(self) -> Path:
        return self.directory / "last.ckpt"

    @property
    def best_path(self) -> Path:
        return self.directory / rundir.BEST_CHECKPOINT

    def save(self, trainer: L.Trainer, pl_module: Any) -> Path:
        """Checkpoint now (all ranks call this). Refuses after a non-finite loss."""
        step = pl_module.counters.total_env_steps
        # before the write: its state records this step (and its updates) as saved
        self._last_saved_step, self._last_saved_updates = step, int(pl_module.counters.updates)
        final = self._write(trainer, pl_module, self.directory / f"step_{step:09d}.ckpt")
        self._link(trainer, final, self.last_path)
        if trainer.is_global_zero:
            self._prune()
        trainer.strategy.barrier("s2r_checkpoint")
        return final

    def _write(self, trainer: L.Trainer, pl_module: Any, path: Path) -> Path:
        pl_module.check_finite()  # a NaN run must never overwrite the last good checkpoint
        for logger in trainer.loggers:
            logger.save()  # the rows up to this env step are on disk with the checkpoint
        if trainer.world_size > 1:
            ddp.assert_ranks_in_sync(pl_module, env_step=pl_module.counters.total_env_steps)
        if trainer.global_rank > 0:
            save_atomic(trainer.datamodule.rank_state(), rundir.rank_sidecar(path, trainer.global_rank),
                        last_good=rundir.rank_sidecar(self.last_path, trainer.global_rank))
        # rank 0 writes (RunDirCheckpointIO: through path.tmp, renamed); a barrier inside
        trainer.save_checkpoint(path, weights_only=False)
        return path

    @staticmethod
    def _link(trainer: L.Trainer, src: Path, dst: Path) -> None:
        """`dst` names `src`'s bytes (each rank its own sidecar)."""
        if trainer.global_rank > 0:
            _atomic_link(rundir.rank_sidecar(src, trainer.global_rank), rundir.rank_sidecar(dst, trainer.global_rank))
        else:
            _atomic_link(src, dst)

    def _new_best(self, trainer: L.Trainer, pl_module: Any) -> bool:
        """Whether an evaluation at this env step beats every earlier one (then recorded as the best
        before any checkpoint of this step is written, so that checkpoint's state knows it). Every
        rank reads the same broadcast evaluation, so every rank answers the same."""
        metrics = trainer.callback_metrics
        if not self.save_best or "eval/env_step" not in metrics:
            return False
        eval_step = int(metrics["eval/env_step"].item())
        if eval_step != pl_module.counters.total_env_steps or eval_step == self._best_seen_eval_step:
            return False  # no evaluation at this step
        self._best_seen_eval_step = eval_step
        value = float(metrics["eval/episode_return"].item())
        if value <= self._best_return:
            return False
        self._best_return, self._best_step = value, eval_step
        return True

    def _save_best(self, trainer: L.Trainer, pl_module: Any, just_saved: Path | None) -> None:
        """best.ckpt: a link to the checkpoint just written at the same env step, else its own write."""
        if just_saved is not None:
            self._link(trainer, just_saved, self.best_path)
        else:
            self._write(trainer, pl_module, self.best_path)
        trainer.strategy.barrier("s2r_checkpoint_best")

    def _step(self, trainer: L.Trainer, pl_module: Any, *, periodic: bool) -> None:
        best = self._new_best(trainer, pl_module)
        if periodic and trainer.should_stop and not pl_module.stop_requested:
            # the run ends at this batch (its evaluation target): the last interval's metrics row
            # is written before the checkpoint, which then holds no partial sums to write again
            pl_module.flush_metrics()
        saved = self.save(trainer, pl_module) if periodic else None
        if best:
            self._save_best(trainer, pl_module, saved)

    def _prune(self) -> None:
        kept = sorted(self.directory.glob("step_*.ckpt"))
        for old in kept[: -self.keep_last]:
            old.unlink()
            for side in self.directory.glob(old.name + ".rank*"):
                side.unlink()

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        self._step(trainer, pl_module, periodic=False)  # the evaluation at env step 0

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        due = crossed(pl_module.counters.total_env_steps, self._last_saved_step, self.every)
        self._step(trainer, pl_module, periodic=due)

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        if pl_module.stop_requested:  # GracefulStop already checkpointed this step
            return
        # Also when only updates were made since the last save: a checkpoint fires on the first
        # update of the step that crosses it, and the step's other updates (updates_per_step > 1)
        # belong in the final checkpoint.
        moved = self._last_saved_updates is not None and int(pl_module.counters.updates) != self._last_saved_updates
        due = self.save_on_end and (pl_module.counters.total_env_steps != self._last_saved_step or moved)
        self._step(trainer, pl_module, periodic=due)

    def state_dict(self) -> dict[str, Any]:
        return {"last_saved_step": self._last_saved_step, "last_saved_updates": self._last_saved_updates,
                "best_return": self._best_return,
                "best_step": self._best_step, "best_seen_eval_step": self._best_seen_eval_step}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._last_saved_step = int(state["last_saved_step"])
        saved_updates = state.get("last_saved_updates")
        self._last_saved_updates = None if saved_updates is None else int(saved_updates)
        self._best_return = float(state.get("best_return", float("-inf")))
        self._best_step = int(state.get("best_step", -1))
        self._best_seen_eval_step = int(state.get("best_seen_eval_step", -1))

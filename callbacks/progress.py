"""Training-side reporting: finished-episode rows and an env-step progress bar."""

from __future__ import annotations

import sys
import time
from typing import Any

import lightning as L


class TrainEpisodeLogger(L.Callback):
    """Logs train/episode_return and train/episode_length rows (with env_step) as episodes end.

    Also flushes the module's accumulated update metrics at the end of training.
    """

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        self._drain(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        self._drain(trainer, pl_module)
        pl_module.flush_metrics()

    def _drain(self, trainer: L.Trainer, pl_module: Any) -> None:
        collector = trainer.datamodule.collector
        for rec in collector.finished:
            row = {
                "train/episode_return": rec.episode_return,
                "train/episode_length": float(rec.length),
                "env_step": float(rec.env_step),
                "episodes": float(pl_module.counters.episodes),
            }
            for logger in pl_module.loggers:
                logger.log_metrics(row, step=rec.env_step)
        collector.finished.clear()


class EnvStepProgress(L.Callback):
    """A one-line progress report in env steps of the budget, with last return and rates.

    Writes a carriage-return line on a terminal and plain lines otherwise (CI logs).
    """

    def __init__(self, budget_env_steps: int, *, every_s: float = 2.0) -> None:
        self.budget = budget_env_steps
        self.every_s = every_s
        self._t0 = 0.0
        self._last_print = 0.0
        self._last_return: float | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        self._t0 = time.perf_counter()
        self._steps0 = pl_module.counters.total_env_steps

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        now = time.perf_counter()
        finished = trainer.datamodule.collector.finished
        if finished:
            self._last_return = finished[-1].episode_return
        if trainer.is_global_zero and now - self._last_print >= self.every_s:
            self._last_print = now
            self._print(pl_module, now, end="\r" if sys.stdout.isatty() else "\n")

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        if trainer.is_global_zero:
            self._print(pl_module, time.perf_counter(), end="\n")

    def _print(self, pl_module: Any, now: float, *, end: str) -> None:
        c = pl_module.counters
        t = c.total_env_steps
        rate = (t - self._steps0) / max(now - self._t0, 1e-9)
        ret = "-" if self._last_return is None else f"{self._last_return:.1f}"
        pct = 100.0 * t / max(self.budget, 1)
        print(
            f"env steps {t}/{self.budget} ({pct:5.1f}%) | updates {c.updates} | episodes {c.episodes} "
            f"| last return {ret} | {rate:.1f} env steps/s",
            end=end,
            flush=True,
        )

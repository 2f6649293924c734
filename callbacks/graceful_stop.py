"""GracefulStop: on SIGINT / SIGTERM finish the update in progress, checkpoint, and stop cleanly.

A second SIGINT falls through to Python's KeyboardInterrupt. Under DDP the ranks agree on the
stop at each batch end, so every rank checkpoints the same update.
"""

from __future__ import annotations

import signal
from types import FrameType
from typing import Any

import lightning as L
from s2r_lightning.callbacks.checkpoint import EnvStepCheckpoint


class GracefulStop(L.Callback):
    def __init__(self, checkpoint: EnvStepCheckpoint) -> None:
        self.checkpoint = checkpoint
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # second Ctrl+C: stop now
        self.received = signum
        previous = self._previous.get(signum)
        if signum == signal.SIGTERM and callable(previous):
            previous(signum, frame)  # Lightning's own notifier (DDP broadcast bookkeeping)

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        # Installed after Lightning's handlers (registered when fit starts), chaining to them.
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.getsignal(sig)
            signal.signal(sig, self._handler)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        stop = self.received is not None
        if trainer.world_size > 1:
            stop = trainer.strategy.reduce_boolean_decision(stop, all=False)
        if stop:
            pl_module.stop_requested = True
            if pl_module.counters.total_env_steps != self.checkpoint.last_saved_step:
                self.checkpoint.save(trainer, pl_module)
            name = signal.Signals(self.received).name if self.received else "a signal on another rank"
            if trainer.is_global_zero:
                print(
                    f"stopped by {name} at env step {pl_module.counters.total_env_steps}; "
                    f"checkpoint {self.checkpoint.last_path} (continue with resume=last)",
                    flush=True,
                )
            trainer.should_stop = True

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

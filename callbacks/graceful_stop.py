"""GracefulStop: on SIGINT / SIGTERM finish the update in progress, checkpoint, and stop cleanly.

A second SIGINT falls through to Python's KeyboardInterrupt. Under DDP the ranks agree on the
stop at each batch end, so every rank checkpoints the same update.

`EarlySignals` records the signals that arrive before training starts (train() installs it
before anything is written): such a run stops before its first update, exit 0, and the run
directory stays usable (a plain start or resume=auto continues it).
"""

from __future__ import annotations

import signal
from types import FrameType
from typing import Any

import lightning as L
from s2r_lightning.callbacks.checkpoint import EnvStepCheckpoint


class EarlySignals:
    """SIGINT / SIGTERM handlers from the first line of train() until GracefulStop takes over."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # second Ctrl+C: stop now
        self.received = signum

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.getsignal(sig)
            signal.signal(sig, self._handler)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


class GracefulStop(L.Callback):
    def __init__(self, checkpoint: EnvStepCheckpoint, early: EarlySignals | None = None) -> None:
        self.checkpoint = checkpoint
        self.early = early
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def setup(self, trainer: L.Trainer, pl_module: Any, stage: str) -> None:
        # Before any on_train_start (the step-0 evaluation): a signal during setup stops the run
        # before its first update.
        if self.early is not None and self.early.received is not None:
            self.received = self.early.received
            pl_module.stop_requested = True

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
        if pl_module.stop_requested and self.received is not None:
            trainer.should_stop = True
            if trainer.is_global_zero:
                print(f"stopped by {signal.Signals(self.received).name} before the first update (env step "
                      f"{pl_module.counters.total_env_steps}); nothing new to checkpoint (continue with resume=auto)",
                      flush=True)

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

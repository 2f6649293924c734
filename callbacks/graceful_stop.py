"""GracefulStop: on SIGINT / SIGTERM / SIGUSR2 finish the update in progress, checkpoint, and stop cleanly.

A second SIGINT falls through to Python's KeyboardInterrupt. Under DDP the ranks agree on the
stop at each batch end, so every rank checkpoints the same update, and before the first update.

The handlers replace Lightning's (registered when fit starts) from the first callback's
on_train_start on (`first()`): Lightning's SIGTERM notifier broadcasts from inside the handler,
which under DDP can meet another collective on the same rank, such as an evaluation's broadcast.

SIGUSR2 is the notice submitit sends `signal_delay_s` before a job's time limit
(conf/hydra/launcher/slurm.yaml). Its own handler requeues the job and exits at once, which would
lose every env step since the last periodic checkpoint. So the run stops and checkpoints first;
then, once training has shut down, the SIGUSR2 handler that was installed before this project's
(submitit's) is called: it requeues, and the requeued job continues with resume=auto. Without
such a handler SIGUSR2 stops the run like SIGTERM (exit 0).

`EarlySignals` records the signals that arrive before training starts (train() installs it
before anything is written): such a run stops before its first update, exit 0, and the run
directory stays usable (a plain start or resume=auto continues it).
"""

from __future__ import annotations

import functools
import signal
from collections.abc import Callable
from types import FrameType
from typing import Any

import lightning as L
from s2r_lightning.callbacks.checkpoint import EnvStepCheckpoint

#: the cluster's time-limit notice (submitit's default; absent on Windows)
REQUEUE_SIGNAL: int | None = getattr(signal, "SIGUSR2", None)
STOP_SIGNALS: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM) + ((REQUEUE_SIGNAL,) if REQUEUE_SIGNAL else ())


class EarlySignals:
    """Stop-signal handlers from the first line of train() until GracefulStop takes over."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}
        self._deferred: Callable[[], Any] | None = None

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # second Ctrl+C: stop now
        self.received = signum

    def install(self) -> None:
        for sig in STOP_SIGNALS:
            self._previous[sig] = signal.getsignal(sig)
            signal.signal(sig, self._handler)

    def owns(self, handler: Any) -> bool:
        """Is `handler` this object's own (what install() put in place)?"""
        return handler == self._handler  # bound methods compare by function and instance

    def previous(self, sig: int) -> Any:
        """The handler install() replaced for `sig` (None before install())."""
        return self._previous.get(sig)

    def defer(self, action: Callable[[], Any]) -> None:
        """Run `action` in restore(), once the previous handlers are back."""
        self._deferred = action

    def restore(self) -> None:
        """Put back the handlers install() replaced, then run the deferred action, if any (a
        SIGUSR2 handed on to the handler before ours: train() calls this after Trainer.fit)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        action, self._deferred = self._deferred, None
        if action is not None:
            action()


class GracefulStop(L.Callback):
    """Stops at the next update boundary after a stop signal, with a checkpoint of that env step.

    `early` (train()'s EarlySignals) hands over what arrived before training and, for SIGUSR2,
    runs the previous handler once Trainer.fit has returned; without it that handler is called
    at the end of on_train_end.
    """

    def __init__(self, checkpoint: EnvStepCheckpoint, early: EarlySignals | None = None) -> None:
        self.checkpoint = checkpoint
        self.early = early
        self.received: int | None = None
        self._previous: dict[int, Any] = {}
        self._hand_over = False  # stopped for this process's own SIGUSR2: pass it on at the end

    def setup(self, trainer: L.Trainer, pl_module: Any, stage: str) -> None:
        # Before any on_train_start (the step-0 evaluation): a signal during setup stops the run
        # before its first update.
        if self.early is not None and self.early.received is not None:
            self.received = self.early.received
            pl_module.stop_requested = True

    def first(self) -> L.Callback:
        """The callback that puts this one's handlers in place; it goes first in the trainer's list,
        so they are active during the step-0 (or resume) evaluation, which runs in another
        callback's on_train_start before this one's."""
        return _TakeOver(self)

    def take_over(self, trainer: L.Trainer, pl_module: Any) -> None:
        """Replace the stop-signal handlers (Lightning's, registered when fit starts, and
        EarlySignals') with this callback's, and agree across ranks on a stop that arrived before."""
        if not self._previous:
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.getsignal(sig)
                signal.signal(sig, self._handler)
        if self.early is not None and self.early.received is not None and self.received is None:
            self.received = self.early.received  # arrived after setup(): before the first update too
        if self._any_rank(trainer):
            pl_module.stop_requested = True  # every rank skips the step-0 evaluation together

    def _any_rank(self, trainer: L.Trainer) -> bool:
        """Has this rank or another received a stop signal? (collective under DDP)"""
        stop = self.received is not None
        if trainer.world_size > 1:
            stop = trainer.strategy.reduce_boolean_decision(stop, all=False)
        return stop

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # second Ctrl+C: stop now
        self.received = signum
        # Nothing is passed on here. Not SIGUSR2: its handler (a requeue) waits for the checkpoint.
        # Not SIGTERM to Lightning's notifier: under DDP it broadcasts from inside the handler
        # (while this rank may be in another collective) and makes Lightning raise at a batch end
        # on this rank alone; the ranks agree on the stop at each batch end (on_train_batch_end).

    def _requeue_handler(self) -> Callable[..., Any] | None:
        """The SIGUSR2 handler from before this project's own (EarlySignals' stands for the one it
        replaced); None when there was none to call (SIG_DFL, SIG_IGN)."""
        if REQUEUE_SIGNAL is None:
            return None
        handler = self._previous.get(REQUEUE_SIGNAL)
        if self.early is not None and self.early.owns(handler):
            handler = self.early.previous(REQUEUE_SIGNAL)
        return handler if callable(handler) else None

    def _plan_hand_over(self) -> str:
        """On a stop for SIGUSR2 with a handler to pass it to, mark the hand-over for the end of
        training; returns what the stop line says about it ('' otherwise)."""
        if self.received != REQUEUE_SIGNAL or self._requeue_handler() is None:
            return ""
        self._hand_over = True
        return f"; {signal.Signals(self.received).name} goes on to the handler installed before ours (a requeue)"

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        # After the evaluation callback's on_train_start: a signal during that evaluation, on any
        # rank, stops the run before its first update (the resumed run plays the evaluation first).
        self.take_over(trainer, pl_module)  # the handlers are in place already when first() ran
        if pl_module.stop_requested:
            trainer.should_stop = True
            then = self._plan_hand_over()
            name = signal.Signals(self.received).name if self.received else "a signal on another rank"
            if trainer.is_global_zero:
                print(f"stopped by {name} before the first update (env step "
                      f"{pl_module.counters.total_env_steps}); nothing new to checkpoint (continue with resume=auto){then}",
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
            then = self._plan_hand_over()
            if trainer.is_global_zero:
                print(
                    f"stopped by {name} at env step {pl_module.counters.total_env_steps}; "
                    f"checkpoint {self.checkpoint.last_path} (continue with resume=last){then}",
                    flush=True,
                )
            trainer.should_stop = True

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        handler = self._requeue_handler() if self._hand_over else None
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()
        if handler is None:
            return
        self._hand_over = False
        hand_over = functools.partial(handler, REQUEUE_SIGNAL, None)
        if self.early is not None:
            self.early.defer(hand_over)  # after Trainer.fit has returned: loggers closed, lock held
        else:
            hand_over()


class _TakeOver(L.Callback):
    """GracefulStop.first(): installs its handlers at the very start of on_train_start."""

    def __init__(self, stop: GracefulStop) -> None:
        self.stop = stop

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        self.stop.take_over(trainer, pl_module)

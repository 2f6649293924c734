"""Training-side reporting: finished-episode rows and an env-step progress bar."""

from __future__ import annotations

import statistics
import sys
import time
from typing import Any

import lightning as L
from s2r_lightning.callbacks.eta import EtaEstimator, evaluations_left, hms


class TrainEpisodeLogger(L.Callback):
    """Logs train/episode_return and train/episode_length rows (with env_step) as episodes end.

    Also flushes the module's accumulated update metrics at the end of a run that trained to its
    budget in this process: at the end of its last batch, before the checkpoint of that batch is
    written (callbacks run in list order and this one precedes the checkpoint's), so the final
    checkpoint holds no partial sums and a kill after it loses no row; again at the end of
    training for a run that stopped early on its evaluation target. Not after a stop on a
    signal: the partial interval's sums are in the stop's checkpoint, and the process that
    resumes it writes that interval's row where an uninterrupted run would. Not in a process
    that made no update (a finished run resumed): its sums are the checkpoint's.
    """

    def __init__(self) -> None:
        self._updates_at_start: int | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        self._updates_at_start = int(pl_module.counters.updates)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        self._drain(trainer, pl_module)
        if trainer.datamodule.budget_spent():
            pl_module.flush_metrics()

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        self._drain(trainer, pl_module)
        trained = self._updates_at_start is None or pl_module.counters.updates != self._updates_at_start
        if trained and not getattr(pl_module, "stop_requested", False):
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
    """Progress in env steps of the budget: a TQDM bar on a terminal (Lightning's TQDMProgressBar,
    driven by env steps instead of batches), plain lines otherwise (CI, batch logs). Both show the
    rate of the phase the run is in, elapsed time and ETA (callbacks/eta.py: "measuring" until
    the update phase has a rate; evaluations still due are added at their measured duration),
    updates, episodes and the last training return. Every evaluation is one line
    (`eval at env step N: mean +- std`); the run ends with a summary line. `progress=False`
    (`logger.progress=false`, `logger=quiet`): no bar and no progress lines, the evaluation lines
    and the summary still.
    """

    def __init__(self, budget_env_steps: int, *, every_s: float = 2.0, run_dir: str | None = None,
                 window_s: float = 120.0, tty: bool | None = None, progress: bool = True) -> None:
        self.budget = budget_env_steps
        self.every_s = every_s
        self.run_dir = run_dir
        self.progress = progress
        self.tty = (sys.stdout.isatty() if tty is None else tty) and progress
        self.window_s = window_s
        self._eta = EtaEstimator(budget_env_steps, window_s=window_s)
        self._t0 = 0.0
        self._last_print = 0.0
        self._last_return: float | None = None
        self._bar: Any = None
        self._evals_seen = 0
        self._eval_every: int | None = None
        self._eval_s: list[float] = []  # measured seconds of each evaluation during training
        self._prev_batch_end: float | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        self._t0 = time.perf_counter()
        self._steps0 = pl_module.counters.total_env_steps
        self._eta = EtaEstimator(self.budget, init_env_steps=self._init_env_steps(trainer, pl_module),
                                 window_s=self.window_s)
        self._eta.start(self._t0, self._steps0, pl_module.counters.updates)
        evaluation = self._evaluation(trainer)
        self._eval_every = None if evaluation is None else evaluation.every
        if self.tty and trainer.is_global_zero:
            from lightning.pytorch.callbacks.progress.tqdm_progress import Tqdm

            self._bar = Tqdm(total=self.budget, initial=self._steps0, desc="env steps", unit="step",
                             dynamic_ncols=True, file=sys.stdout, leave=True,
                             # tqdm's own rate / ETA are whole-run means: ours (postfix) are windowed
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} | {postfix}")
        self._report_evals(trainer, pl_module)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        now = time.perf_counter()
        finished = trainer.datamodule.collector.finished
        if finished:
            self._last_return = finished[-1].episode_return
        if not trainer.is_global_zero:
            return
        new_evals = len(self._evaluation_history(trainer)) - self._evals_seen
        if new_evals > 0 and self._prev_batch_end is not None:
            # they ran after this callback in the previous batch end: the gap is (mostly) theirs
            self._eval_s.append((now - self._prev_batch_end) / new_evals)
        self._prev_batch_end = now
        self._report_evals(trainer, pl_module)
        if self.progress and now - self._last_print >= self.every_s:
            self._last_print = now
            self._eta.add(now, pl_module.counters.total_env_steps, pl_module.counters.updates)
            self._show(pl_module, now)

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        if not trainer.is_global_zero:
            return
        now = time.perf_counter()
        self._eta.add(now, pl_module.counters.total_env_steps, pl_module.counters.updates)
        self._report_evals(trainer, pl_module)
        if self.progress:
            self._show(pl_module, now)
        if self._bar is not None:
            self._bar.close()
        history = self._evaluation_history(trainer)
        final = f"final eval {history[-1]['mean']:.1f} ± {history[-1]['std']:.1f} at env step {int(history[-1]['env_step'])}" if history else "no evaluation"
        where = f" | run dir {self.run_dir}" if self.run_dir else ""
        state = "stopped" if getattr(pl_module, "stop_requested", False) else "done"
        print(f"{state}: {pl_module.counters.total_env_steps} env steps | {final} | wall {hms(now - self._t0)} "
              f"(training time over all segments {hms(pl_module.elapsed_s())}){where}", flush=True)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _evaluation(trainer: L.Trainer) -> Any:
        from s2r_lightning.callbacks.evaluation import Evaluation

        for cb in trainer.callbacks:
            if isinstance(cb, Evaluation):
                return cb
        return None

    @classmethod
    def _evaluation_history(cls, trainer: L.Trainer) -> list[dict[str, float]]:
        evaluation = cls._evaluation(trainer)
        return [] if evaluation is None else evaluation.history

    @staticmethod
    def _init_env_steps(trainer: L.Trainer, pl_module: Any) -> int:
        """Where the random-action phase ends, in env steps over all ranks."""
        datamodule = trainer.datamodule
        repeat = int(datamodule.collector.env.action_repeat)
        return int(datamodule.cfg.init_steps) * repeat * int(pl_module.counters.world_size)

    def _evaluations_s(self, env_step: int) -> float:
        """Seconds the evaluations still due will take, at their measured median (0: none measured)."""
        if self._eval_every is None or not self._eval_s:
            return 0.0
        return evaluations_left(env_step, self.budget, self._eval_every) * statistics.median(self._eval_s)

    def _report_evals(self, trainer: L.Trainer, pl_module: Any) -> None:
        history = self._evaluation_history(trainer)
        for h in history[self._evals_seen:]:
            self._write(f"eval at env step {int(h['env_step'])}: {h['mean']:.1f} ± {h['std']:.1f}")
        self._evals_seen = len(history)

    def _write(self, line: str) -> None:
        if self._bar is not None:
            self._bar.write(line)
        else:
            print(line, flush=True)

    def status(self, pl_module: Any, now: float) -> str:
        c = pl_module.counters
        rate = self._eta.rate()
        eta = self._eta.eta(extra_s=self._evaluations_s(c.total_env_steps))
        ret = "-" if self._last_return is None else f"{self._last_return:.1f}"
        rate_s = f"{rate:.1f}" if rate is not None else "-"
        return (f"updates {c.updates} | episodes {c.episodes} | last return {ret} | {rate_s} env steps/s "
                f"| elapsed {hms(now - self._t0)} | ETA {eta}")

    def _show(self, pl_module: Any, now: float) -> None:
        t = pl_module.counters.total_env_steps
        if self._bar is not None:
            self._bar.update(t - self._bar.n)
            self._bar.set_postfix_str(self.status(pl_module, now), refresh=True)
            return
        pct = 100.0 * t / max(self.budget, 1)
        print(f"env steps {t}/{self.budget} ({pct:5.1f}%) | {self.status(pl_module, now)}", flush=True)

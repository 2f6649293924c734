"""Evaluation: deterministic episodes in a separate environment every `every` env steps and at the end.

Logs eval/episode_return (mean) and eval/episode_return_std against env_step, and writes a video
of the first episode as an mp4 in the run directory and an animated GIF in TensorBoard.

Each result also reaches Lightning as a callback metric on every rank (`eval/episode_return`,
`eval/episode_return_std`, `eval/env_step`), so `ModelCheckpoint(monitor="eval/episode_return",
mode="max")` works as usual. Lightning's `EarlyStopping` and `ModelCheckpoint` act at epoch or
validation ends, which an env-interaction stream (one epoch, no validation loop) reaches only when
its budget is spent: every evaluation here counts as a validation end for them. So a
`ModelCheckpoint` without a step or time trigger of its own keeps its top-k by evaluation (it is
told not to save at the epoch's end instead); one with `every_n_train_steps` or
`train_time_interval` keeps Lightning's schedule (in optimiser steps: several per update).
`target_return` stops the run at the first evaluation whose mean return reaches it (the end-of-run
checkpoint is written as usual).

A stop signal during an evaluation (`interrupted()` turns true) ends it between two env steps:
nothing of it is logged or published, its env's state goes back to where the evaluation began,
and the run stops with its checkpoint at that env step. The resumed run plays the evaluation
first, at the env step it was due, exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint

from s2r_lightning.counters import crossed
from s2r_lightning.metrics_log import NonFiniteLossError


def _frame_hwc(obs: np.ndarray) -> np.ndarray:
    """Newest RGB frame (H, W, 3) of a stacked channels-first observation."""
    return np.ascontiguousarray(obs[-3:].transpose(1, 2, 0))


def even_frames(frames: list[np.ndarray]) -> list[np.ndarray]:
    """(H, W, 3) frames with H and W made even by repeating the last row / column: H.264 in
    yuv420p needs even sides, and ffmpeg writes an empty file for an odd one (an 85 x 85 render)."""
    h, w = frames[0].shape[:2]
    pad = ((0, h % 2), (0, w % 2), (0, 0))
    return frames if pad == ((0, 0), (0, 0), (0, 0)) else [np.pad(f, pad, mode="edge") for f in frames]


def write_mp4(path: Path, frames: list[np.ndarray], fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.mp4")
    # macro_block_size=1: frames of any size (100x100 is not a multiple of 16).
    imageio.mimwrite(tmp, even_frames(frames), fps=fps, macro_block_size=1)
    tmp.replace(path)


def tensorboard_gif(tag: str, frames: list[np.ndarray], fps: int) -> Any:
    """A TensorBoard image summary holding an animated GIF (TensorBoard plays GIFs; no moviepy)."""
    import imageio.v2 as imageio
    from tensorboard.compat.proto.summary_pb2 import Summary

    buf = io.BytesIO()
    imageio.mimwrite(buf, frames, format="GIF", duration=1.0 / fps, loop=0)
    h, w = frames[0].shape[:2]
    image = Summary.Image(height=h, width=w, colorspace=3, encoded_image_string=buf.getvalue())
    return Summary(value=[Summary.Value(tag=tag, image=image)])


class Evaluation(L.Callback):
    """Runs on rank 0; the env comes from `make_env()` (its own seed and background source)."""

    def __init__(
        self,
        make_env: Callable[[], Any],
        *,
        every: int,
        episodes: int = 10,
        video_dir: str | Path | None = None,
        video_fps: int = 30,
        csv_path: str | Path | None = None,
        target_return: float | None = None,
        interrupted: Callable[[], bool] | None = None,
    ) -> None:
        if every < 1 or episodes < 1:
            raise ValueError(f"eval.every ({every}) and eval.episodes ({episodes}) must be >= 1")
        self.target_return = target_return
        self.interrupted = interrupted
        self._make_env = make_env
        self.every = every
        self.episodes = episodes
        self.video_dir = Path(video_dir) if video_dir is not None else None
        self.video_fps = video_fps
        self.csv_path = Path(csv_path) if csv_path is not None else None
        self._env: Any = None
        self._last_eval_step = -1
        self.history: list[dict[str, float]] = []

    def _stop_signalled(self) -> bool:
        return self.interrupted is not None and self.interrupted()

    def evaluate(self, pl_module: Any) -> dict[str, float] | None:
        """Play `episodes` deterministic episodes; return {'mean', 'std'} of their returns, or
        None when a stop signal ended them (the env's state restored, nothing logged)."""
        if self._env is None:
            self._env = self._make_env()
        began = self._env.state_dict() if self.interrupted is not None else None
        returns: list[float] = []
        frames: list[np.ndarray] = []
        record = self.video_dir is not None and len(self._env.observation_shape) == 3
        for ep in range(self.episodes):
            step = self._env.reset()
            total = 0.0
            if ep == 0 and record:
                frames.append(_frame_hwc(step.obs))
            while not step.last:
                if self._stop_signalled():
                    self._env.load_state_dict(began)  # the resumed run replays it from here
                    return None
                step = self._env.step(pl_module.act_numpy(step.obs, deterministic=True))
                total += step.reward
                if ep == 0 and record:
                    frames.append(_frame_hwc(step.obs))
            returns.append(total)
        result = {"mean": float(np.mean(returns)), "std": float(np.std(returns))}
        env_step = pl_module.counters.total_env_steps
        row = {
            "eval/episode_return": result["mean"],
            "eval/episode_return_std": result["std"],
            "env_step": float(env_step),
        }
        if hasattr(pl_module, "elapsed_s"):  # training wall time at this evaluation
            row["perf/elapsed_s"] = pl_module.elapsed_s()
        for logger in pl_module.loggers:
            logger.log_metrics(row, step=env_step)
        if record and frames:
            assert self.video_dir is not None
            write_mp4(self.video_dir / f"eval_{env_step:09d}.mp4", frames, self.video_fps)
            for logger in pl_module.loggers:
                writer = getattr(logger, "experiment", None)
                if hasattr(writer, "_get_file_writer"):  # TensorBoard's SummaryWriter
                    writer._get_file_writer().add_summary(tensorboard_gif("eval/video", frames, self.video_fps), env_step)
        self.history.append({"env_step": float(env_step), **result})
        self._last_eval_step = env_step
        if self.csv_path is not None:
            self._append_csv(env_step, returns, pl_module)
        return result

    def _append_csv(self, env_step: int, returns: list[float], pl_module: Any) -> None:
        """eval.csv: one dense row per evaluation (every episode's return, too), beside metrics.csv.
        A resumed run drops the rows past its checkpoint (`truncate_csv`) and appends."""
        import csv

        new = not self.csv_path.exists()
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        with self.csv_path.open("a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(["env_step", "updates", "episodes", "return_mean", "return_std", "return_min",
                            "return_max", "n_episodes", "returns", "elapsed_s"])
            c = pl_module.counters
            elapsed = pl_module.elapsed_s() if hasattr(pl_module, "elapsed_s") else float("nan")
            w.writerow([env_step, c.updates, c.episodes, f"{np.mean(returns):.6g}", f"{np.std(returns):.6g}",
                        f"{np.min(returns):.6g}", f"{np.max(returns):.6g}", len(returns),
                        " ".join(f"{r:.6g}" for r in returns), f"{elapsed:.3f}"])

    def truncate_csv(self, keep_until_env_step: int) -> None:
        """On resume: keep eval.csv rows up to the checkpoint's env step (the rest is redone)."""
        if self.csv_path is None or not self.csv_path.exists():
            return
        lines = self.csv_path.read_text().splitlines(keepends=True)
        kept = lines[:1]
        for line in lines[1:]:
            head = line.split(",", 1)[0]
            if not head.strip().isdigit() or int(head) > keep_until_env_step or not line.endswith("\n"):
                break
            kept.append(line)
        tmp = self.csv_path.with_suffix(".csv.tmp")
        tmp.write_text("".join(kept))
        tmp.replace(self.csv_path)

    def _due(self, pl_module: Any) -> bool:
        t = pl_module.counters.total_env_steps
        return crossed(t, self._last_eval_step, self.every)

    @staticmethod
    def _saves_at_evaluations(callback: Any) -> bool:
        """A ModelCheckpoint with no step or time trigger (its saves would come only at the end)."""
        return (isinstance(callback, ModelCheckpoint) and not callback._every_n_train_steps
                and callback._train_time_interval is None)

    def on_train_start(self, trainer: L.Trainer, pl_module: Any) -> None:
        for callback in trainer.callbacks:
            if self._saves_at_evaluations(callback) and callback._save_on_train_epoch_end is None:
                # its saves come at the evaluations (the validation ends of this stream), not
                # once at the epoch's end with the score of an evaluation already saved
                callback._save_on_train_epoch_end = False
        # RAD evaluates at step 0 too: every curve starts at the untrained policy.
        if pl_module.stop_requested:  # a signal arrived during setup: stop without evaluating
            return
        # every rank takes the same branch: the counters are in sync across ranks
        if pl_module.counters.total_env_steps == 0 and self._last_eval_step < 0:
            self._evaluate_and_publish(trainer, pl_module, stopping=True)
        elif self._due(pl_module):  # resumed from a stop that interrupted this step's evaluation
            self._evaluate_and_publish(trainer, pl_module, stopping=True)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        if self._due(pl_module):
            self._evaluate_and_publish(trainer, pl_module, stopping=True)

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        if pl_module.stop_requested:  # interrupted: the resumed run evaluates on schedule
            return
        if pl_module.counters.total_env_steps != self._last_eval_step:
            self._evaluate_and_publish(trainer, pl_module, stopping=False)

    def _evaluate_and_publish(self, trainer: L.Trainer, pl_module: Any, *, stopping: bool) -> None:
        """Rank 0 plays the episodes; every rank gets the result as callback metrics and the same
        stop decision (one broadcast per evaluation, off the hot path)."""
        env_step = pl_module.counters.total_env_steps
        result: dict[str, Any] | None = {"mean": 0.0, "std": 0.0}
        if trainer.world_size > 1:
            pl_module.check_finite()  # every rank together: the NaN policy is not played at all
        if trainer.is_global_zero:
            try:
                result = self.evaluate(pl_module)
            except NonFiniteLossError as err:  # a non-finite action: the other ranks wait in the broadcast
                if trainer.world_size == 1:
                    raise
                result = {"non_finite": str(err)}
        if result is None:
            result = {"interrupted": True}
        if trainer.world_size > 1:
            result = trainer.strategy.broadcast(result, src=0)
            if "non_finite" in result:
                raise NonFiniteLossError(result["non_finite"])
            if not result.get("interrupted"):
                self._last_eval_step = env_step
        if result.get("interrupted"):
            if trainer.is_global_zero:
                print(f"eval: the evaluation at env step {env_step} was interrupted by a stop signal; "
                      "the resumed run plays it first", flush=True)
            return
        metrics = trainer.callback_metrics
        metrics["eval/episode_return"] = torch.tensor(result["mean"])
        metrics["eval/episode_return_std"] = torch.tensor(result["std"])
        metrics["eval/env_step"] = torch.tensor(float(env_step))
        for callback in trainer.callbacks:
            # every rank: saving a checkpoint is collective under DDP
            if self._saves_at_evaluations(callback) and callback._save_on_train_epoch_end is False:
                callback.on_validation_end(trainer, pl_module)
        if not stopping:
            return
        for callback in trainer.callbacks:
            # Lightning's own check (patience, min_delta, DDP-wide decision), run where a validation
            # end would run it; a test pins this use of its internal method to the Lightning release.
            if isinstance(callback, EarlyStopping) and not callback._should_skip_check(trainer):
                callback._run_early_stopping_check(trainer)
        if self.target_return is not None and result["mean"] >= self.target_return:
            if trainer.is_global_zero:
                print(f"eval: return {result['mean']:.1f} at env step {env_step} reached eval.target_return="
                      f"{self.target_return:g}: stopping", flush=True)
            trainer.should_stop = True

    def state_dict(self) -> dict[str, Any]:
        # The eval env's own RNG (task randomness, backgrounds) is part of an exact resume.
        env_state = self._env.state_dict() if self._env is not None else None
        return {"last_eval_step": self._last_eval_step, "history": list(self.history), "env": env_state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._last_eval_step = int(state["last_eval_step"])
        self.history = list(state["history"])
        if state.get("env") is not None:
            if self._env is None:
                self._env = self._make_env()
            self._env.load_state_dict(state["env"])

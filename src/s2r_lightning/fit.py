"""Composition root: config -> env, buffer, module, callbacks -> Trainer.fit -> metrics.

One training run (or its resume) from a composed config; the command line around it is
`s2r_lightning.train`, which imports this module only once the config has passed validation.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import DictConfig, OmegaConf

from s2r_lightning import build, precision, rundir, threads
from s2r_lightning.budget import config_ranks, final_step
from s2r_lightning.callbacks import (
    EnvStepCheckpoint,
    EnvStepProgress,
    Evaluation,
    GracefulStop,
    TrainEpisodeLogger,
)
from s2r_lightning.callbacks.checkpoint import RunDirCheckpointIO
from s2r_lightning.callbacks.graceful_stop import EarlySignals
from s2r_lightning.config import ConfigError, check_derived_seeds, validate
from s2r_lightning.counters import Counters
from s2r_lightning.cpu_alloc import keep_freed_memory
from s2r_lightning.data.datamodule import EnvDataModule, StreamConfig

#: run-directory locks held by this process (released by the kernel when it exits)
_LOCKS: list[rundir.RunDirLock] = []


def process_rank() -> int:
    """This process's global rank from the launcher's environment (0 when not distributed)."""
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    return int(getattr(rank_zero_only, "rank", 0) or 0)


def _start(cfg: DictConfig) -> rundir.Start:
    """Which checkpoint this run continues from (read-only; rank > 0 follows rank 0)."""
    if cfg.resume is None and process_rank() > 0:
        return rundir.Start(None)  # a DDP worker re-launched by rank 0, which has checked run_dir
    try:
        return rundir.decide_start(Path(cfg.run_dir), None if cfg.resume is None else str(cfg.resume))
    except rundir.RunDirError as err:
        raise ConfigError(str(err)) from None


#: config sections a resumed run must share with its checkpoint (the rest may change: budget,
#: evaluation and checkpoint cadence, logging, accelerator)
RESUME_KEYS = ("seed", "task", "agent", "setting", "env", "replay", "trainer.devices", "trainer.num_nodes")


def _resume_state(cfg: DictConfig, ckpt_path: Path) -> tuple[int, int | None]:
    """Check the checkpoint was made by this config; return (its env step, total over ranks; the
    env step of the last evaluation it holds, None for a checkpoint without evaluation state)."""
    import torch

    # rundir.decide_start chose it only if it loads as this project's checkpoint
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False, mmap=True)
    saved = ckpt["run_config"]
    now = rundir.flatten(OmegaConf.to_container(cfg, resolve=True))
    then = rundir.flatten(saved)
    diffs, newer = [], []
    for key in RESUME_KEYS:
        a = {k: v for k, v in then.items() if k == key or k.startswith(key + ".")}
        b = {k: v for k, v in now.items() if k == key or k.startswith(key + ".")}
        for sub in sorted(set(a) | set(b)):
            if sub not in a:  # a key added to the project after the checkpoint was written
                newer.append(f"{sub}={b[sub]!r}")
            elif a.get(sub) != b.get(sub):
                diffs.append(f"{sub}: {a.get(sub)!r} -> {b.get(sub)!r}")
    if newer and process_rank() == 0:
        print(f"note: the checkpoint predates {', '.join(newer)} (new settings; their defaults keep the old behaviour)",
              flush=True)
    diffs.sort(key=lambda d: (not d.split(":")[0].endswith(".name"), d))  # task/agent/setting first
    if diffs and not cfg.allow_config_change:
        shown = "; ".join(diffs[:6]) + ("; ..." if len(diffs) > 6 else "")
        raise ConfigError(f"resume: the checkpoint was made with another config ({shown}); allowed: the same config, or allow_config_change=true")
    c = ckpt["counters"]
    evals = [v for v in ckpt.get("callbacks", {}).values() if isinstance(v, dict) and "last_eval_step" in v]
    return int(c["env_steps"]) * int(c.get("world_size", 1)), (int(evals[0]["last_eval_step"]) if evals else None)


def _check_resume_layout(ckpt_path: Path, module: Any, replay_layout: dict[str, Any]) -> None:
    """A checkpoint loads into this run only if every parameter and the replay keep their shapes:
    a config change the checks let through (allow_config_change=true) may not change them.
    ConfigError (one line) naming the first differences, before anything is written."""
    import torch

    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False, mmap=True)
    then = {k: tuple(v.shape) for k, v in ckpt["state_dict"].items()}
    now = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    diffs = [f"{k}: {then.get(k, 'absent')} -> {now.get(k, 'absent')}" for k in sorted(set(then) | set(now))
             if then.get(k) != now.get(k)]
    if diffs:
        shown = "; ".join(diffs[:3]) + ("; ..." if len(diffs) > 3 else "")
        raise ConfigError(f"resume: this config builds networks of other shapes than the checkpoint's ({shown}); "
                          "allowed: changes that keep every parameter's shape (learning rates, schedules, cadences)")
    saved = ckpt.get(EnvDataModule.__qualname__, {}).get("buffer", {}).get("config")
    if saved is not None and saved != replay_layout:
        changed = "; ".join(f"{k}: {saved.get(k)!r} -> {v!r}" for k, v in replay_layout.items() if saved.get(k) != v)
        raise ConfigError(f"resume: the checkpoint's replay has another layout ({changed}); allowed: the "
                          "checkpoint's replay.capacity, render size and task")


def _loggers(cfg: DictConfig, resume_step: int | None) -> list[Any]:
    from s2r_lightning.loggers import RunCSVLogger, RunTensorBoardLogger

    loggers: list[Any] = []
    if cfg.logger.csv:
        loggers.append(RunCSVLogger(cfg.run_dir, keep_until_env_step=resume_step))
    if cfg.logger.tensorboard:
        # purge_step: TensorBoard hides events a killed run wrote after its last checkpoint.
        extra = {"purge_step": resume_step + 1} if resume_step is not None else {}
        loggers.append(RunTensorBoardLogger(save_dir=cfg.run_dir, name="tensorboard", version="", default_hp_metric=False, **extra))
    if cfg.logger.get("wandb") is not None:  # logger=wandb (conf/logger/wandb.yaml)
        from s2r_lightning.loggers import wandb_logger

        loggers.append(wandb_logger(OmegaConf.to_container(cfg, resolve=True), resuming=resume_step is not None))
    return loggers


def _strategy(t: DictConfig) -> Any:
    """`ddp` runs several backward passes per step (critic, actor, alpha, aux), each reaching only
    part of the parameters: DDP must look for unused parameters at every backward. `auto` with
    several devices or nodes means the same DDP."""
    name = str(t.strategy)
    several = t.devices == "auto" or int(t.devices) > 1 or int(t.num_nodes) > 1
    if name == "ddp" or (name == "auto" and several):
        from lightning.pytorch.strategies import DDPStrategy

        return DDPStrategy(find_unused_parameters=True)
    return name


def _device(t: DictConfig) -> Any:
    """The device this run's module will live on (what `auto` precision is resolved for)."""
    import torch

    wants_gpu = str(t.accelerator) in ("auto", "gpu", "cuda")
    return torch.device("cuda" if wants_gpu and torch.cuda.is_available() else "cpu")


def _local_ranks(t: DictConfig) -> int:
    """Processes this run starts on this machine, which share its CPU cores (each GPU rank renders
    and acts on them too): trainer.devices, or for `auto` the GPUs torch sees (1 without)."""
    import torch

    if isinstance(t.devices, int):
        return int(t.devices)
    return max(1, torch.cuda.device_count()) if _device(t).type == "cuda" else 1


def resolved_precision(cfg: DictConfig) -> str:
    """trainer.precision (`32-true` | `bf16-mixed` | `auto`) resolved for this run's device."""
    try:
        return precision.resolve(str(cfg.trainer.precision), _device(cfg.trainer))
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _in_multirun() -> bool:
    """Is this process a job of a Hydra -m sweep?"""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _leading_int(value: str) -> int:
    """SLURM's per-node counts read `4` or `4(x2)`: the leading integer (0 for none)."""
    import re

    found = re.match(r"\d+", value)
    return int(found.group()) if found else 0


def _check_ranks(t: DictConfig) -> None:
    """Refuse, in one line and before anything is written, a layout of ranks that would hang or
    shrink without a word: several ranks under accelerator=auto on a machine without a GPU (CPU
    processes), several nodes outside a cluster launch (rank 0 waits for nodes that never come),
    ranks per node other than SLURM's tasks per node (Lightning takes one rank per SLURM task), and
    several ranks in a -m sweep job outside SLURM (Lightning starts each extra rank by running
    the command again, which a sweep job's command cannot be)."""
    import os

    from lightning.fabric.plugins.environments import SLURMEnvironment, TorchElasticEnvironment

    device, devices = _device(t), t.devices
    if isinstance(devices, int) and devices > 1 and str(t.accelerator) == "auto" and device.type == "cpu":
        raise ConfigError(f"trainer.devices={devices} is invalid with trainer.accelerator=auto on a machine where torch "
                          f"sees no CUDA GPU (it would start {devices} CPU processes); allowed: 1, or "
                          "trainer.accelerator=cpu for data-parallel training on CPU cores")
    local = _local_ranks(t)
    slurm = SLURMEnvironment.detect()
    if int(t.num_nodes) > 1 and not (slurm or TorchElasticEnvironment.detect()):
        raise ConfigError(f"trainer.num_nodes={t.num_nodes} is invalid outside a cluster launch (no SLURM tasks, no "
                          "torchrun here: rank 0 would wait for nodes that never come); allowed: 1, or a launch "
                          "under srun or torchrun")
    if slurm:
        per_node = _leading_int(os.environ.get("SLURM_NTASKS_PER_NODE", "")) or None
        if per_node is not None and per_node != local:
            raise ConfigError(f"trainer.devices={devices} ({local} rank(s) per node) is invalid with SLURM's {per_node} "
                              "task(s) per node: Lightning runs one rank per SLURM task; allowed: tasks per node "
                              "(hydra.launcher.tasks_per_node, srun --ntasks-per-node) equal to trainer.devices")
        nodes = _leading_int(os.environ.get("SLURM_NNODES", "")) or None
        if nodes is not None and nodes != int(t.num_nodes):
            raise ConfigError(f"trainer.num_nodes={t.num_nodes} is invalid with SLURM's {nodes} node(s); allowed: "
                              f"trainer.num_nodes={nodes}, or hydra.launcher.nodes (srun --nodes) = trainer.num_nodes")
    elif local > 1 and _in_multirun():
        raise ConfigError(f"trainer.devices={devices} ({local} ranks) is invalid in a -m sweep job outside SLURM: "
                          "Lightning starts each extra rank by running the command again; allowed: one rank per "
                          "sweep job (LAUNCHER=local gives each job its own GPU), a multi-GPU run without -m, or "
                          "LAUNCHER=slurm with tasks_per_node = gpus_per_node = trainer.devices")


def _check_derived_seeds(cfg: DictConfig) -> None:
    """The seed check of `validate` with the ranks this run starts: validate counts
    devices=auto as one rank (it imports no torch), and each GPU rank derives its own seed."""
    t = cfg.trainer
    where = "" if isinstance(t.devices, int) else f" (trainer.devices={t.devices}: the GPUs torch sees)"
    check_derived_seeds(int(cfg.seed), int(cfg.eval.seed_offset), _local_ranks(t) * int(t.num_nodes), where)


def _trainer(cfg: DictConfig, callbacks: list[L.Callback], resume_step: int | None) -> L.Trainer:
    t = cfg.trainer
    loggers = _loggers(cfg, resume_step)  # outside the try: its ConfigError is not the Trainer's
    try:
        return L.Trainer(
            max_epochs=1, accelerator=t.accelerator, devices=t.devices, num_nodes=t.num_nodes,
            # Always 32-true for Lightning: the module applies its narrower bf16 policy itself
            # (encoder only, s2r_lightning.precision); Lightning's plugin would autocast the MLPs.
            strategy=_strategy(t), precision="32-true", deterministic=t.deterministic,
            # cuDNN's autotuner for the fixed-shape convolutions unless reruns must be bit-exact
            benchmark=not t.deterministic,
            # Lightning's own ModelCheckpoint only where a caller passes one (ours counts env steps)
            logger=loggers or False, callbacks=callbacks,
            enable_checkpointing=any(isinstance(c, ModelCheckpoint) for c in callbacks),
            plugins=[RunDirCheckpointIO(last_good=Path(cfg.run_dir) / "checkpoints" / "last.ckpt")],
            enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
            limit_val_batches=0, log_every_n_steps=1, default_root_dir=cfg.run_dir,
        )
    except (ValueError, TypeError, MisconfigurationException) as err:  # Lightning's checks of accelerator / strategy / devices
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        if str(t.accelerator) in ("gpu", "cuda") and _device(t).type == "cpu":
            first += f" (trainer.accelerator={t.accelerator} on a machine where torch sees no CUDA GPU; allowed here: auto, cpu)"
        raise ConfigError(f"trainer: {first}") from None


def train(cfg: DictConfig, callbacks: Sequence[L.Callback] = ()) -> dict[str, Any]:
    """Run (or resume) one training run; return its final counters, evaluation history and the
    last evaluation's mean return (`final_return`, None if the run stopped before evaluating).

    `callbacks`: Lightning callbacks added to the project's own (e.g. `ModelCheckpoint` or
    `EarlyStopping` monitoring `eval/episode_return`), after them in hook order."""
    early = EarlySignals()
    early.install()  # before anything is written: a SIGTERM from here on stops cleanly
    try:
        return _train(cfg, early, list(callbacks))
    finally:
        try:
            early.restore()  # may call a launcher's own handler (submitit's requeue raises SystemExit)
        finally:
            while _LOCKS:  # a run that returns (or raises) gives its directory up; a killed one, the kernel
                _LOCKS.pop().release()


def _train(cfg: DictConfig, early: EarlySignals, extra_callbacks: list[L.Callback]) -> dict[str, Any]:
    validate(cfg)
    _check_ranks(cfg.trainer)
    _check_derived_seeds(cfg)
    try:
        threads.apply(cfg.trainer.threads, local_ranks=_local_ranks(cfg.trainer))
    except ValueError as err:  # a bad S2R_JOBS_SHARING_CPUS
        raise ConfigError(str(err)) from None
    import torch

    torch.set_float32_matmul_precision(str(cfg.trainer.matmul_precision))  # tensor-core GPUs only
    keep_freed_memory()  # CPU updates re-mapped their activations every step (see cpu_alloc.py)
    # No banners (accelerator listings, tips, GL / MuJoCo notices): our progress and eval lines
    # say what a user needs; warnings still show.
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    from absl import logging as absl_logging  # dm_control's backend banner

    absl_logging.set_verbosity(absl_logging.WARNING)
    start = _start(cfg)
    ckpt_path = start.checkpoint
    resume_step, resume_eval = _resume_state(cfg, ckpt_path) if ckpt_path is not None else (None, None)
    L.seed_everything(int(cfg.seed), workers=False, verbose=False)
    # Built before the run directory exists: a bad task or background source leaves nothing behind.
    try:
        build.verify_backgrounds(cfg)  # every file of both splits decodes, before run_dir exists
        first_env = build.make_env(cfg, seed=int(cfg.seed), split="train")
    except ValueError as err:  # the env's own checks (camera id, sizes, background files): one line
        raise ConfigError(str(err)) from None
    repeat, ranks = int(first_env.action_repeat), config_ranks(cfg.trainer)
    if int(cfg.steps) % (repeat * ranks) and process_rank() == 0:
        per = f"the action repeat ({repeat})" if ranks == 1 else f"ranks x action repeat ({ranks} x {repeat})"
        print(f"note: steps={cfg.steps} is not a multiple of {per}: the run stops at "
              f"{final_step(int(cfg.steps), repeat, ranks)} env steps", flush=True)
    if (same := build.eval_on_train_backgrounds(cfg)) and process_rank() == 0:
        print(f"note: {same}", flush=True)
    obs_shape = tuple(first_env.observation_shape)
    action_dim = int(np.prod(first_env.action_shape))
    counters = Counters()
    module = build.module(cfg, obs_shape=obs_shape, action_dim=action_dim, counters=counters,
                          precision=resolved_precision(cfg), channels_last=cfg.trainer.channels_last)
    module.run_config = OmegaConf.to_container(cfg, resolve=True)
    if ckpt_path is not None:
        _check_resume_layout(ckpt_path, module, build.replay_layout(cfg, first_env))
    stream = StreamConfig(
        budget_env_steps=int(cfg.steps), init_steps=int(cfg.agent.init_steps),
        updates_per_step=int(cfg.agent.updates_per_step), batch_size=int(cfg.agent.batch_size),
    )
    datamodule = EnvDataModule(build.collector_factory(cfg, counters, first_env), stream)

    run_dir = Path(cfg.run_dir)
    checkpoint = EnvStepCheckpoint(run_dir / "checkpoints", every=int(cfg.checkpoint.every),
                                   keep_last=int(cfg.checkpoint.keep_last), save_best=bool(cfg.checkpoint.save_best))
    graceful = GracefulStop(checkpoint, early)
    evaluation = Evaluation(
        lambda: build.make_env(cfg, seed=int(cfg.seed) + int(cfg.eval.seed_offset), split="eval"),
        every=int(cfg.eval.every), episodes=int(cfg.eval.episodes),
        video_dir=run_dir / "videos" if cfg.eval.video else None,
        csv_path=run_dir / "eval.csv" if cfg.logger.csv else None,
        target_return=None if cfg.eval.target_return is None else float(cfg.eval.target_return),
        # a stop signal (before training: EarlySignals' record; after: GracefulStop's) ends an
        # evaluation in progress, so a cluster's grace period is not spent on its episodes
        interrupted=lambda: graceful.received is not None or early.received is not None,
    )
    # first: its handlers replace Lightning's before any on_train_start (the step-0 evaluation)
    callbacks: list[L.Callback] = [graceful.first()]
    # without progress lines the evaluations' lines and the end summary still print
    callbacks.append(EnvStepProgress(int(cfg.steps), every_s=float(cfg.logger.progress_every_s), run_dir=str(cfg.run_dir),
                                     progress=bool(cfg.logger.progress)))
    callbacks += [TrainEpisodeLogger(), build.target_ema(cfg)]
    beta = build.beta_callback(cfg)
    if beta is not None:
        callbacks.append(beta)
    callbacks += [evaluation, checkpoint, graceful, *extra_callbacks]
    trainer = _trainer(cfg, callbacks, resume_step)

    if process_rank() == 0:  # the replay must fit this machine's memory / disk: refused before any write
        build.check_replay_fits(cfg, first_env, device=_device(cfg.trainer))
    # Only now, with everything built and checked, does the run touch the disk.
    rundir.create(run_dir)  # or one line: a file in the way, read-only, no permission, no space
    if process_rank() == 0:
        lock = rundir.RunDirLock(run_dir)
        try:
            lock.acquire()  # held until this process ends (the kernel drops it even on kill -9)
        except rundir.RunDirError as err:
            raise ConfigError(str(err)) from None
        _LOCKS.append(lock)
        if _start(cfg) != start:  # decided before the lock: another process changed run_dir since
            raise ConfigError(f"run_dir={str(run_dir)!r} changed while this run was starting; allowed: start it again")
        orphans = rundir.clean_orphans(run_dir / "checkpoints")
        if orphans:
            print(f"note: removed {len(orphans)} temporary file(s) a killed checkpoint write left behind", flush=True)
        if start.notice:
            print(f"note: {start.notice}", flush=True)
        if start.abandon:
            print(f"note: the earlier attempt's outputs are in {rundir.abandon_outputs(run_dir)}", flush=True)
        if ckpt_path is None:
            rundir.write_text(run_dir, "config.yaml", build.resolved_yaml(cfg))
        elif resume_step is not None:
            if (aside := rundir.set_aside_later(run_dir, resume_step)) is not None:
                print(f"note: resuming from env step {resume_step}, older than the run's newest checkpoint "
                      f"(env step {aside[1]}): the run goes on from {resume_step} and its logs after it are "
                      f"dropped; the later checkpoints and the logs as they were are kept in {aside[0]}", flush=True)
            # rows a killed process wrote after its checkpoint, and the row of an evaluation that a
            # resume redid after a stop inside it without saving again (no update): redone again now
            evaluation.truncate_csv(resume_step if resume_eval is None else min(resume_step, resume_eval))
            changed = rundir.refresh_config(run_dir, build.resolved_yaml(cfg), resume_step)
            if changed:
                print(f"note: {changed}", flush=True)
        if ckpt_path is None:  # the resolved config as TensorBoard hparams, once per run
            from s2r_lightning.loggers import RunTensorBoardLogger, flat_hparams

            for logger in trainer.loggers:
                if isinstance(logger, RunTensorBoardLogger):
                    logger.log_hyperparams(flat_hparams(OmegaConf.to_container(cfg, resolve=True)))
    with warnings.catch_warnings():
        # An env-interaction stream lives in the main process by design (num_workers=0).
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        # training_step(dataloader_iter) is deliberate: nothing is prefetched (see module.py).
        warnings.filterwarnings("ignore", message=".*dataloader_iter.*")
        warnings.filterwarnings("ignore", message=".*LeafSpec.*")
        # A ModelCheckpoint on a step schedule saves the state after the update: the state an RL
        # run resumes from; the pre-step copy Lightning's warning suggests would be a stale one.
        warnings.filterwarnings("ignore", message="Using ModelCheckpoint with manual optimization")
        trainer.fit(module, datamodule=datamodule, ckpt_path=str(ckpt_path) if ckpt_path else None,
                    weights_only=False)
    final = evaluation.history[-1]["mean"] if evaluation.history else None
    stopped_by = graceful.received if graceful.received is not None else early.received
    return {"counters": counters.state_dict(), "eval": evaluation.history, "run_dir": str(run_dir),
            "final_return": final, "stopped_by": stopped_by}

"""The env step a training budget ends at: a run takes whole policy steps of `action_repeat` env
steps each, so a budget that is not a multiple of the action repeat ends just short of it (and
so does its last evaluation)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


def final_step(steps: int, repeat: int, ranks: int = 1) -> int:
    """The env step of the last policy step (and last evaluation) of a run with a budget of `steps`
    (`ranks` processes in lockstep: the total moves by ranks x repeat per policy step)."""
    stride = repeat * ranks
    return steps // stride * stride


def config_ranks(trainer_cfg: Any) -> int:
    """The ranks a run's trainer config starts: devices x num_nodes (devices `auto`: counted as 1,
    what a machine without GPUs starts)."""
    devices = trainer_cfg.get("devices", 1) if trainer_cfg is not None else 1
    nodes = trainer_cfg.get("num_nodes", 1) if trainer_cfg is not None else 1
    return (devices if isinstance(devices, int) else 1) * (nodes if isinstance(nodes, int) else 1)


def task_action_repeat(task: str, overrides: Sequence[str] = ()) -> int:
    """The action repeat a run of `task` will use, before it starts: a `task.action_repeat=`
    override, else the task config's value, else the domain's default (as the training CLI
    resolves it)."""
    from omegaconf import OmegaConf

    from s2r_lightning.config import CONF_DIR
    from s2r_lightning.envs import default_action_repeat, resolve_task

    for o in overrides:
        if o.startswith("task.action_repeat="):
            return int(o.split("=", 1)[1])
    path = CONF_DIR / "task" / f"{task}.yaml"
    repeat = OmegaConf.load(path).get("action_repeat") if path.is_file() else None
    return int(repeat) if repeat else default_action_repeat(resolve_task(task)[0])


def config_action_repeat(task_cfg: Any) -> int:
    """The action repeat a run trained with, from its config's `task` section: the value, or
    (null: the generic task) the domain's default, as the environment resolves it."""
    if task_cfg.get("action_repeat"):
        return int(task_cfg.action_repeat)
    from s2r_lightning.envs import default_action_repeat, resolve_task

    return default_action_repeat(resolve_task(str(task_cfg.name))[0])


def run_action_repeat(run_dir: Path) -> int:
    """The action repeat of the run in `run_dir` (its config.yaml; null: the domain's default)."""
    from omegaconf import OmegaConf

    return config_action_repeat(OmegaConf.load(Path(run_dir) / "config.yaml").task)

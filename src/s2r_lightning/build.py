"""Factories: config -> objects. Values known only at run time (shapes) are constructor args.

The one place a SACModule is made from a config: `module` (a new agent), `load_module` (the agent
of a checkpoint, rebuilt from the run config stored in it), with `target_ema` its EMA callback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from s2r_lightning.callbacks import BetaSchedule, ExponentialSchedule, TargetEMA
from s2r_lightning.counters import Counters
from s2r_lightning.data.collector import Collector
from s2r_lightning.data.replay import FrameReplayBuffer
from s2r_lightning.errors import ConfigError
from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses import registry
from s2r_lightning.losses.base import AuxLoss, beta_views
from s2r_lightning.module import SACModule


def render_size(cfg: DictConfig) -> int:
    """Frame size the env renders: the agent's override (pixel SAC: 84) or env.image_size."""
    return int(cfg.agent.image_size or cfg.env.image_size)


def encoder_size(cfg: DictConfig) -> int:
    """What the encoder sees: the crop / translate canvas, or the full frame (identity, shift)."""
    return render_size(cfg) if cfg.agent.augment in ("identity", "shift") else int(cfg.agent.crop_size)


def background_spec(cfg: DictConfig, split: str) -> Any:
    """The BackgroundSpec of this config's `split` ('train' | 'eval'), or None (default setting)."""
    from s2r_lightning.envs import BackgroundSpec

    bg = cfg.setting.background
    if bg is None:
        return None
    source = bg.source_dir if split == "train" else (bg.eval_source_dir or bg.source_dir)
    # A user directory is used whole; the built-in sources have disjoint train / eval splits.
    return BackgroundSpec(kind=bg.kind, source_dir=source, split=split if source is None else "all")


def eval_on_train_backgrounds(cfg: DictConfig) -> str | None:
    """Where evaluation plays the training backgrounds (a `source_dir` of the user's without an
    `eval_source_dir`), the one-line notice that says so; None where they are held out (the
    built-in splits, or two directories) or there are none."""
    bg = cfg.setting.background
    if bg is None or bg.source_dir is None or bg.eval_source_dir is not None:
        return None
    return (f"evaluation plays the training backgrounds (setting.background.source_dir={str(bg.source_dir)!r}, "
            "eval_source_dir=null): not held-out backgrounds; set setting.background.eval_source_dir to hold some out")


def verify_backgrounds(cfg: DictConfig, splits: tuple[str, ...] = ("train", "eval")) -> None:
    """Decode every file of the background sources of `splits` (ValueError naming a bad one):
    training checks both, acting after training only the eval split it plays on."""
    from s2r_lightning.envs import verify_sources

    keys = {"train": "setting.background.source_dir", "eval": "setting.background.eval_source_dir"}
    for split, key in ((s, keys[s]) for s in splits):
        spec = background_spec(cfg, split)
        if spec is not None:
            same = split == "eval" and cfg.setting.background.eval_source_dir is None
            verify_sources(spec, key="setting.background.source_dir" if same else key)


def make_env(cfg: DictConfig, *, seed: int, split: str) -> Any:
    """The training (split='train') or evaluation (split='eval') env of this config."""
    from s2r_lightning.envs import make_env as _make_env

    background = background_spec(cfg, split)
    return _make_env(
        cfg.task.name,
        seed=seed,
        from_pixels=cfg.agent.obs == "pixels",
        image_size=render_size(cfg),
        frame_stack=int(cfg.env.frame_stack),
        action_repeat=cfg.task.action_repeat,
        camera_id=cfg.env.camera_id,
        episode_length=int(cfg.env.episode_length),
        background=background,
    )


def hyper(cfg: DictConfig) -> SACHyper:
    """The agent's SAC hyperparameters. Every key is in the composed config (each agent file
    builds on conf/agent/_base.yaml): no default is restated here."""
    a = cfg.agent
    # An agent without an aux loss has no aux optimiser (and no aux keys): SACHyper's stand unused.
    aux_opt = {} if a.aux.name == registry.NONE else {"aux_lr": a.aux.lr, "aux_beta": a.aux.beta1}
    return SACHyper(
        feature_dim=a.feature_dim, hidden_dim=a.hidden_dim, num_layers=a.num_layers,
        num_filters=a.num_filters, init_temperature=a.init_temperature,
        actor_lr=a.actor_lr, actor_beta=a.actor_beta,  # a task's lr reaches only the agents that opt in (YAML)
        critic_lr=a.critic_lr, critic_beta=a.critic_beta,
        alpha_lr=a.alpha_lr, alpha_beta=a.alpha_beta, **aux_opt,
        actor_update_freq=a.actor_update_freq, log_std_min=a.log_std_min, log_std_max=a.log_std_max,
        augment=a.augment, crop_size=encoder_size(cfg), share_next_crop=a.share_next_crop,
        shift_pad=int(a.shift_pad), translate_size=_translate_size(a),
        log_prob_correction=a.log_prob_correction,
        feature_tanh=bool(a.feature_tanh),
        critic_views=int(a.critic_views), target_views=int(a.target_views),
    )


def _translate_size(a: DictConfig) -> int | None:
    # .get: a checkpoint's config from before the key existed pastes the whole frame, as it did
    v = a.get("translate_size")
    return None if v is None else int(v)


def aux_loss(
    cfg: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]
) -> AuxLoss | None:
    """The agent's auxiliary loss (None for `aux.name: none`), from the registry. obs_shape: the
    stacked frame shape (C, H, W) the env gives; the loss gets the (C, h, w) its encoder sees."""
    name = cfg.agent.aux.name
    if name == registry.NONE:
        return None
    size = encoder_size(cfg)
    return registry.entry(name).loss.from_config(
        cfg.agent, feature_dim=feature_dim, action_dim=action_dim,
        obs_shape=(int(obs_shape[0]), size, size),
    )


def module(cfg: DictConfig, *, obs_shape: tuple[int, ...], action_dim: int, **overrides: Any) -> SACModule:
    """The agent of `cfg` for an env of these shapes (fresh weights: the aux loss is built first,
    then the module, from the global torch RNG). `overrides` are SACModule keyword arguments
    (counters, precision, channels_last, compile_mode, ...)."""
    kwargs: dict[str, Any] = {
        "obs_shape": tuple(obs_shape), "action_dim": int(action_dim), "hp": hyper(cfg),
        "aux": aux_loss(cfg, feature_dim=int(cfg.agent.feature_dim), action_dim=int(action_dim),
                        obs_shape=tuple(obs_shape)),
        "log_every": int(cfg.logger.log_every),
        # a checkpoint's config from before trainer.compile existed ran eagerly
        "compile_mode": str(OmegaConf.select(cfg, "trainer.compile", default="off")),
    }
    kwargs.update(overrides)
    return SACModule(**kwargs)


def load_module(checkpoint_path: str | Path, map_location: Any = "cpu", **overrides: Any) -> SACModule:
    """The agent saved in `checkpoint_path`, rebuilt from the run config stored in it (networks,
    temperature, aux loss, counters; no optimiser, env or buffer). `overrides` are SACModule
    keyword arguments. By default it acts in the precision it trained in (its own evaluations'
    numerics) and eagerly (compiling would need a C++ compiler on the acting machine).

    ConfigError (one line) for what is not this version's training checkpoint: an export, one
    from before the module's shapes were saved, one whose config or parameters do not fit."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    ckpt = torch.load(checkpoint_path, map_location=map_location, weights_only=False, mmap=True)
    where = f"CKPT={str(checkpoint_path)!r}"
    if isinstance(ckpt, dict) and ckpt.get("format") is not None:
        raise ConfigError(f"{where} is an exported policy, not a training checkpoint; allowed: a checkpoint "
                          "under a run's checkpoints/ (s2r_lightning.load_policy reads exports)")
    if not isinstance(ckpt, dict) or "run_config" not in ckpt or "module_shapes" not in ckpt:
        raise ConfigError(f"{where} is not a checkpoint of this project (or one from before module_shapes); "
                          "allowed: a checkpoint under a run's checkpoints/")
    cfg = OmegaConf.create(ckpt["run_config"])
    shapes = ckpt["module_shapes"]
    overrides.setdefault("precision", checkpoint_precision(ckpt))
    overrides.setdefault("compile_mode", "off")
    try:
        agent = module(cfg, obs_shape=tuple(shapes["obs_shape"]), action_dim=int(shapes["action_dim"]), **overrides)
    except (ConfigAttributeError, ConfigKeyError) as err:  # a key this version reads, the stored config lacks
        key = getattr(err, "full_key", None) or str(err).splitlines()[0]
        raise ConfigError(f"{where}: its stored config has no {key} (written by an older version of "
                          "s2r-lightning); allowed: a checkpoint of this version") from None
    try:
        agent.load_state_dict(ckpt["state_dict"])
    except RuntimeError as err:  # strict loading: names or shapes this version's networks lack
        first = str(err).strip().splitlines()[0]
        raise ConfigError(f"{where}: its parameters do not fit this version's networks ({first}); "
                          "allowed: a checkpoint of this version") from None
    agent.on_load_checkpoint(ckpt)
    agent.run_config = ckpt["run_config"]
    return agent


def checkpoint_precision(ckpt: dict[str, Any]) -> str:
    """The precision a checkpoint's module trained in: saved with its shapes, else (older
    checkpoints) its config's trainer.precision where that is not `auto`, else 32-true."""
    saved = ckpt.get("module_shapes", {}).get("precision")
    if saved:
        return str(saved)
    configured = str((ckpt.get("run_config") or {}).get("trainer", {}).get("precision", "32-true"))
    return configured if configured in ("32-true", "bf16-mixed") else "32-true"


def target_ema(cfg: DictConfig) -> TargetEMA:
    """The callback that moves the agent's targets (taus and cadence of cfg.agent)."""
    a = cfg.agent
    return TargetEMA(critic_tau=float(a.critic_tau), encoder_tau=float(a.encoder_tau), every=int(a.target_update_freq))


def beta_schedules(cfg: DictConfig) -> list[ExponentialSchedule]:
    """One exponential schedule per view (shared start/end unless beta.per_view is given)."""
    length = int(cfg.agent.aux.beta.length)
    return [ExponentialSchedule(start=start, end=end, length=length) for start, end in beta_views(cfg.agent.aux)]


def beta_callback(cfg: DictConfig) -> BetaSchedule | None:
    """The beta schedule of an aux loss with per-view weights (one that defines set_beta)."""
    name = str(cfg.agent.aux.name)
    if name == registry.NONE or not hasattr(registry.entry(name).loss, "set_beta"):
        return None
    return BetaSchedule(beta_schedules(cfg), update_every=int(cfg.agent.aux.beta.update_every))


def storage_kind(cfg: DictConfig, device: torch.device) -> str:
    kind = str(cfg.replay.storage)
    if kind == "auto":
        return "device" if device.type == "cuda" else "ram"
    return kind


def _local_ranks(cfg: DictConfig, device: torch.device) -> int:
    """Processes (each with its own buffer) this run starts on this machine."""
    devices = cfg.trainer.devices
    if isinstance(devices, int):
        return devices
    return torch.cuda.device_count() if device.type == "cuda" else 1


def replay_slots_filled(cfg: DictConfig, env: Any, world_size: int) -> int:
    """Slots one rank's buffer fills over the whole run (its policy steps plus one reset frame per
    episode), at most replay.capacity: a RAM buffer's pages are mapped lazily, so this, not the
    capacity, is the memory the run comes to use."""
    repeat = int(env.action_repeat)
    steps = int(cfg.steps) // (world_size * repeat)
    per_episode = max(1, int(getattr(env, "max_policy_steps", 0) or int(cfg.env.episode_length) // repeat))
    episodes = -(-steps // per_episode) + 1
    return min(int(cfg.replay.capacity), steps + episodes)


def check_replay_fits(cfg: DictConfig, env: Any, *, device: torch.device) -> None:
    """Refuse, before anything is written, a replay the machine cannot hold: RAM for storage ram
    (and the host copy a checkpoint of a device buffer makes), free disk under run_dir for memmap,
    free memory on the GPU for device. ResourceError, one line: what is needed, what is there,
    what to change. Any of the readers answering None (not Linux, no GPU) skips that check."""
    from s2r_lightning.data import storage as st
    from s2r_lightning.data.replay import METADATA_BYTES_PER_SLOT
    from s2r_lightning.errors import ResourceError, free_bytes, gib, nearest_existing

    kind = storage_kind(cfg, device)
    label = kind if str(cfg.replay.storage) == kind else f"{cfg.replay.storage} ({kind} here)"
    pixels = len(env.observation_shape) == 3
    shape = dict(capacity=int(cfg.replay.capacity), frame_shape=tuple(env.frame_shape),
                 frame_dtype=np.dtype(np.uint8 if pixels else np.float32), action_dim=int(np.prod(env.action_shape)))
    capacity = shape["capacity"]
    per_slot = st.slot_bytes(shape["frame_shape"], shape["frame_dtype"], shape["action_dim"])
    local = _local_ranks(cfg, device)
    world = local * int(cfg.trainer.num_nodes)
    filled = replay_slots_filled(cfg, env, world)
    ranks = f" x {local} ranks" if local > 1 else ""
    fix = "a smaller replay.capacity=, or a machine with more memory"
    if kind == "memmap":  # every rank's files lie in run_dir/replay/, each reserved in full
        need = sum(st.memmap_new_bytes(Path(cfg.run_dir) / "replay" / f"rank_{r}", **shape) for r in range(world))
        where = nearest_existing(cfg.run_dir)
        free = free_bytes(str(where)) if need else 0
        if need > free:
            raise ResourceError(
                f"replay.storage=memmap: the replay needs {gib(need)} of disk ({capacity} frame slots of {per_slot} B"
                f"{f' x {world} ranks' if world > 1 else ''}) but {str(where)!r} has {gib(free)} free; allowed: free "
                "disk space, a run_dir on another disk, a smaller replay.capacity=, or replay.storage=ram"
            )
        return
    if kind == "device":
        free_dev = st.device_memory_free(device)  # rank 0's device; the others are alike
        need_dev = capacity * (per_slot - 8)  # frames and actions, allocated in full up front
        if free_dev is not None and need_dev > free_dev:
            raise ResourceError(
                f"replay.storage={label}: the replay needs {gib(need_dev)} on {device} ({capacity} frame slots "
                f"of {per_slot - 8} B) but {gib(free_dev)} is free there; allowed: replay.storage=ram or "
                f"replay.storage=memmap, {fix}"
            )
    # host RAM: the slots filled (a RAM checkpoint writes them from the buffer itself; a device
    # buffer's checkpoint copies them to the host)
    need = local * (filled * per_slot + capacity * (8 + METADATA_BYTES_PER_SLOT))
    available = st.memory_available()
    if available is not None and need > available:
        held = "in RAM" if kind == "ram" else "copied to the host by each checkpoint"
        raise ResourceError(
            f"replay.storage={label}: the replay needs {gib(need)} of memory ({filled} frame slots of {per_slot} B"
            f"{ranks}, {held}) but {gib(available)} is available; allowed: replay.storage=memmap (frames on disk "
            f"in run_dir), {fix}"
        )


def buffer(cfg: DictConfig, env: Any, *, device: torch.device, rank: int, seed: int) -> FrameReplayBuffer:
    kind = storage_kind(cfg, device)
    layout = replay_layout(cfg, env)
    return FrameReplayBuffer(
        capacity=layout["capacity"],
        frame_shape=tuple(layout["frame_shape"]),
        action_dim=layout["action_dim"],
        frame_stack=int(cfg.env.frame_stack) if len(env.observation_shape) == 3 else 1,
        storage=kind,
        device=device,
        directory=Path(cfg.run_dir) / "replay" / f"rank_{rank}" if kind == "memmap" else None,
        frame_dtype=np.dtype(layout["frame_dtype"]),
        n_step=int(cfg.replay.n_step),
        discount=float(cfg.agent.discount),
        seed=seed,
    )


def replay_layout(cfg: DictConfig, env: Any) -> dict[str, Any]:
    """The layout of this run's replay (buffer() builds it from this), which a replay checkpoint
    must share to load (the fields of FrameReplayBuffer's saved config): capacity, frame shape
    and dtype (uint8 pixels, float32 states), action size."""
    pixels = len(env.observation_shape) == 3
    return {"capacity": int(cfg.replay.capacity), "frame_shape": list(env.frame_shape),
            "frame_dtype": np.dtype(np.uint8 if pixels else np.float32).str,
            "action_dim": int(np.prod(env.action_shape))}


def collector_factory(cfg: DictConfig, counters: Counters, first_env: Any | None = None) -> Any:
    """make(rank, world_size, device) -> Collector; rank r uses seed + 1000 r (own env and buffer)."""

    def make(rank: int, world_size: int, device: torch.device) -> Collector:
        seed = int(cfg.seed) + 1000 * rank
        if rank > 0:  # its own crops and policy noise; parameters are rank 0's (DDP broadcast)
            L.seed_everything(seed, workers=False, verbose=False)
        env = first_env if (rank == 0 and first_env is not None) else make_env(cfg, seed=seed, split="train")
        counters.world_size = world_size
        buf = buffer(cfg, env, device=device, rank=rank, seed=seed)
        return Collector(env, buf, counters, seed=seed)

    return make


def resolved_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg, resolve=True)

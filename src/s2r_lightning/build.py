"""Factories: config -> objects. Values known only at run time (shapes) are constructor args."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from s2r_lightning.callbacks import BetaSchedule, ExponentialSchedule
from s2r_lightning.counters import Counters
from s2r_lightning.data.collector import Collector
from s2r_lightning.data.replay import FrameReplayBuffer
from s2r_lightning.losses.base import AuxLoss
from s2r_lightning.module import SACHyper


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


def verify_backgrounds(cfg: DictConfig) -> None:
    """Decode every file of the train and eval background sources (ValueError naming a bad one)."""
    from s2r_lightning.envs import verify_sources

    for split, key in (("train", "setting.background.source_dir"), ("eval", "setting.background.eval_source_dir")):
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
    a = cfg.agent
    return SACHyper(
        feature_dim=a.feature_dim, hidden_dim=a.hidden_dim, num_layers=a.num_layers,
        num_filters=a.num_filters, discount=a.discount, init_temperature=a.init_temperature,
        actor_lr=a.actor_lr, actor_beta=a.actor_beta,  # a task's lr reaches only the agents that opt in (YAML)
        critic_lr=a.critic_lr, critic_beta=a.critic_beta,
        alpha_lr=a.alpha_lr, alpha_beta=a.alpha_beta,
        aux_lr=a.aux.get("lr", 1e-3), aux_beta=a.aux.get("beta1", 0.9),
        actor_update_freq=a.actor_update_freq, log_std_min=a.log_std_min, log_std_max=a.log_std_max,
        augment=a.augment, crop_size=encoder_size(cfg), share_next_crop=a.share_next_crop,
        shift_pad=int(a.get("shift_pad", 4)),
        log_prob_correction=a.get("log_prob_correction", "exact"),
        feature_tanh=bool(a.get("feature_tanh", False)),
        critic_views=int(a.get("critic_views", 1)), target_views=int(a.get("target_views", 1)),
    )


def aux_loss(
    cfg: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...] | None = None
) -> AuxLoss | None:
    """The agent's auxiliary loss (None for `aux.name: none`). obs_shape: the stacked frame shape
    (C, H, W) the env gives (SAC-AE's decoder reconstructs it at the encoder's input size)."""
    aux = cfg.agent.aux
    a = cfg.agent
    if aux.name == "none":
        return None
    if aux.name == "curl":
        from s2r_lightning.losses.curl import CURLLoss

        return CURLLoss.from_config(aux, feature_dim=feature_dim)
    if aux.name == "sac_ae":
        from s2r_lightning.losses.sac_ae import SACAELoss

        if obs_shape is None:
            raise ValueError("aux.name='sac_ae' needs the observation shape")
        size = encoder_size(cfg)
        return SACAELoss.from_config(
            aux, obs_shape=(int(obs_shape[0]), size, size), feature_dim=feature_dim,
            num_layers=int(a.num_layers), num_filters=int(a.num_filters),
        )
    if aux.name == "dbc":
        from s2r_lightning.losses.dbc import DBCLoss

        return DBCLoss.from_config(aux, feature_dim=feature_dim, action_dim=action_dim, discount=float(a.discount))
    from s2r_lightning.losses.s2r import MCEBLoss

    return MCEBLoss(
        feature_dim=feature_dim, action_dim=action_dim, latent_dim=aux.latent_dim,
        hidden_dim=aux.hidden_dim, n_views=aux.n_views, objective=aux.objective,
        predict=aux.predict, beta_init=[s(0) for s in beta_schedules(cfg)],
        learn_predictor_std=aux.learn_predictor_std, targets=aux.targets,
    )


def beta_schedules(cfg: DictConfig) -> list[ExponentialSchedule]:
    """One exponential schedule per view (shared start/end unless beta.per_view is given)."""
    b = cfg.agent.aux.beta
    per_view = b.per_view or [{"start": b.start, "end": b.end}] * cfg.agent.aux.n_views
    return [ExponentialSchedule(start=float(v["start"]), end=float(v["end"]), length=int(b.length)) for v in per_view]


def beta_callback(cfg: DictConfig) -> BetaSchedule | None:
    if cfg.agent.aux.name != "s2r":
        return None
    return BetaSchedule(beta_schedules(cfg), update_every=int(cfg.agent.aux.beta.update_every))


def storage_kind(cfg: DictConfig, device: torch.device) -> str:
    kind = str(cfg.replay.storage)
    if kind == "auto":
        return "device" if device.type == "cuda" else "ram"
    return kind


def buffer(cfg: DictConfig, env: Any, *, device: torch.device, rank: int, seed: int) -> FrameReplayBuffer:
    kind = storage_kind(cfg, device)
    pixels = len(env.observation_shape) == 3
    return FrameReplayBuffer(
        capacity=int(cfg.replay.capacity),
        frame_shape=tuple(env.frame_shape),
        action_dim=int(np.prod(env.action_shape)),
        frame_stack=int(cfg.env.frame_stack) if pixels else 1,
        storage=kind,
        device=device,
        directory=Path(cfg.run_dir) / "replay" / f"rank_{rank}" if kind == "memmap" else None,
        frame_dtype=np.uint8 if pixels else np.float32,
        n_step=int(cfg.replay.n_step),
        discount=float(cfg.agent.discount),
        seed=seed,
    )


def collector_factory(cfg: DictConfig, counters: Counters, first_env: Any | None = None) -> Any:
    """make(rank, world_size, device) -> Collector; rank r uses seed + 1000 r (own env and buffer)."""

    def make(rank: int, world_size: int, device: torch.device) -> Collector:
        seed = int(cfg.seed) + 1000 * rank
        if rank > 0:  # its own crops and policy noise; parameters are rank 0's (DDP broadcast)
            import lightning as L

            L.seed_everything(seed, workers=False, verbose=False)
        env = first_env if (rank == 0 and first_env is not None) else make_env(cfg, seed=seed, split="train")
        counters.world_size = world_size
        buf = buffer(cfg, env, device=device, rank=rank, seed=seed)
        return Collector(env, buf, counters, seed=seed)

    return make


def resolved_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg, resolve=True)

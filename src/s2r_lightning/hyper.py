"""SACHyper: the SAC hyperparameters SACModule is built with (build.hyper fills it from a config)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SACHyper:
    """SAC hyperparameters. Runs take every value from the config (conf/agent/_base.yaml and the
    agent's file, via build.hyper); these defaults serve direct construction (tests, notebooks)
    and are RAD's published settings (github.com/MishaLaskin/rad, its run scripts), the same as
    the YAML's (tests/test_config.py checks that they agree). The discount is not here: the TD
    target reads it from each batch, which the replay builds with agent.discount (n-step
    returns discount by its powers)."""

    feature_dim: int = 50
    hidden_dim: int = 1024
    num_layers: int = 4
    num_filters: int = 32
    init_temperature: float = 0.1
    actor_lr: float = 1e-3
    actor_beta: float = 0.9
    critic_lr: float = 1e-3
    critic_beta: float = 0.9
    alpha_lr: float = 1e-4
    alpha_beta: float = 0.5
    aux_lr: float = 1e-3
    aux_beta: float = 0.9
    actor_update_freq: int = 2
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    augment: str = "crop"  # crop | translate | shift | identity
    crop_size: int = 84  # size the encoder sees (crop output, the translate canvas, the shift frame)
    share_next_crop: bool = False
    shift_pad: int = 4  # shift (DrQ): edge-replicated pad before the random crop back
    translate_size: int | None = None  # translate: the frame's centre pasted (RAD: 100 of 108); None: all of it
    log_prob_correction: str = "exact"  # exact | rad (RAD's capped tanh correction, an ablation)
    feature_tanh: bool = False  # tanh on the encoder's LayerNorm output (SAC-AE, DrQ)
    critic_views: int = 1  # DrQ's M: critic loss averaged over this many augmented views of s
    target_views: int = 1  # DrQ's K: TD target averaged over this many augmented views of s'

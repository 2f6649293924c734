"""Compose the project's Hydra config in-process (as the CLI would) for tests."""

from __future__ import annotations

from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig

from s2r_lightning.config import CONF_DIR, preprocess_argv
from s2r_lightning.schema import composition_error

#: a tiny but complete pipeline: small frames, short episodes, small nets (seconds on 2 cores)
TINY = [
    "preset=smoke",
    "steps=160",
    "env.image_size=32",
    "env.episode_length=80",
    "agent.crop_size=28",
    "agent.hidden_dim=32",
    "agent.batch_size=8",
    "agent.init_steps=10",
    "eval.every=80",
    "eval.episodes=1",
    "checkpoint.every=80",
    "logger.log_every=5",
    "logger.progress=false",
]


def compose_cfg(overrides: list[str]) -> DictConfig:
    """As the CLI composes: a value the schema refuses is the CLI's one-line ConfigError."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        try:
            return compose(config_name="train", overrides=preprocess_argv(overrides))
        except ConfigCompositionException as err:
            config_err = composition_error(err)
            if config_err is None:
                raise
            raise config_err from None

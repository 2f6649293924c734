"""DeepMind Control environments from pixels, with image / video distractor backgrounds.

Importing this package imports neither dm_control nor mujoco: make_env() first picks the
headless GL backend (ensure_gl_backend), which must happen before they are imported. Nor does it
import gymnasium (an optional extra): `make_gym` and `DMCGymEnv` load it when first used.
"""

from typing import Any

from .backgrounds import BUILTIN_PHOTOS, BackgroundSpec, make_background, verify_sources
from .dmc import (
    DEFAULT_ACTION_REPEAT,
    TASKS,
    UNKNOWN_DOMAIN_ACTION_REPEAT,
    DMCEnv,
    default_action_repeat,
    default_camera_id,
    make_env,
    resolve_task,
)
from .rendering import ensure_gl_backend
from .types import Step

__all__ = [
    "BUILTIN_PHOTOS",
    "DEFAULT_ACTION_REPEAT",
    "TASKS",
    "UNKNOWN_DOMAIN_ACTION_REPEAT",
    "BackgroundSpec",
    "DMCEnv",
    "Step",
    "default_action_repeat",
    "default_camera_id",
    "ensure_gl_backend",
    "make_background",
    "make_env",
    "resolve_task",
    "verify_sources",
]


def __getattr__(name: str) -> Any:
    # `from s2r_lightning.envs import make_gym` imports gymnasium only when asked for
    if name in ("make_gym", "DMCGymEnv"):
        from . import gym

        return getattr(gym, name)
    raise AttributeError(f"module 's2r_lightning.envs' has no attribute {name!r}")
